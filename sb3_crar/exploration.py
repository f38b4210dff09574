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

from typing import NamedTuple, Protocol

import numpy as np
import torch as th


class TransitionModel(Protocol):
    """What the novelty planner needs of a model: the number of actions and x' = x + τ(x, a)."""

    n_actions: int

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...


def novelty(x_pred: th.Tensor, known: th.Tensor) -> th.Tensor:
    """
    The L2 distance of each abstract state to its nearest known abstract state.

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
    # Exact differences (no matrix-product shortcut), so that a state equal to a known one gets exactly 0.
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
    states = observed.states.flatten(1).to(parents)
    close = (parents.flatten(1)[:, None, :] - states[None]).abs().amax(dim=2) <= atol  # (N, M)
    match = close & (actions[:, None] == observed.actions.to(actions.device)[None])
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

    The cost is ``n_actions ** depth`` predicted states per observation (``depth`` calls of ``next_state``).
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
            score = score.repeat_interleave(n_actions)
            level_novelty = novelty(nodes, known)
            score = th.maximum(score, level_novelty) if along_path else level_novelty
        per_first_action = score.view(batch, n_actions, -1).max(dim=2).values
        return per_first_action.argmax(dim=1), per_first_action
