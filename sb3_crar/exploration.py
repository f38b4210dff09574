"""
Novelty-seeking planning (paper section "Discussion", Fig. "lab_explo"): choose the actions whose predicted abstract
state is as far (L2) as possible from every known abstract state.

With x̂ the abstract state, x̂' = x̂ + τ(x̂, a) the learned transition and K a set of known abstract states (e.g. the
encodings of the observations seen so far):

    novelty(x̂) = min_{k ∈ K} ||x̂ - k||_2
    a_0 .. a_{D-1} = argmax over all n_actions^D action sequences of novelty(x̂_D),   act a_0

where x̂_D is the abstract state predicted after the whole sequence (or, with ``along_path``, the most novel of
x̂_1 .. x̂_D). The search is exhaustive and batched: one ``next_state`` call per level, on every sequence of that
level (and every observation of the batch) at once. Only the model's transition is used: no reward, discount or Q.

Observed transitions override the model (``observed``, kept by :class:`EpisodeMemory`): where a node of the search
tree is an abstract state from which an action was really taken, the search continues from the abstract state the
environment really led to instead of the predicted one. Without this, a move the wall blocks is chosen forever:
the model predicts a novel state behind the wall, the agent stays where it is (a known state), and the same
prediction is made again at the next step. With it, a blocked move leads back to a known state in the search and
the planner turns to the actions it has not tried. This stays within the paper's description (novelty of the
predicted state with respect to the abstract states observed so far): what was observed replaces what was predicted.
"""

import copy
import dataclasses
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch as th

from sb3_crar.validation import check_int, check_real


class TransitionModel(Protocol):
    """What the novelty planner needs of a model: the number of actions and x' = x + τ(x, a)."""

    n_actions: int

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...


#: From this many features on, :func:`novelty` and :func:`apply_observed` first rank or select by
#: :func:`squared_distances`; below it the exact pairwise differences alone are about as fast
#: (``benchmarks/results/distances.md``). Both ways give the same results.
FAST_DISTANCE_FEATURES = 32
#: Known states per point that :func:`novelty` measures exactly, the nearest by the fast ranking.
NOVELTY_CANDIDATES = 8


def squared_distances(points: th.Tensor, reference: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    Squared L2 distances of every pair by one matrix product, ``||p||^2 + ||r||^2 - 2 p . r``, in float64 (float32 on
    a device without float64), and a bound on their rounding error per point.

    A matrix product is fast at any width, unlike the exact pairwise differences, but rounds: the callers use it
    only to rank or to select candidates, which they then measure exactly (``benchmarks/results/distances.md``).

    :param points: vectors ``(N, F)``
    :param reference: vectors ``(M, F)``
    :return: the squared distances ``(N, M)`` and, for each point, a bound on their absolute error ``(N, 1)``
    """
    dtype = th.float32 if points.device.type == "mps" else th.float64
    a, b = points.to(dtype), reference.to(dtype)
    a2, b2 = (a * a).sum(dim=1, keepdim=True), (b * b).sum(dim=1)
    squared = th.addmm(a2 + b2, a, b.T, alpha=-2.0)
    # the dot product of F terms and the two sums each round by at most about F * eps of the squared norms
    error = 8 * (points.shape[1] + 2) * th.finfo(dtype).eps * (a2 + b2.max())
    return squared, error


def novelty(x_pred: th.Tensor, known: th.Tensor) -> th.Tensor:
    """
    The L2 distance of each abstract state to its nearest known abstract state.

    Distances are exact (no matrix-product shortcut), so that a state equal to a known one gets exactly 0. From
    :data:`FAST_DISTANCE_FEATURES` features on, the known states are first ranked by :func:`squared_distances` and only
    the :data:`NOVELTY_CANDIDATES` nearest of each point are measured: the result is still the exact minimum unless
    that many known states lie within the ranking's rounding error (about 1e-13 of the squared norms) of the nearest.

    :param x_pred: abstract states, shape ``(N, *latent_shape)`` (flattened to vectors)
    :param known: known abstract states, shape ``(K, *latent_shape)``, ``K >= 1``
    :return: ``min_k ||x_pred[i] - known[k]||_2`` for each ``i``, shape ``(N,)``
    """
    if known.shape[0] == 0:
        raise ValueError("known: needs at least one known abstract state")
    points = x_pred.flatten(1)
    reference = known.flatten(1).to(device=points.device, dtype=points.dtype)
    if points.shape[1] != reference.shape[1]:
        raise ValueError(f"known: abstract states of {reference.shape[1]} features, x_pred has {points.shape[1]}")
    if points.shape[1] >= FAST_DISTANCE_FEATURES and reference.shape[0] > NOVELTY_CANDIDATES:
        squared, _ = squared_distances(points, reference)
        nearest = squared.topk(NOVELTY_CANDIDATES, dim=1, largest=False).indices  # (N, candidates)
        candidates = reference[nearest]
        distances = th.cdist(points[:, None], candidates, compute_mode="donot_use_mm_for_euclid_dist").squeeze(1)
    else:
        distances = th.cdist(points, reference, compute_mode="donot_use_mm_for_euclid_dist")
    return distances.min(dim=1).values


class ObservedTransitions(NamedTuple):
    """Transitions really made: from abstract state ``states[i]``, action ``actions[i]`` led to ``next_states[i]``."""

    states: th.Tensor
    actions: th.Tensor
    next_states: th.Tensor


def apply_observed(
    parents: th.Tensor, actions: th.Tensor, predicted: th.Tensor, observed: ObservedTransitions | None, atol: float = 1e-6
) -> th.Tensor:
    """
    Replace the predicted next states of the (state, action) pairs that were really taken by what really followed.

    A parent matches an observed state when every feature is within ``atol`` (encodings of one observation are
    equal); the most recent matching transition wins.

    :param parents: abstract states ``(N, *latent_shape)``
    :param actions: the action taken from each, ``(N,)``
    :param predicted: the model's next states ``(N, *latent_shape)``
    :param observed: the transitions really made (None or empty: ``predicted`` unchanged)
    :param atol: largest feature difference of a match
    :return: the next states, observed where known, predicted elsewhere
    """
    if observed is None or observed.states.shape[0] == 0:
        return predicted
    points, states = parents.flatten(1), observed.states.flatten(1).to(parents)
    same_action = actions[:, None] == observed.actions.to(actions.device)[None]
    match = None
    if points.shape[1] >= FAST_DISTANCE_FEATURES:
        # A match (every feature within atol) is within atol * sqrt(features) in L2: the pairs of the same action that
        # the fast squared distances put within that (and their rounding error) are the candidates, checked exactly
        # feature by feature. More than NOVELTY_CANDIDATES a node (e.g. an encoder that maps everything to one state)
        # would take more memory than the comparison of every pair, which then runs instead.
        squared, error = squared_distances(points, states)
        rows, columns = (same_action & (squared <= points.shape[1] * atol**2 + error)).nonzero(as_tuple=True)
        if rows.numel() <= NOVELTY_CANDIDATES * points.shape[0]:
            exact = (points[rows] - states[columns]).abs().amax(dim=1) <= atol
            match = th.zeros_like(same_action)
            match[rows[exact], columns[exact]] = True
    if match is None:
        # the largest feature difference of every pair, (N, M), without the (N, M, features) differences in memory
        match = same_action & (th.cdist(points, states, p=float("inf")) <= atol)
    # The last match: argmax of the index among the matches.
    index = th.arange(1, states.shape[0] + 1, device=parents.device) * match
    last = index.argmax(dim=1)
    found = match.any(dim=1)
    replaced = observed.next_states.to(predicted)[last]
    return th.where(found.view(-1, *([1] * (predicted.dim() - 1))), replaced, predicted)


class EpisodeMemory:
    """
    What an exploring agent has seen: the known abstract states (e.g. the dataset's, plus every state reached in the
    episode) and the transitions it really made, for :func:`novelty_plan`'s ``known`` and ``observed``.

    :param known: the abstract states known before the episode, ``(K, *latent_shape)``; every state added later is
        moved to its device
    """

    def __init__(self, known: th.Tensor):
        self.device = known.device
        self._known = [known]
        self._states: list[th.Tensor] = []
        self._actions: list[int] = []
        self._next_states: list[th.Tensor] = []

    def reached(self, x: th.Tensor) -> None:
        """
        Add the abstract states of observations really reached to the known set.

        :param x: abstract states ``(n, *latent_shape)``
        """
        self._known.append(x.to(self.device))

    def transition(self, x: th.Tensor, action: int, x_next: th.Tensor) -> None:
        """
        Record that ``action`` taken in abstract state ``x`` led to ``x_next`` (each of shape ``(1, *latent_shape)``).

        :param x: the state the action was taken in
        :param action: the action
        :param x_next: the state it led to
        """
        self._states.append(x.to(self.device))
        self._actions.append(int(action))
        self._next_states.append(x_next.to(self.device))

    @property
    def known(self) -> th.Tensor:
        """The known abstract states, ``(K + reached, *latent_shape)``."""
        if len(self._known) > 1:
            self._known = [th.cat(self._known)]
        return self._known[0]

    @property
    def observed(self) -> ObservedTransitions | None:
        """The transitions really made (None before the first)."""
        if not self._states:
            return None
        actions = th.tensor(self._actions, device=self.device)
        return ObservedTransitions(th.cat(self._states), actions, th.cat(self._next_states))


def novelty_plan(
    model: TransitionModel,
    x: th.Tensor,
    known: th.Tensor,
    depth: int,
    along_path: bool = False,
    observed: ObservedTransitions | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Search every action sequence of length ``depth`` from the abstract states ``x`` and return, for each of them,
    the first action of the sequence whose predicted abstract state is the most novel with respect to ``known``.

    The cost is ``n_actions + n_actions ** 2 + ... + n_actions ** depth`` predicted states per observation
    (``depth`` calls of ``next_state``; :func:`search_size`).
    Ties go to the smallest first action.

    :param model: the model whose ``next_state`` is used (a CRAR policy, or anything with ``n_actions`` and
        ``next_state``)
    :param x: root abstract states, shape ``(batch, *latent_shape)``
    :param known: known abstract states, shape ``(K, *latent_shape)``, ``K >= 1``
    :param depth: length D of the action sequences (>= 1)
    :param along_path: score a sequence by the most novel of its D predicted states instead of its final one
    :param observed: transitions really made; from their states and actions the search follows what really
        happened instead of the model (see :func:`apply_observed`)
    :return: the chosen first actions ``(batch,)`` and, for each first action, the best novelty of the sequences
        starting with it ``(batch, n_actions)``
    """
    if not isinstance(depth, (int, np.integer)) or isinstance(depth, bool) or depth < 1:
        raise ValueError(f"depth: must be an integer >= 1, got {depth!r}")
    n_actions = model.n_actions
    batch = x.shape[0]
    with th.no_grad():
        nodes = x
        score = th.full((batch,), -th.inf, dtype=x.dtype, device=x.device)
        for _ in range(depth):
            # Sequence i of the next level is sequence i // n_actions of this one followed by action i % n_actions.
            parents = nodes.repeat_interleave(n_actions, dim=0)
            actions = th.arange(n_actions, device=x.device).repeat(nodes.shape[0])
            nodes = apply_observed(parents, actions, model.next_state(parents, actions), observed)
            if along_path:  # the most novel state so far of each sequence
                score = th.maximum(score.repeat_interleave(n_actions), novelty(nodes, known))
        if not along_path:  # the last state of each sequence
            score = novelty(nodes, known)
        per_first_action = score.view(batch, n_actions, -1).max(dim=2).values
        return per_first_action.argmax(dim=1), per_first_action


def search_size(n_actions: int, depth: int) -> int:
    """
    :param n_actions: the number of actions
    :param depth: the search's depth D
    :return: the states one search of :func:`novelty_plan` predicts, ``n_actions + n_actions ** 2 + ... +
        n_actions ** depth``
    """
    return sum(n_actions**level for level in range(1, depth + 1))


# -- online: CRAR(..., exploration="novelty") -------------------------------------------------------------------------
#: The exploration schemes of ``CRAR(exploration=...)``: the paper's epsilon-greedy, or novelty planning (beyond it).
EXPLORATION_MODES = ("epsilon", "novelty")


@dataclasses.dataclass(frozen=True)
class NoveltyExploration:
    """
    The settings of ``CRAR(..., exploration="novelty", exploration_kwargs={...})``, checked when built.

    At the start of each training episode (after ``learning_starts``; an episode already running then acts as usual
    to its end), with probability ``episode_fraction``, the episode is a novelty episode: every action of it is
    :func:`novelty_plan`'s, against the known abstract states (``memory_size`` observations drawn from the replay
    buffer, plus the states the episode has reached) and with the episode's real transitions overriding the model.
    The other episodes act as usual (planning with ``exploration_rate``-greedy actions). The planner works on a copy
    of the policy refreshed every ``refresh_interval`` environment steps (as a target network is), so that the known
    states and the searched ones come from one encoder; each refresh draws and encodes a new sample of the buffer.

    :param depth: length D of the searched action sequences (``n_actions + ... + n_actions ** depth`` predicted
        states a step)
    :param episode_fraction: probability that a training episode is a novelty episode, in [0, 1]
    :param epsilon: probability that a step of a novelty episode takes a uniformly random action instead of the
        planner's (the planner alone gets stuck where every predicted state is known: in the paper's exploration
        setting, the planner with 0.1 of random actions reaches the most unseen cells, see ``docs/crar.md``)
    :param memory_size: observations of the replay buffer the novelty is measured against, and the most states of
        one episode kept (so that a step's cost does not grow with the buffer or the episode)
    :param refresh_interval: environment steps (summed over the environments) between two refreshes of the copy
        and of the sample
    :param along_path: score a sequence by its most novel predicted state instead of its last one
    :param max_nodes: the most predicted states of one search (every level: ``n_actions + ... + n_actions ** depth``
        above it is refused)
    :param random_ties: break ties between first actions of equal best novelty uniformly at random (the default)
        instead of to the smallest action (False). Where every searched state is known (every novelty 0: each
        sequence follows moves the episode really made), the step is then a random one; with ties to the smallest
        action the planner repeats that action, which in a maze can be a bump into a wall, until an ``epsilon`` step
        moves it on (``docs/crar.md`` gives the measurements behind the default).
    """

    depth: int = 3
    episode_fraction: float = 0.5
    epsilon: float = 0.1
    memory_size: int = 1000
    refresh_interval: int = 1000
    along_path: bool = False
    max_nodes: int = 10_000
    random_ties: bool = True

    def __post_init__(self) -> None:
        name = "exploration_kwargs[{!r}]".format
        check_int(name("depth"), self.depth, 1)
        check_real(name("episode_fraction"), self.episode_fraction, 0.0, 1.0)
        check_real(name("epsilon"), self.epsilon, 0.0, 1.0)
        check_int(name("memory_size"), self.memory_size, 1)
        check_int(name("refresh_interval"), self.refresh_interval, 1)
        if not isinstance(self.along_path, (bool, np.bool_)):
            raise ValueError(f"{name('along_path')}: must be True or False, got {self.along_path!r}")
        check_int(name("max_nodes"), self.max_nodes, 1)
        if not isinstance(self.random_ties, (bool, np.bool_)):
            raise ValueError(f"{name('random_ties')}: must be True or False, got {self.random_ties!r}")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any] | None) -> "NoveltyExploration":
        """
        :param kwargs: ``exploration_kwargs`` as the user gave them (None: the defaults)
        :return: the settings
        :raises ValueError: naming an unknown key and the accepted ones
        """
        kwargs = dict(kwargs or {})
        fields = [field.name for field in dataclasses.fields(cls)]
        unknown = sorted(set(kwargs) - set(fields), key=str)
        if unknown:
            raise ValueError(f"exploration_kwargs: unknown key(s) {unknown}; accepted: {fields}")
        return cls(**kwargs)

    def check(self, n_actions: int) -> None:
        """
        :param n_actions: the number of actions of the environment
        :raises ValueError: when a search would predict more than ``max_nodes`` states (``n_actions + n_actions ** 2
            + ... + n_actions ** depth``, every level of the search, as ``max_planning_nodes`` counts the planner's)
        """
        total = width = 0
        for _ in range(self.depth):  # stops at the first level above max_nodes: never a number of depth digits
            width = width * n_actions if width else n_actions
            total += width
            if total > self.max_nodes:
                count = f"{search_size(n_actions, self.depth):,}" if self.depth <= 1000 else f"more than {self.max_nodes:,}"
                raise ValueError(
                    f"exploration_kwargs['depth']: {n_actions} actions to depth {self.depth} predict {count} states a "
                    f"step, more than exploration_kwargs['max_nodes']={self.max_nodes:,}; lower the depth or raise "
                    "max_nodes"
                )


