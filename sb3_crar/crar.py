"""CRAR: Combined Reinforcement learning via Abstract Representations (François-Lavet et al., AAAI 2019)."""

import math
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import (
    GymEnv,
    ReplayBufferSamples,
    Schedule,
    TensorDict,
)
from stable_baselines3.common.utils import LinearSchedule

from sb3_crar import losses
from sb3_crar.allocator import keep_freed_memory
from sb3_crar.exploration import EXPLORATION_MODES, NoveltyExploration, NoveltyExplorer
from sb3_crar.losses import DEFAULT_LOSS_WEIGHTS, LOSS_MODES
from sb3_crar.off_policy import ResumableOffPolicyAlgorithm
from sb3_crar.planning import ARGUMENTS as PLANNING_ARGUMENTS
from sb3_crar.planning import PlanningField, PlanningSettings
from sb3_crar.policies import CnnPolicy, CRARPolicy, MlpPolicy
from sb3_crar.validation import (
    SpaceError,
    check_action_space,
    check_choice,
    check_directions,
    check_int,
    check_loss_weights,
    check_real,
    check_train_freq,
    is_int,
)

SelfCRAR = TypeVar("SelfCRAR", bound="CRAR")

LEARNING_RATE_ACCEPTED = "must be a finite float > 0 or a schedule (a function of the progress remaining)"
LR_DECAY_ACCEPTED = "must be in (0, 1] (1: no decay)"
GRADIENT_STEPS_ACCEPTED = (
    "must be an integer >= 0 (0: collect without training), or -1 (as many as the rollout's environment steps)"
)

#: Gradient steps between two measures of ``train/planning_agreement``.
AGREEMENT_INTERVAL = 100

#: Prefix of the saved optimizer state of each loss term in ``loss_mode="separate"``.
TERM_OPTIMIZER_PREFIX = "term_optimizer_"


class NonFiniteLossError(FloatingPointError):
    """
    Raised by :meth:`CRAR.train` when a loss term is NaN or infinite, before the optimizer applies it: the weights
    stay those of the previous gradient step (in ``loss_mode="separate"``, of the previous term's step). The usual
    causes are NaN or infinite rewards or observations in the replay buffer, or weights that diverged (a learning
    rate too high).
    """


_DICT_OBSERVATIONS = (
    "observation_space: CRAR supports Box (images or vectors) and Discrete observations, not Dict; flatten them with "
    "gymnasium.wrappers.FlattenObservation (MlpPolicy) or keep only the image (CnnPolicy)"
)


