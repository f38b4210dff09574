"""
Policies of CRAR (QR-DQN's anatomy): :class:`CRARPolicy` owns the encoder, the model heads (transition, reward,
discount), the Q head and their targets, and the planning settings it acts with; :class:`CnnPolicy` and
:data:`MlpPolicy` differ only in their default encoder. The networks themselves are built in
:mod:`sb3_crar.networks`.

The policy exposes the paper's functions by name (:meth:`CRARPolicy.encode`, :meth:`CRARPolicy.transition`,
:meth:`CRARPolicy.reward`, :meth:`CRARPolicy.discount`, :meth:`CRARPolicy.q_values`); the losses and the planner
only call those.
"""

import inspect
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import polyak_update
from torch import nn

from sb3_crar.inference import FusedModelStep
from sb3_crar.networks import (
    CRAR_ENCODERS,
    DEFAULT_LATENT_DIM,
    DEFAULT_NET_ARCH,
    CRARCnnEncoder,
    CRARMlpEncoder,
    make_decoder,
    make_q_net,
    make_scalar_net,
    make_transition_net,
    parse_net_arch,
)
from sb3_crar.planning import PlanningField, PlanningSettings, plan
from sb3_crar.validation import agreed_latent_dim, check_action_space, check_image_space, check_int


def _sample_batch(space: spaces.Space, n: int) -> np.ndarray | dict[str, np.ndarray]:
    """``n`` observations sampled from ``space``, stacked (per key for a ``Dict`` space)."""
    samples = [space.sample() for _ in range(n)]
    if isinstance(space, spaces.Dict):
        return {key: np.stack([sample[key] for sample in samples]) for key in space.spaces}
    return np.stack(samples)


def _takes_argument(cls: type, name: str) -> bool:
    """Whether ``cls(...)`` accepts the keyword argument ``name`` (explicitly or through ``**kwargs``)."""
    try:
        parameters = inspect.signature(cls).parameters
    except (TypeError, ValueError):  # no signature to read: let the call decide
        return True
    return name in parameters or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())