class _Episode:
    """
    What one environment's novelty episode has reached: its distinct observations, encoded, and its moves between
    them. An observation met again is the same state, matched by its bytes, not by its encodings: those of one
    observation in two batches differ in their last bits (up to 3e-8 on the key maze on a CPU, far more with a GPU's
    TF32 convolutions, above :func:`apply_observed`'s ``atol``), which would hide a move already made from the search.
    """

    def __init__(self, observation: np.ndarray, limit: int):
        self.limit = limit
        self.observations = [observation]
        self.moves: list[tuple[int, int, int]] = []  # (from, action, to), indices into observations
        #: the index of the environment's current observation
        self.current = 0
        self._index = {observation.tobytes(): 0}
        #: the abstract states of the first observations under the explorer's copy (all but a new one, usually)
        self.encoded: th.Tensor | None = None

    def step(self, action: int, observation: np.ndarray) -> None:
        before = self.current
        self.current = self._index.setdefault(observation.tobytes(), len(self.observations))
        if self.current == len(self.observations):  # a new state
            self.observations.append(observation)
        self.moves.append((before, action, self.current))
        excess = len(self.observations) - self.limit
        if excess > 0:  # keep the last ``limit`` states and the moves between them (the current one is the newest)
            self.observations = self.observations[excess:]
            self.moves = [(a - excess, taken, b - excess) for a, taken, b in self.moves if min(a, b) >= excess]
            self._index = {key: index - excess for key, index in self._index.items() if index >= excess}
            self.current -= excess
            self.encoded = None if self.encoded is None else self.encoded[excess:]


class NoveltyExplorer:
    """
    The state of novelty exploration during ``learn()`` (see :class:`NoveltyExploration`): the policy's copy, the
    encoded sample of the replay buffer and, per environment, whether its episode explores and what it reached.
    Every step's cost is bounded by the settings: one search of :func:`search_size` states against at most
    ``2 * memory_size`` known ones, whatever the buffer's size.

    :param settings: the settings
    :param policy: the CRAR policy (copied, then refreshed from it)
    :param n_envs: the number of environments
    """

    def __init__(self, settings: NoveltyExploration, policy: th.nn.Module, n_envs: int):
        self.settings = settings
        self.copy = copy.deepcopy(policy)
        self.copy.set_training_mode(False)  # type: ignore[operator]
        self.known: th.Tensor | None = None
        self.steps_to_refresh = 0
        self.explores = np.zeros(n_envs, dtype=bool)
        self.episodes: list[_Episode | None] = [None] * n_envs
        #: episodes begun since the explorer was built, and how many of them explored
        self.episodes_started = 0
        self.episodes_explored = 0

    def _encode(self, observations: np.ndarray) -> th.Tensor:
        tensor, _ = self.copy.obs_to_tensor(observations)  # type: ignore[operator]
        with th.no_grad():
            return self.copy.encode(tensor)  # type: ignore[operator]

    def refresh(self, policy: th.nn.Module, sample: th.Tensor) -> None:
        """
        Copy the policy's weights and encode a new sample of the replay buffer.

        :param policy: the policy being trained
        :param sample: observations drawn from the replay buffer, as tensors
        """
        self.copy.load_state_dict(policy.state_dict())
        with th.no_grad():
            self.known = self.copy.encode(sample)  # type: ignore[operator]
        for episode in self.episodes:
            if episode is not None:
                episode.encoded = None
        self.steps_to_refresh = self.settings.refresh_interval

    def start_episode(self, env: int, observation: np.ndarray) -> None:
        """
        Draw whether environment ``env``'s new episode explores (NumPy's global generator, as SB3's ε-greedy).

        :param env: the environment's index
        :param observation: the episode's first observation
        """
        self.explores[env] = np.random.rand() < self.settings.episode_fraction
        self.episodes_started += 1
        self.episodes_explored += int(self.explores[env])
        # a copy: the observation is a view of the step's array of every environment, which it would keep alive
        self.episodes[env] = _Episode(np.array(observation), self.settings.memory_size) if self.explores[env] else None

    def act(self, actions: np.ndarray) -> np.ndarray:
        """
        Plan for novelty from each exploring environment's current observation.

        :param actions: the usual policy's actions, kept for the environments whose episode does not explore
        :return: the actions, the novelty planner's for the exploring environments
        """
        assert self.known is not None, "refresh() before act()"
        actions = np.array(actions, copy=True).reshape(len(self.explores))
        for env in np.flatnonzero(self.explores):
            episode = self.episodes[env]
            assert episode is not None
            # encode only what the copy has not encoded yet: after a step to a new state, that state
            done = 0 if episode.encoded is None else episode.encoded.shape[0]
            if done < len(episode.observations):
                new = self._encode(np.stack(episode.observations[done:]))
                episode.encoded = new if episode.encoded is None else th.cat([episode.encoded, new])
            assert episode.encoded is not None
            if np.random.rand() < self.settings.epsilon:  # NumPy's global generator, as SB3's epsilon-greedy
                actions[env] = np.random.randint(self.copy.n_actions)  # type: ignore[arg-type]
                continue
            root = episode.encoded[episode.current : episode.current + 1]
            moves = np.array(episode.moves, dtype=np.int64).reshape(-1, 3)
            observed = ObservedTransitions(
                episode.encoded[moves[:, 0]], th.as_tensor(moves[:, 1], device=self.known.device), episode.encoded[moves[:, 2]]
            )
            known = th.cat([self.known, episode.encoded])
            action, scores = novelty_plan(self.copy, root, known, self.settings.depth, self.settings.along_path, observed)  # type: ignore[arg-type]
            if not th.isfinite(scores).all():
                raise FloatingPointError(
                    f"exploration='novelty': non-finite novelty scores {scores[0].tolist()} (environment {env}, its "
                    f"episode's step {len(episode.moves)}): the abstract states of the observation or of the replay "
                    "buffer's sample are NaN or infinite (non-finite observations, or weights that diverged)"
                )
            actions[env] = int(action[0]) if not self.settings.random_ties else self._draw_tie(scores[0])
        return actions

    @staticmethod
    def _draw_tie(scores: th.Tensor) -> int:
        """
        :param scores: the best novelty of the sequences starting with each first action, ``(n_actions,)``
        :return: one of the first actions of the highest score, uniformly at random (NumPy's global generator)
        """
        best = th.nonzero(scores == scores.max()).flatten()
        return int(best[np.random.randint(len(best))]) if len(best) > 1 else int(best[0])

    def observe(self, actions: np.ndarray, new_observations: np.ndarray, dones: np.ndarray) -> None:
        """
        Record one environment step: an exploring episode keeps the state it reached; an episode that ended starts a
        new one (``new_observations`` then holds the reset's observation, as in SB3's VecEnvs).

        :param actions: the actions taken
        :param new_observations: the observations after the step
        :param dones: whether each episode ended
        """
        self.steps_to_refresh -= len(dones)
        for env, done in enumerate(dones):
            if done:
                self.start_episode(env, new_observations[env])
            elif self.explores[env]:
                episode = self.episodes[env]
                assert episode is not None
                episode.step(int(np.asarray(actions).reshape(-1)[env]), np.array(new_observations[env]))