class CRAR(ResumableOffPolicyAlgorithm):
    """
    Combined Reinforcement learning via Abstract Representations (CRAR).

    Paper: https://arxiv.org/abs/1809.04506. An encoder maps observations to a low-dimensional abstract state on which
    a model-free double-DQN head and a model (transition x' = x + τ(x, a), reward ρ, discount g) are learned jointly,
    with a representation loss that keeps abstract states apart and inside the unit L∞ ball. Actions are chosen by
    planning in the abstract space (depth ``planning_depth``, ``planning_branching`` best actions per node).

    Defaults follow the paper's appendix and its reference code: RMSprop (rho 0.9, eps 1e-4), learning rate 5e-4,
    batch 32, training discount 0.9, target refresh every 1000 gradient steps, gradient-norm clip 1.0.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1), default 1 for a hard update
    :param gamma: the training discount factor (the paper uses 0.9); the discount model learns ``gamma * (1 - done)``
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as environment steps)
    :param replay_buffer_class: Replay buffer class to use. If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
    :param target_update_interval: refresh the target encoder and Q network every ``target_update_interval``
        gradient steps (gradient steps, not environment steps, so that offline training refreshes it too)
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping (if None, no clipping)
    :param loss_weights: weight of each loss term, keys among :data:`sb3_crar.losses.LOSS_TERMS`; missing keys keep
        their default. 0 switches a term off (e.g. ``{"mf": 1}`` with all others 0 is the DDQN baseline).
    :param loss_mode: ``"sum"``: one optimizer step on the weighted sum of the terms (one backward pass);
        ``"separate"``: the reference code's scheme, one optimizer per term stepped in sequence on the same batch,
        each with learning rate ``weight * learning_rate``
    :param distance_constant: C_d of the representation loss L_d1
    :param interpretability_directions: optional v(a) of L_interpr: ``{action: [v_0, ..., v_{k-1}]}``; the first k
        features of τ(e(s), a) are pushed along v(a)
    :param lr_decay_factor: multiply the learning rate by this factor every ``lr_decay_interval`` gradient steps
        (the paper: 0.9); applied on top of ``learning_rate``'s schedule
    :param lr_decay_interval: number of gradient steps between two learning-rate decays
    :param planning_depth: planning depth D used to act (0: greedy in Q); can be changed on a trained model. The three
        planning arguments make one :class:`~sb3_crar.planning.PlanningSettings`, which the policy holds
    :param planning_branching: actions expanded per tree level: None (all at the root, 2 below), an int b
        (all at the root, b below) or a list with one entry per level
    :param max_planning_nodes: the most nodes the planning tree of one observation may have (the root included);
        planning settings with a larger tree are refused, when set and before acting. The tree is expanded whole,
        so its size is the time and memory of one action; can be changed on a trained model
    :param stop_gradient_next: compute e(s') without gradient in L_τ and L'_d1, so that the next abstract state is
        a target only (as the next-state targets of TD-MPC2, SPR and EfficientZero). Beyond the paper, whose reference
        code backpropagates into e(s'); off by default. It saves the backward pass of the encoder on s'
    :param exploration: how training episodes explore: ``"epsilon"`` (the paper's: random actions with probability
        ``exploration_rate``) or ``"novelty"`` (beyond the paper: a share of the episodes act by planning towards the
        abstract states least like those already seen, :class:`~sb3_crar.exploration.NoveltyExploration`)
    :param exploration_kwargs: the settings of ``exploration="novelty"`` (the fields of
        :class:`~sb3_crar.exploration.NoveltyExploration`; None: its defaults)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (``latent_dim``,
        ``latent_channels``, ``net_arch``, ...)
    :param verbose: the verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run. "auto" uses the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
    }
    exploration_schedule: Schedule
    policy: CRARPolicy

    def __init__(
        self,
        policy: str | type[CRARPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.9,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        target_update_interval: int = 1000,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float | None = 1.0,
        loss_weights: dict[str, float] | None = None,
        loss_mode: str = "sum",
        distance_constant: float = 5.0,
        interpretability_directions: dict[int, list[float]] | None = None,
        lr_decay_factor: float = 1.0,
        lr_decay_interval: int = 2000,
        planning_depth: int = PlanningSettings.depth,
        planning_branching: int | list[int] | None = PlanningSettings.branching,
        max_planning_nodes: int = PlanningSettings.max_nodes,
        stop_gradient_next: bool = False,
        exploration: str = "epsilon",
        exploration_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if not callable(learning_rate):  # 0 only on a loaded model (rl_zoo3's enjoy loads with learning_rate 0)
            check_real("learning_rate", learning_rate, 0.0, low_open=True, accepted=LEARNING_RATE_ACCEPTED)
        try:
            super().__init__(
                policy,
                env,
                learning_rate,
                buffer_size,
                learning_starts,
                batch_size,
                tau,
                gamma,
                train_freq,
                gradient_steps,
                action_noise=None,
                replay_buffer_class=replay_buffer_class,
                replay_buffer_kwargs=replay_buffer_kwargs,
                optimize_memory_usage=optimize_memory_usage,
                policy_kwargs=policy_kwargs,
                stats_window_size=stats_window_size,
                tensorboard_log=tensorboard_log,
                verbose=verbose,
                device=device,
                seed=seed,
                sde_support=False,
                supported_action_spaces=None,  # checked below, with a clearer error
                support_multi_env=True,
            )
        except ValueError as error:
            if "MultiInputPolicy" in str(error):  # SB3's check of Dict observations names a policy CRAR lacks
                raise SpaceError(_DICT_OBSERVATIONS) from error
            raise
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = target_update_interval
        self.max_grad_norm = max_grad_norm
        self.loss_weights = {**DEFAULT_LOSS_WEIGHTS, **(loss_weights or {})}
        self.loss_mode = loss_mode
        self.distance_constant = distance_constant
        self.interpretability_directions = interpretability_directions
        self.lr_decay_factor = lr_decay_factor
        self.lr_decay_interval = lr_decay_interval
        self.stop_gradient_next = stop_gradient_next
        self.exploration = exploration
        self.exploration_kwargs = exploration_kwargs
        given = [name for name in ("planning", *PLANNING_ARGUMENTS) if name in self.policy_kwargs]
        if given:
            raise ValueError(
                f"policy_kwargs[{given[0]!r}]: the planning settings are arguments of CRAR, not of the policy: "
                f"CRAR(..., planning_depth=..., planning_branching=..., max_planning_nodes=...)"
            )
        # a fresh dict (never the caller's, e.g. one shared across Optuna trials): the policy's constructor arguments,
        # saved with the model, with the planning settings the policy will own
        self.policy_kwargs = {
            **self.policy_kwargs,
            "planning": PlanningSettings(planning_depth, planning_branching, max_planning_nodes),
        }
        # "epsilon" for the epsilon-greedy exploration
        self.exploration_rate = 0.0
        if _init_setup_model:
            self._setup_model()

    def _validate(self) -> None:
        """
        Check the user's settings before anything is built; every error names the parameter. Called by
        ``_setup_model``, so on a new model and on one loaded with changed attributes (``CRAR.load(path, **kwargs)``).
        """
        if isinstance(self.observation_space, spaces.Dict):
            raise SpaceError(_DICT_OBSERVATIONS)
        check_action_space(self.action_space)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        self._validate_activation()
        for name, minimum in (
            ("buffer_size", 1),
            ("batch_size", 1),
            ("learning_starts", 0),
            ("target_update_interval", 1),
            ("lr_decay_interval", 1),
        ):
            check_int(name, getattr(self, name), minimum)
        check_int("stats_window_size", self._stats_window_size, 1)
        if not (is_int(self.gradient_steps) and self.gradient_steps == -1):
            check_int("gradient_steps", self.gradient_steps, 0, GRADIENT_STEPS_ACCEPTED)
        check_train_freq(self.train_freq, getattr(self, "n_envs", 1))
        for name in ("gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps"):
            check_real(name, getattr(self, name), 0.0, 1.0)
        check_real("tau", self.tau, 0.0, 1.0)  # 0: a frozen target, as SB3 accepts
        if self.max_grad_norm is not None:
            check_real(
                "max_grad_norm",
                self.max_grad_norm,
                0.0,
                low_open=True,
                accepted="must be None (no clipping) or > 0",
                finite=False,
            )
        if not callable(self.learning_rate):  # SB3's schedule takes Python numbers, not NumPy scalars
            self.learning_rate = check_real("learning_rate", self.learning_rate, 0.0, accepted=LEARNING_RATE_ACCEPTED)
        check_loss_weights(self.loss_weights, DEFAULT_LOSS_WEIGHTS)
        check_choice("loss_mode", self.loss_mode, LOSS_MODES)
        check_real("lr_decay_factor", self.lr_decay_factor, 0.0, 1.0, low_open=True, accepted=LR_DECAY_ACCEPTED)
        check_real("distance_constant", self.distance_constant, 0.0, low_open=True, accepted="C_d must be a finite number > 0")
        self.policy_kwargs["planning"].check(n_actions)
        if self.interpretability_directions is not None:
            check_directions(self.interpretability_directions, n_actions)
        check_choice("exploration", self.exploration, EXPLORATION_MODES)
        self._novelty: NoveltyExploration | None = None
        if self.exploration == "novelty":
            self._novelty = NoveltyExploration.from_kwargs(self.exploration_kwargs)
            self._novelty.check(n_actions)
        elif self.exploration_kwargs:
            raise ValueError(
                f"exploration_kwargs: settings of exploration='novelty', given with exploration={self.exploration!r}"
            )

    def _validate_activation(self) -> None:
        """Accept ``policy_kwargs["activation_fn"]`` only as tanh, what every network of CRAR uses."""
        activation = self.policy_kwargs.pop("activation_fn", th.nn.Tanh)
        if activation is not th.nn.Tanh:
            raise ValueError(
                f"policy_kwargs['activation_fn']: CRAR's networks use tanh throughout (the paper's appendix); only "
                f"torch.nn.Tanh is accepted, got {activation!r}"
            )

    def _setup_model(self) -> None:
        if isinstance(self.interpretability_directions, dict):
            # SB3 saves the hyperparameters as JSON, whose object keys are strings: a loaded model's actions are "0", "1"
            self.interpretability_directions = {
                int(a) if isinstance(a, str) and a.isdigit() else a: v for a, v in self.interpretability_directions.items()
            }
        self._validate()
        keep_freed_memory()
        self.policy_kwargs = {
            **self.policy_kwargs,
            "decoder": self.policy_kwargs.get("decoder", False) or self.loss_weights.get("reconstruction", 0.0) > 0,
        }
        super()._setup_model()
        self._create_aliases()
        if self.interpretability_directions is not None:
            k = len(next(iter(self.interpretability_directions.values())))
            n_features = int(np.prod(self.policy.latent_shape))
            if k > n_features:
                raise ValueError(
                    f"interpretability_directions: vectors of length {k} exceed the {n_features} abstract-state features"
                )
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        self._setup_term_optimizers()
        self._build_directions()
        self._explorer: NoveltyExplorer | None = None
        #: per environment, whether ``_last_obs`` is the first observation of its episode (until the explorer is built)
        self._episode_started: np.ndarray | None = None

    def _create_aliases(self) -> None:
        self.encoder = self.policy.encoder
        self.q_net = self.policy.q_net
        self.encoder_target = self.policy.encoder_target
        self.q_net_target = self.policy.q_net_target

    def _setup_term_optimizers(self) -> None:
        """In ``"separate"`` mode, one optimizer per active loss term (the reference code's scheme)."""
        self.term_optimizers: dict[str, th.optim.Optimizer] = {}
        if self.loss_mode == "separate":
            for term in self._active_terms():
                self.term_optimizers[term] = self.policy.optimizer_class(  # type: ignore[call-arg]
                    self.policy.online_parameters(),
                    lr=self.lr_schedule(1) * self.loss_weights[term],
                    **self.policy.optimizer_kwargs,
                )

    def _active_terms(self) -> list[str]:
        terms = [t for t, w in self.loss_weights.items() if w > 0]
        if self.interpretability_directions is None:
            terms = [t for t in terms if t != "interpretability"]
        return terms

    # -- planning settings: the policy's, changeable on a loaded model --------------------------------------------
    planning_depth = PlanningField("depth")
    planning_branching = PlanningField("branching")
    max_planning_nodes = PlanningField("max_nodes")

    @property
    def planning(self) -> PlanningSettings:
        """How the policy plans to act (the policy's; before the policy is built, its constructor argument)."""
        policy = self.__dict__.get("policy")
        return policy.planning if policy is not None else self.policy_kwargs["planning"]

    @planning.setter
    def planning(self, settings: PlanningSettings) -> None:
        self.policy.planning = settings  # the policy checks it against its actions

    def set_planning(self, **changes: Any) -> None:
        """
        Change several planning settings at once, checked together (one by one, a change may pass through a refused
        combination, e.g. a deeper tree before a higher node limit).

        :param changes: the new values, by CRAR argument (``planning_depth=6``) or field of
            :class:`~sb3_crar.planning.PlanningSettings` (``depth=6``)
        """
        self.planning = self.planning.replace(**changes)

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """
        Save the model (SB3's ``save``), with the planning settings it acts with now.

        :param path: path to the file (or a file-like object) where the model is saved
        :param exclude: names of parameters that should be excluded in addition to the default ones
        :param include: names of parameters that might be excluded but should be included anyway
        """
        self.policy_kwargs = {**self.policy_kwargs, "planning": self.policy.planning}  # the policy's constructor argument
        super().save(path, exclude, include)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfCRAR],
        path: Any,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCRAR:
        """
        Load a model (SB3's ``load``). Keyword arguments change the loaded model's attributes, as in SB3; two of them
        update the saved value, as the constructor's arguments update the defaults: ``loss_weights`` changes the
        terms it names, and ``planning_depth``, ``planning_branching``, ``max_planning_nodes`` the planning settings,
        e.g. ``CRAR.load(path, planning_depth=6)``. ``exploration="epsilon"`` drops the saved ``exploration_kwargs``
        of a model saved with ``exploration="novelty"``. Every setting is checked before the model is built.

        :param path: path to the file (or a file-like object) to load the agent from
        :param env: the new environment to run the loaded model on
        :param device: device on which the code should run
        :param custom_objects: objects to replace upon loading (see SB3's ``load``)
        :param print_system_info: whether to print the system info of the saved model
        :param force_reset: force a call to ``reset()`` before training
        :param kwargs: attributes to change in the loaded model
        :return: the loaded model
        """
        planning = {name: kwargs.pop(name) for name in PLANNING_ARGUMENTS if name in kwargs}
        if kwargs.get("exploration") == "epsilon":
            kwargs.setdefault("exploration_kwargs", None)  # the saved novelty settings belong to the saved mode
        weights = kwargs.pop("loss_weights", None)
        if planning or weights is not None:
            if weights is not None and not isinstance(weights, dict):
                raise ValueError(f"loss_weights: expected a dict {{term: weight}}, got {weights!r}")
            data, _, _ = load_from_zip_file(path, device=device, custom_objects=custom_objects)
            assert data is not None, f"{path}: no data in the saved model"
            if hasattr(path, "seek"):
                path.seek(0)
            # SB3's custom_objects replace saved values: here, the saved ones updated with the changes
            custom_objects = dict(custom_objects or {})
            if planning:
                saved = data["policy_kwargs"]
                custom_objects["policy_kwargs"] = {**saved, "planning": saved["planning"].replace(**planning)}
            if weights is not None:
                custom_objects["loss_weights"] = {**data["loss_weights"], **weights}
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)

    # -- training ----------------------------------------------------------------------------------------------------
    def _on_step(self) -> None:
        """Update the exploration rate; called in ``collect_rollouts()`` after each environment step."""
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def current_learning_rate(self) -> float:
        """The learning rate now: the schedule's value times ``lr_decay_factor ** (n_updates // lr_decay_interval)``."""
        decay = self.lr_decay_factor ** (self._n_updates // self.lr_decay_interval)
        return float(self.lr_schedule(self._current_progress_remaining)) * decay

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        lr = self.current_learning_rate()
        self.logger.record("train/learning_rate", lr)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimizer.param_groups:
                group["lr"] = lr
        for term, optimizer in self.term_optimizers.items():
            for group in optimizer.param_groups:
                group["lr"] = lr * self.loss_weights[term]

    def compute_losses(self, data: ReplayBufferSamples, terms: list[str] | None = None) -> dict[str, th.Tensor]:
        """
        Compute the loss terms of a batch with one forward pass of the encoder on s and s'.

        :param data: a batch sampled from the replay buffer
        :param terms: the terms to compute (default: every term with a non-zero weight)
        :return: the unweighted value of each term
        """
        terms = self._active_terms() if terms is None else terms
        policy = self.policy
        actions = data.actions.long().flatten()
        rewards = data.rewards.flatten()
        not_done = 1.0 - data.dones.flatten()
        gamma = data.discounts.flatten() if data.discounts is not None else self.gamma
        discounts = gamma * not_done
        if self.stop_gradient_next or not {"transition", "successive_pairs"} & set(terms):
            # e(s') only as a target (or only inside the no-grad double-DQN target): no graph through it
            x = policy.encode(data.observations)
            with th.no_grad():
                x_next = policy.encode(data.next_observations)
        else:
            # one encoder pass over s and s' together; L_τ and L'_d1 backpropagate into e(s'), as in the paper
            x, x_next = policy.encode(th.cat([data.observations, data.next_observations])).split(actions.shape[0])  # type: ignore[list-item]

        out: dict[str, th.Tensor] = {}
        if "mf" in terms:
            with th.no_grad():
                q_next_online = policy.q_values(x_next)
                q_next_target = policy.q_values_target(policy.encode_target(data.next_observations))
                target = losses.double_dqn_target(rewards, discounts, q_next_online, q_next_target)
            q_taken = policy.q_values(x).gather(1, actions[:, None]).squeeze(1)
            out["mf"] = losses.model_free_loss(q_taken, target)
        if "reward" in terms:
            out["reward"] = losses.reward_loss(policy.reward(x, actions), rewards)
        if "discount" in terms:
            out["discount"] = losses.discount_loss(policy.discount(x, actions), discounts)
        if "transition" in terms or "interpretability" in terms:
            tau = policy.transition(x, actions)
            if "transition" in terms:
                out["transition"] = losses.transition_loss(x, tau, x_next, not_done)
            if "interpretability" in terms:
                out["interpretability"] = losses.interpretability_loss(tau, actions, self._directions, self._has_direction)
        if "random_pairs" in terms:
            out["random_pairs"] = losses.distinct_states_loss(x, x.roll(1, dims=0), self.distance_constant)
        if "successive_pairs" in terms:
            out["successive_pairs"] = losses.distinct_states_loss(x, x_next, self.distance_constant)
        if "ball" in terms:
            out["ball"] = losses.ball_loss(x)
        if "reconstruction" in terms:
            out["reconstruction"] = losses.reconstruction_loss(policy.decode(x), policy.preprocess(data.observations))
        return out

    def _build_directions(self) -> None:
        """The v(a) of L_interpr as tensors, built once: ``(n_actions, k)`` directions and an ``(n_actions,)`` mask."""
        self._directions = self._has_direction = th.zeros(0)
        if self.interpretability_directions is None:
            return
        n_actions, k = int(self.action_space.n), len(next(iter(self.interpretability_directions.values())))  # type: ignore[attr-defined]
        self._directions = th.zeros(n_actions, k, device=self.device)
        self._has_direction = th.zeros(n_actions, device=self.device)
        for action, vector in self.interpretability_directions.items():
            self._directions[int(action)] = th.as_tensor(vector, dtype=th.float32, device=self.device)
            self._has_direction[int(action)] = 1.0

    def _optimizer_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm is not None:
            # foreach: one fused norm over all gradients instead of one per tensor (same value)
            th.nn.utils.clip_grad_norm_(list(self.policy.online_parameters()), self.max_grad_norm, foreach=True)
        optimizer.step()

    def _check_finite(self, terms: dict[str, th.Tensor]) -> dict[str, float]:
        """
        Stop training before a NaN or infinite loss reaches the optimizer. The terms are read from the device once
        (one synchronisation per gradient step, which also gives the values that ``train()`` logs).

        :param terms: the unweighted loss terms (scalars) of the current gradient step
        :return: the terms as Python floats
        :raises NonFiniteLossError: naming the non-finite terms and the gradient step
        """
        values = dict(zip(terms, th.stack([value.detach() for value in terms.values()]).tolist(), strict=True))
        bad = {term: value for term, value in values.items() if not math.isfinite(value)}
        if not bad:
            return values
        applied = (
            "this term's step was not applied (the steps of the terms before it in this gradient step were)"
            if self.loss_mode == "separate"
            else f"the step was not applied (the weights are those after {self._n_updates} gradient steps)"
        )
        raise NonFiniteLossError(
            f"train: non-finite loss term(s) {bad} at gradient step _n_updates={self._n_updates}; {applied}. Look for "
            f"NaN or infinite rewards and observations in the replay buffer (e.g. wrap the environment in VecCheckNan), "
            f"or lower learning_rate if the weights diverged."
        )

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        """
        Do ``gradient_steps`` gradient steps on batches of the replay buffer.

        On a GPU, each gradient step reads its loss terms back once (the non-finite guard and the logged values),
        so ``train(1)``, SB3's default and :meth:`learn_offline`'s, synchronises with the device once.

        :param gradient_steps: number of gradient steps
        :param batch_size: minibatch size
        :raises NonFiniteLossError: when a loss term is NaN or infinite (checked before each optimizer step)
        """
        self.policy.set_training_mode(True)
        logged: dict[str, list[float]] = {}
        for _ in range(gradient_steps):
            self._update_learning_rate(self.policy.optimizer)
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            if self.loss_mode == "sum":
                terms = self.compute_losses(data)
                values = self._check_finite(terms)
                total = th.stack([self.loss_weights[t] * v for t, v in terms.items()]).sum()
                self._optimizer_step(self.policy.optimizer, total)
            else:
                values = {}
                for term, optimizer in self.term_optimizers.items():
                    loss = self.compute_losses(data, [term])[term]
                    values |= self._check_finite({term: loss})
                    self._optimizer_step(optimizer, loss)
            for term, value in values.items():
                logged.setdefault(term, []).append(value)
            logged.setdefault("loss", []).append(sum(self.loss_weights[t] * v for t, v in values.items()))
            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                self.policy.refresh_targets(self.tau)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        # planned-vs-greedy agreement on 16 observations of the last batch, every AGREEMENT_INTERVAL gradient steps
        # (every call would add ~15% to a step)
        if self.planning_depth > 0 and gradient_steps > 0 and self._n_updates % AGREEMENT_INTERVAL < gradient_steps:
            self.logger.record("train/planning_agreement", self.planning_agreement(data.observations[:16]))
        for term, floats in logged.items():
            key = "train/loss" if term == "loss" else f"train/{term}_loss"
            self.logger.record(key, float(np.mean(floats)))

    # -- exploration="novelty": the hooks of SB3's rollout loop ----------------------------------------------------
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        resets = reset_num_timesteps or self._last_obs is None  # SB3 resets the environments: new episodes
        if resets:
            self._explorer = None  # rebuilt at the first exploring step
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if resets:
            self._episode_started = np.ones(self.n_envs, dtype=bool)
        return result

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """
        SB3's action choice, and with ``exploration="novelty"`` (after ``learning_starts``, on a non-empty replay
        buffer) the novelty planner's in the environments whose episode explores.

        :param learning_starts: environment steps of random actions before learning
        :param action_noise: unused (discrete actions)
        :param n_envs: the number of environments
        :return: the actions to take and to store (the same, for discrete actions)
        """
        empty = self.replay_buffer is None or self.replay_buffer.size() == 0  # e.g. loaded without its buffer
        if self._novelty is None or self.num_timesteps < learning_starts or empty:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        explorer = self._novelty_explorer(n_envs)
        if explorer.explores.all():  # no environment acts by the usual policy: skip its planning
            actions = np.zeros(n_envs, dtype=np.int64)
        else:
            actions, _ = super()._sample_action(learning_starts, action_noise, n_envs)
        actions = explorer.act(actions)
        return actions, actions

    def _novelty_explorer(self, n_envs: int) -> NoveltyExplorer:
        """The explorer, built at the first exploring step and refreshed every ``refresh_interval`` steps."""
        assert self._novelty is not None and self._last_obs is not None and self.replay_buffer is not None
        if self._explorer is None:
            self._explorer = NoveltyExplorer(self._novelty, self.policy, n_envs)
            # an episode is drawn at its start: one that began before the explorer acts as usual until it ends
            started = np.zeros(n_envs, dtype=bool) if self._episode_started is None else self._episode_started
            for env in np.flatnonzero(started):
                self._explorer.start_episode(int(env), self._last_obs[env])  # type: ignore[index]
        if self._explorer.steps_to_refresh <= 0:
            # uniformly over the buffer, whatever a subclass's sample() favours (SuccessReplayBuffer's successes)
            sample = ReplayBuffer.sample(self.replay_buffer, self._novelty.memory_size, env=self._vec_normalize_env)
            self._explorer.refresh(self.policy, sample.observations)  # type: ignore[arg-type]
        return self._explorer

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if self._explorer is not None:
            self._explorer.observe(buffer_action, new_obs, dones)  # type: ignore[arg-type]
        elif self._novelty is not None:  # an environment whose episode ended begins one at new_obs, the next _last_obs
            self._episode_started = np.array(dones, dtype=bool)

    def planning_agreement(self, observations: th.Tensor) -> float:
        """
        Fraction of observations on which the planned action (argmax Q_plan^D) equals the greedy one (argmax Q).

        :param observations: a batch of observations (as tensors on the model's device)
        :return: the agreement in [0, 1]
        """
        training = self.policy.training
        self.policy.set_training_mode(False)  # measured as the agent acts: no BatchNorm update, no dropout
        try:
            with th.no_grad():
                greedy = self.policy.q_values(self.policy.encode(observations)).argmax(dim=1)
                planned = self.policy._predict(observations)
        finally:
            self.policy.set_training_mode(training)
        return float((greedy == planned).float().mean())

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the action from an observation: planned (argmax of Q_plan^D), or random with probability
        ``exploration_rate`` when not deterministic.

        :param observation: the input observation
        :param state: The last hidden states (unused, no recurrent policy)
        :param episode_start: The last masks (unused)
        :param deterministic: Whether or not to return deterministic actions.
        :return: the model's action and the next hidden state
        """
        if not deterministic and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                n_batch = (
                    observation[next(iter(observation))].shape[0] if isinstance(observation, dict) else observation.shape[0]
                )
                action = np.array([self.action_space.sample() for _ in range(n_batch)])
            else:
                action = np.array(self.action_space.sample())
        else:
            action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return action, state

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "encoder",
            "q_net",
            "encoder_target",
            "q_net_target",
            "term_optimizers",
            "_directions",
            "_has_direction",
            "_novelty",
            "_explorer",
            "_episode_started",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    def get_parameters(self) -> dict[str, dict]:
        """
        The state dicts of the policy and its optimizer, and in ``loss_mode="separate"`` those of the per-term
        optimizers (so that a resumed run keeps their running averages).

        :return: mapping of names to state dicts
        """
        params = super().get_parameters()
        for term, optimizer in self.term_optimizers.items():
            params[TERM_OPTIMIZER_PREFIX + term] = optimizer.state_dict()
        return params

    def set_parameters(
        self,
        load_path_or_dict: str | TensorDict,
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """
        Load the parameters of :meth:`get_parameters` (per-term optimizer states included) from a dict or a saved zip.

        :param load_path_or_dict: a saved model's path, or a dict of state dicts
        :param exact_match: if True, the policy and optimizer state dicts must all be given
        :param device: device on which to load the parameters
        """
        params = load_path_or_dict
        if not isinstance(params, dict):
            _, params, _ = load_from_zip_file(params, device=device)
        params = dict(params or {})
        term_states = {name: params.pop(name) for name in list(params) if name.startswith(TERM_OPTIMIZER_PREFIX)}
        super().set_parameters(params, exact_match=exact_match, device=device)
        for name, state in term_states.items():
            optimizer = self.term_optimizers.get(name.removeprefix(TERM_OPTIMIZER_PREFIX))
            if optimizer is not None:
                optimizer.load_state_dict(state)  # type: ignore[arg-type]