class CRARPolicy(BasePolicy):
    """
    CRAR policy: encoder, transition, reward, discount and Q networks, plus a target encoder and Q network.
    Acting (``_predict``) plans in the abstract space with depth ``planning_depth`` (0: greedy in Q).

    ``net_arch`` is read as for SB3's DQN when it is a list: ``net_arch=[64, 64]`` gives the Q head the hidden layers
    [64, 64] (with a structured abstract state, the dense layers after the Q head's convolutions), every other part
    keeping the paper's sizes. A dict sets any part: keys among ``encoder``, ``transition``, ``reward``,
    ``discount``, ``q``, ``structured_head`` (the dense layers after the convolutions of the structured reward,
    discount and, unless ``q`` is given, Q heads) and ``decoder``; missing keys take the paper's sizes
    (:data:`DEFAULT_NET_ARCH`).

    The encoder is the features extractor, any SB3 ``BaseFeaturesExtractor``:

    - the CRAR encoders (:class:`CRARCnnEncoder`, :class:`CRARMlpEncoder` and their subclasses) get ``latent_dim``,
      ``latent_channels``, ``net_arch["encoder"]`` and ``features_extractor_kwargs``, where ``features_dim`` is an
      alias of ``latent_dim``;
    - any other extractor (e.g. SB3's ``NatureCNN``) gets only ``features_extractor_kwargs``, plus
      ``features_dim=latent_dim`` when ``latent_dim`` is given and ``features_dim`` is not; the vector abstract
      state then has ``extractor.features_dim`` features. A structured abstract state (``latent_channels``) needs an
      extractor that exposes ``latent_shape = (latent_channels, h, w)`` and returns ``(batch, latent_channels, h, w)``.

    ``latent_dim`` and ``features_dim`` given with different values are refused. Images reach every extractor as
    SB3's ``preprocess_obs`` leaves them (divided by 255 when ``normalize_images``, so in [0, 1]); the CRAR CNN
    encoder rescales them to its ``input_range`` itself (by default [-1, 1], as the paper).

    :param observation_space: Observation space
    :param action_space: Action space (Discrete)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param latent_dim: number of features of a vector abstract state (default: 3 with the CRAR encoders, the
        extractor's ``features_dim`` with another extractor)
    :param latent_channels: if set, a structured abstract state with this many channels (``CnnPolicy`` only)
    :param net_arch: a list: the Q head's hidden layer sizes (as for DQN); a dict: hidden layer sizes per part
        (see above); None: the paper's sizes
    :param planning: how to plan when acting (depth, branching, node limit; default: ``PlanningSettings()``, depth 1),
        also settable afterwards through ``planning`` or one field at a time (``planning_depth``,
        ``planning_branching``, ``max_planning_nodes``), checked against the action space at each change
    :param features_extractor_class: the encoder class, any ``BaseFeaturesExtractor`` (see above)
    :param features_extractor_kwargs: keyword arguments for the encoder
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, RMSprop by default (as the paper)
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param decoder: also build a decoder d(x) to the observation (the auto-encoder ablation's reconstruction loss;
        CRAR sets it when ``loss_weights["reconstruction"] > 0``)
    """

    planning_depth = PlanningField("depth")
    planning_branching = PlanningField("branching")
    max_planning_nodes = PlanningField("max_nodes")

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        planning: PlanningSettings | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = CRARMlpEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.RMSprop,
        optimizer_kwargs: dict[str, Any] | None = None,
        decoder: bool = False,
    ):
        check_action_space(action_space)
        if latent_channels is not None:
            check_int("latent_channels", latent_channels, 1, "must be None (vector abstract state) or an integer >= 1")
        arch_parts = parse_net_arch(net_arch)
        extractor_kwargs = dict(features_extractor_kwargs or {})
        crar_encoder = issubclass(features_extractor_class, CRAR_ENCODERS)
        aliases = {"latent_dim": latent_dim, "features_extractor_kwargs['features_dim']": extractor_kwargs.get("features_dim")}
        if crar_encoder:
            aliases["features_extractor_kwargs['latent_dim']"] = extractor_kwargs.get("latent_dim")
        agreed = agreed_latent_dim(**aliases)
        if not crar_encoder and latent_dim is not None and not _takes_argument(features_extractor_class, "features_dim"):
            raise ValueError(
                f"latent_dim: {features_extractor_class.__name__} takes no features_dim argument, so its number of "
                f"features cannot be set; drop latent_dim (the abstract state has the extractor's features_dim features)"
            )
        if optimizer_kwargs is None and optimizer_class is th.optim.RMSprop:
            # the paper's RMSprop; foreach: one multi-tensor update instead of one per parameter (same arithmetic)
            optimizer_kwargs = {"alpha": 0.9, "eps": 1e-4, "foreach": True}
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.n_actions = int(action_space.n)
        self._crar_encoder = crar_encoder
        #: the number of features of a vector abstract state (a custom extractor's ``features_dim``, once built)
        self.latent_dim = DEFAULT_LATENT_DIM if agreed is None else agreed
        self._user_latent_dim = latent_dim
        self.latent_channels = None if latent_channels is None else int(latent_channels)
        self.net_arch = {**DEFAULT_NET_ARCH, **arch_parts}
        # the Q head's dense layers: net_arch["q"] when given (a list sets it), else structured_head on a structured
        # abstract state (the paper's) and q on a vector one
        self._q_given = "q" in arch_parts
        self._user_net_arch = net_arch
        self.planning = PlanningSettings() if planning is None else planning
        self.with_decoder = bool(decoder)
        self._build(lr_schedule)

    # -- planning settings: one value, checked against the action space when set --------------------------------
    @property
    def planning(self) -> PlanningSettings:
        """How the policy plans to act (see :class:`~sb3_crar.planning.PlanningSettings`)."""
        return self._planning

    @planning.setter
    def planning(self, settings: PlanningSettings) -> None:
        if not isinstance(settings, PlanningSettings):
            raise TypeError(f"planning: expected a sb3_crar.planning.PlanningSettings, got {settings!r}")
        settings.check(self.n_actions)
        self._planning = settings

    # -- networks ----------------------------------------------------------------------------------------------------
    def _encoder_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of the encoder class (see the class docstring for the rule)."""
        if self._crar_encoder:
            own = {k: v for k, v in self.features_extractor_kwargs.items() if k not in ("features_dim", "latent_dim")}
            return {
                "latent_dim": self.latent_dim,
                "latent_channels": self.latent_channels,
                "net_arch": self.net_arch["encoder"],
                **own,
            }
        kwargs = dict(self.features_extractor_kwargs)
        if self._user_latent_dim is not None:
            kwargs.setdefault("features_dim", self.latent_dim)
        return kwargs

    def _make_encoder(self) -> BaseFeaturesExtractor:
        return self.features_extractor_class(self.observation_space, **self._encoder_kwargs()).to(self.device)

    def _encoder_latent_shape(self, encoder: BaseFeaturesExtractor) -> tuple[int, ...]:
        """
        The abstract state's shape for ``encoder``; a custom extractor's is checked on two sampled observations.

        :param encoder: the (online) encoder
        :return: ``(latent_dim,)`` or ``(latent_channels, h, w)``
        :raises ValueError: when a custom extractor cannot give the requested abstract state
        """
        if self._crar_encoder:
            return tuple(encoder.latent_shape)  # type: ignore[arg-type]
        name = type(encoder).__name__
        if self.latent_channels is None:
            shape: tuple[int, ...] = (int(encoder.features_dim),)
        else:
            given = getattr(encoder, "latent_shape", None)
            given_shape = () if given is None else tuple(given)
            if len(given_shape) != 3 or int(given_shape[0]) != self.latent_channels:
                raise ValueError(
                    f"latent_channels: a structured abstract state of {self.latent_channels} channels needs an encoder "
                    f"that exposes latent_shape = (latent_channels, h, w) = ({self.latent_channels}, h, w) and returns "
                    f"(batch, latent_channels, h, w); {name} has latent_shape={given!r}. Use the CRAR encoder "
                    f"(CRARCnnEncoder), or drop latent_channels for a vector abstract state of features_dim features"
                )
            shape = tuple(int(n) for n in given_shape)
        obs, _ = self.obs_to_tensor(_sample_batch(self.observation_space, 2))
        was_training = encoder.training
        encoder.train(False)
        with th.no_grad():
            out = encoder(self._preprocess(obs))
        encoder.train(was_training)
        if tuple(out.shape) != (2, *shape):
            raise ValueError(
                f"features_extractor_class: {name} returns features of shape {tuple(out.shape[1:])} for one observation, "
                f"but the abstract state should have shape {shape} "
                + ("(its features_dim)" if self.latent_channels is None else "(its latent_shape)")
            )
        return shape

    def _build(self, lr_schedule: Schedule) -> None:
        """
        Create the networks and the optimizer.

        :param lr_schedule: Learning rate schedule; lr_schedule(1) is the initial learning rate
        """
        self.encoder = self._make_encoder()
        self.latent_shape: tuple[int, ...] = self._encoder_latent_shape(self.encoder)
        if len(self.latent_shape) == 1:
            self.latent_dim = self.latent_shape[0]
        arch, n_act = self.net_arch, self.n_actions
        structured = len(self.latent_shape) == 3
        q_hidden = arch["q"] if self._q_given or not structured else arch["structured_head"]
        self.transition_net = make_transition_net(self.latent_shape, n_act, arch["transition"])
        self.reward_net = make_scalar_net(self.latent_shape, n_act, arch["structured_head"] if structured else arch["reward"])
        self.discount_net = make_scalar_net(
            self.latent_shape, n_act, arch["structured_head"] if structured else arch["discount"]
        )
        self.q_net = make_q_net(self.latent_shape, n_act, q_hidden)
        self._fused_model_step: FusedModelStep | None = None
        if FusedModelStep.supports(self.transition_net, self.reward_net, self.discount_net):
            self._fused_model_step = FusedModelStep(self.transition_net, self.reward_net, self.discount_net)
        self.decoder_net: nn.Module | None = None
        if self.with_decoder:
            self.decoder_net = make_decoder(self.latent_shape, self.observation_space, arch["decoder"])
        self.encoder_target = self._make_encoder()
        self.q_net_target = make_q_net(self.latent_shape, n_act, q_hidden)
        self.to(self.device)
        self.update_target()
        self.encoder_target.train(False)
        self.q_net_target.train(False)
        for param in self.target_parameters():
            param.requires_grad_(False)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.online_parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _online_modules(self) -> list[nn.Module]:
        modules = [self.encoder, self.transition_net, self.reward_net, self.discount_net, self.q_net]
        return modules if self.decoder_net is None else [*modules, self.decoder_net]

    def online_parameters(self) -> Iterator[nn.Parameter]:
        """The trained parameters: encoder, all heads and the decoder if any (not the target networks)."""
        for module in self._online_modules():
            yield from module.parameters()

    def online_target_sources(self) -> Iterator[nn.Parameter]:
        """The parameters copied into the targets: encoder then Q network (same order as :meth:`target_parameters`)."""
        yield from self.encoder.parameters()
        yield from self.q_net.parameters()

    def target_parameters(self) -> Iterator[nn.Parameter]:
        """The parameters of the target encoder and target Q network."""
        yield from self.encoder_target.parameters()
        yield from self.q_net_target.parameters()

    def update_target(self) -> None:
        """Copy the encoder and Q network into their targets (θe⁻ ← θe, θQ⁻ ← θQ), buffers included."""
        self.encoder_target.load_state_dict(self.encoder.state_dict())
        self.q_net_target.load_state_dict(self.q_net.state_dict())

    def refresh_targets(self, tau: float) -> None:
        """
        The target refresh of a gradient step: θ⁻ ← τ θ + (1 − τ) θ⁻ for the parameters of the target encoder and Q
        network (SB3's ``polyak_update``; τ = 1 copies them, τ = 0 keeps the targets frozen), and their buffers
        (state that is not a parameter, e.g. BatchNorm's running statistics) copied, as SB3's DQN copies them.

        :param tau: the soft update coefficient
        """
        polyak_update(self.online_target_sources(), self.target_parameters(), tau)
        with th.no_grad():
            for online, target in ((self.encoder, self.encoder_target), (self.q_net, self.q_net_target)):
                for source, buffer in zip(online.buffers(), target.buffers(), strict=True):
                    buffer.copy_(source)

    # -- the paper's functions ---------------------------------------------------------------------------------------
    def _preprocess(self, obs: PyTorchObs) -> th.Tensor:
        return preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)  # type: ignore[return-value]

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """x = e(s; θe): the abstract state of (raw) observations."""
        return self.encoder(self._preprocess(obs))

    def encode_target(self, obs: PyTorchObs) -> th.Tensor:
        """x = e(s; θe⁻): the abstract state under the target encoder."""
        return self.encoder_target(self._preprocess(obs))

    def transition(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """τ(x, a): the predicted change of abstract state."""
        return self.transition_net(x, actions)

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """x' = x + τ(x, a): the predicted next abstract state."""
        return x + self.transition_net(x, actions)

    def reward(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """ρ(x, a): the predicted reward, shape ``(batch,)``."""
        return self.reward_net(x, actions).squeeze(-1)

    def discount(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """g(x, a): the predicted discount (0 at a terminal transition), shape ``(batch,)``."""
        return self.discount_net(x, actions).squeeze(-1)

    def model_step(self, x: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        ρ(x, a), g(x, a) and x' = x + τ(x, a) together, the action-conditioned input built once for the three heads
        (what the planner needs at every tree level). Without gradient, on a vector abstract state with the dense
        heads, one fused computation (:class:`FusedModelStep`).

        :param x: abstract states, shape ``(batch, *latent_shape)``
        :param actions: the actions, shape ``(batch,)``
        :return: the rewards ``(batch,)``, the discounts ``(batch,)`` and the next abstract states
        """
        if self._fused_model_step is not None and not th.is_grad_enabled():
            return self._fused_model_step(x, actions)
        conditioned = self.transition_net.condition(x, actions)
        reward = self.reward_net.body(conditioned).squeeze(-1)
        discount = self.discount_net.body(conditioned).squeeze(-1)
        return reward, discount, x + self.transition_net.body(conditioned)

    def q_values(self, x: th.Tensor) -> th.Tensor:
        """Q(x, ·; θQ), shape ``(batch, n_actions)``."""
        return self.q_net(x)

    def decode(self, x: th.Tensor) -> th.Tensor:
        """
        d(x): the observation reconstructed from the abstract state, in the preprocessed scale (images in [0, 1]);
        only with ``decoder=True`` (the auto-encoder ablation).
        """
        if self.decoder_net is None:
            raise ValueError("decoder: this policy has no decoder; create it with policy_kwargs=dict(decoder=True)")
        return self.decoder_net(x)

    def preprocess(self, obs: PyTorchObs) -> th.Tensor:
        """The observations as the encoder sees them (images scaled to [0, 1]): the auto-encoder's target."""
        return self._preprocess(obs)

    def q_values_target(self, x: th.Tensor) -> th.Tensor:
        """Q(x, ·; θQ⁻) of the target network."""
        return self.q_net_target(x)

    # -- acting ------------------------------------------------------------------------------------------------------
    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        """
        Act by argmax of Q_plan^D in the abstract space (greedy in Q when D = 0).

        Runs under ``torch.inference_mode`` (inside SB3's ``no_grad``): the actions are never differentiated, and
        inference mode skips autograd's per-operation bookkeeping, which a planning tree of many small calls pays
        at every level.
        """
        branching = self.planning.check(self.n_actions)  # the tree's size, checked before anything is expanded
        with th.inference_mode():
            x = self.encode(obs)
            if not branching:  # D = 0
                return self.q_values(x).argmax(dim=1)
            actions, _ = plan(self, x, branching)
        return actions

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the online networks in training or evaluation mode (the targets stay in evaluation mode).

        :param mode: if true, set to training mode, else set to evaluation mode
        """
        if self.training == mode and all(module.training == mode for module in self._online_modules()):
            return  # already there (SB3's predict() sets evaluation mode on every call)
        for module in self._online_modules():
            module.train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                latent_dim=self._user_latent_dim,
                latent_channels=self.latent_channels,
                net_arch=self._user_net_arch,
                planning=self.planning,
                lr_schedule=self._dummy_schedule,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                decoder=self.with_decoder,
            )
        )
        return data


MlpPolicy = CRARPolicy


class CnnPolicy(CRARPolicy):
    """
    CRAR policy for image observations: :class:`CRARPolicy` with the paper's convolutional encoder as its default
    features extractor.

    :param observation_space: Observation space (channel-first images)
    :param action_space: Action space (Discrete)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param features_extractor_class: the encoder class: :class:`~sb3_crar.networks.CRARCnnEncoder` (the paper's;
        ``convs="nature"`` for NatureCNN's strided trunk) or any SB3 ``BaseFeaturesExtractor`` such as ``NatureCNN``
    :param kwargs: the other arguments of :class:`CRARPolicy`
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] = CRARCnnEncoder,
        **kwargs: Any,
    ):
        if issubclass(features_extractor_class, CRARCnnEncoder):
            check_image_space(observation_space, kwargs.get("normalize_images", True))
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )
