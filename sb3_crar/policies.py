"""Policies of CRAR: the encoder, the model heads (transition, reward, discount), the Q head and their targets.

Default architectures follow the paper's appendix (tanh everywhere, last layer linear, "same" padding, stride 1).
Two kinds of abstract state are supported:

- a vector of ``latent_dim`` features (``latent_channels=None``, the default), and
- a structured ``latent_channels x h x w`` feature map that keeps locality (``CnnPolicy`` only), as in the
  paper's key-maze experiment.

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
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_crar.layers import MAX_PATCH_SIZE, PatchConv2d, ToContiguous, WindowMaxPool2d
from sb3_crar.planning import MAX_PLANNING_NODES, check_planning_tree, plan

#: Hidden layer sizes of the dense parts, from the paper's appendix.
DEFAULT_NET_ARCH: dict[str, list[int]] = {
    "encoder": [200, 100, 50, 10],
    "transition": [10, 30, 30, 10],
    "reward": [10, 50, 20],
    "discount": [10, 50, 20],
    "q": [20, 50, 20],
    # dense layers after the convolutional head of the structured reward/discount/Q heads
    "structured_head": [200, 50, 20],
    # the optional decoder of the auto-encoder ablation (the encoder's dense layers, mirrored)
    "decoder": [10, 50, 100, 200],
}


class InferenceWeights:
    """
    Tensors derived from some parameters for inference (e.g. concatenated weights), rebuilt whenever one of the
    parameters changes through an in-place operation on it (an optimizer step, ``load_state_dict``: each bumps the
    parameter's version counter) or moves to another device (which swaps its storage). A write through ``.data``
    (SB3's ``polyak_update`` does so) bumps nothing and is not seen: use it only for parameters that are not written
    that way.

    :param parameters: the parameters the tensors derive from (the same objects live through all of the above)
    :param build: computes the derived tensors from the parameters' current values (called without gradient)
    """

    def __init__(self, parameters: list[nn.Parameter], build: Any):
        self.parameters = parameters
        self.build = build
        self._key: list[tuple[int, int]] | None = None
        self._value: Any = None

    def get(self) -> Any:
        """:return: the derived tensors, up to date with the parameters"""
        key = [(param.data_ptr(), param._version) for param in self.parameters]
        if key != self._key:
            with th.no_grad():
                self._value = self.build()
            self._key = key
        return self._value


class MLP(nn.Sequential):
    """
    Dense layers: an ``nn.Sequential`` of ``Linear`` and activation modules (so its parameters keep the usual names),
    whose forward calls ``F.linear`` and ``th.tanh`` directly instead of calling each module. The same function with
    less Python overhead per layer: these heads are small, and the planner calls them on a few nodes at a time.

    Without gradient (acting, planning, the targets of a step) on a batch of vectors, each layer is one ``th.addmm``
    on the live parameters, read from a list made once (no module attribute lookups, no ``aten::linear`` wrapper).
    Nothing derived from the weights is kept, so every write reaches it, including the ``.data`` copies of SB3's
    ``polyak_update``, which bump no version counter.
    """

    _inference: list[tuple[th.Tensor | None, th.Tensor, bool]] | None = None

    def _inference_layers(self) -> list[tuple[th.Tensor | None, th.Tensor, bool]] | None:
        """:return: ``(bias, weight, tanh after it)`` per linear layer (the parameters themselves), or None when the
        layers are not Linear, each followed by at most one Tanh"""
        layers: list[tuple[th.Tensor | None, th.Tensor, bool]] = []
        previous: type[nn.Module] | None = None
        for module in self:
            kind = type(module)
            if kind is nn.Linear:
                assert isinstance(module, nn.Linear)
                layers.append((module.bias, module.weight, False))
            elif kind is nn.Tanh and previous is nn.Linear:
                layers[-1] = (*layers[-1][:2], True)
            else:
                return None
            previous = kind
        return layers

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() == 2 and not th.is_grad_enabled():
            if self._inference is None:
                self._inference = self._inference_layers() or []
            if self._inference:
                for bias, weight, tanh in self._inference:
                    x = F.linear(x, weight) if bias is None else th.addmm(bias, x, weight.t())
                    if tanh:
                        x = th.tanh(x)
                return x
        for module in self:
            if isinstance(module, nn.Linear):
                x = F.linear(x, module.weight, module.bias)
            elif isinstance(module, nn.Tanh):
                x = th.tanh(x)
            else:
                x = module(x)
        return x


def create_mlp(input_dim: int, hidden: list[int], output_dim: int, activation_fn: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    """
    Dense layers with ``activation_fn`` after each hidden layer and a linear output layer.

    :param input_dim: number of input features
    :param hidden: sizes of the hidden layers
    :param output_dim: number of outputs
    :param activation_fn: activation after each hidden layer
    :return: the network
    """
    layers: list[nn.Module] = []
    last = input_dim
    for size in hidden:
        layers += [nn.Linear(last, size), activation_fn()]
        last = size
    layers.append(nn.Linear(last, output_dim))
    return MLP(*layers)


#: One layer of a convolution stack: ``(channels, kernel_size)`` ("same" padding, stride 1),
#: ``(channels, kernel_size, stride)`` (no padding) or ``"poolK"`` (a max-pooling of size K).
ConvSpec = tuple[int, int] | tuple[int, int, int] | str

#: Activations that are non-decreasing, so that a max-pooling commutes with them.
MONOTONE_ACTIVATIONS: tuple[type[nn.Module], ...] = (nn.Tanh, nn.ReLU, nn.Sigmoid, nn.ELU, nn.LeakyReLU, nn.Identity)


def conv_stack(
    in_channels: int, spec: list[ConvSpec], activation_fn: type[nn.Module] = nn.Tanh, patch_first: bool = False
) -> nn.Sequential:
    """
    Convolutions, each followed by ``activation_fn``: ``(channels, kernel_size)`` has "same" padding and stride 1 (the
    paper's), ``(channels, kernel_size, stride)`` no padding and that stride (NatureCNN's); ``"pool2"``/``"pool3"``
    entries are max-poolings of that size. A pooling that follows a monotone activation is applied before it (the
    same function, computed on fewer elements); the convolutions' indices in the ``nn.Sequential`` do not change.

    :param in_channels: input channels
    :param spec: list of ``(channels, kernel_size)``, ``(channels, kernel_size, stride)`` or ``"poolK"``
    :param activation_fn: activation after each convolution
    :param patch_first: compute a small first convolution (a "same" one of at most
        :data:`~sb3_crar.layers.MAX_PATCH_SIZE` input values per output) as a :class:`~sb3_crar.layers.PatchConv2d`,
        which also makes the zero padding of a second "same" convolution of even kernel size when ``activation_fn``
        maps 0 to 0 (the ``ZeroPad2d`` it replaces becomes an ``nn.Identity``): the same function and parameters
    :return: the network
    """
    layers: list[nn.Module] = []
    channels = in_channels
    zero_preserving = issubclass(activation_fn, ZERO_PRESERVING_ACTIVATIONS)
    for item in spec:
        if isinstance(item, str):
            pool = WindowMaxPool2d(int(item.removeprefix("pool")))
            if layers and isinstance(layers[-1], MONOTONE_ACTIVATIONS):
                # max-pool before the activation: the same function (the activation is non-decreasing, so
                # pool(act(z)) = act(pool(z))) with the activation evaluated on 1/k² of the elements
                layers.insert(len(layers) - 1, pool)
            else:
                layers.append(pool)
        elif len(item) == 3:  # strided, no padding (NatureCNN's convolutions)
            out, kernel, stride = item
            layers += [nn.Conv2d(channels, out, kernel, stride=stride), activation_fn()]
            channels = out
        else:
            out, kernel = item
            before = (kernel - 1) // 2  # "same" padding: an even kernel has one more row/column after than before
            padding = (before, kernel - 1 - before, before, kernel - 1 - before)
            even = kernel % 2 == 0
            if patch_first and not layers and channels * kernel * kernel <= MAX_PATCH_SIZE:
                # it draws the initial weights nn.Conv2d would draw, and pads its input itself (an even kernel keeps
                # the index of the ZeroPad2d, so that the convolution's index does not change)
                layers += [nn.Identity()] * even + [PatchConv2d(channels, out, kernel, padding), activation_fn()]
            elif even and len(layers) >= 2 and isinstance(layers[-2], PatchConv2d) and zero_preserving:
                layers[-2].pad_output = padding  # the convolution before the activation makes this zero padding
                layers += [nn.Identity(), nn.Conv2d(channels, out, kernel), activation_fn()]
            elif even:
                layers += [nn.ZeroPad2d(padding), nn.Conv2d(channels, out, kernel), activation_fn()]
            else:
                layers += [nn.Conv2d(channels, out, kernel, padding=kernel // 2), activation_fn()]
            channels = out
    return nn.Sequential(*layers)


#: Activations with f(0) = 0: a zero padding before them is a zero padding after them.
ZERO_PRESERVING_ACTIVATIONS: tuple[type[nn.Module], ...] = (nn.Tanh, nn.ReLU, nn.ELU, nn.LeakyReLU, nn.Identity)


#: The paper's encoder trunk: Conv 8 (2x2), Conv 16 (2x2), MaxPool 2, Conv 32 (3x3), MaxPool 3.
ENCODER_CONVS: list[ConvSpec] = [(8, 2), (16, 2), "pool2", (32, 3), "pool3"]
#: NatureCNN's strided trunk (Mnih et al., 2015): Conv 32 (8x8, stride 4), Conv 64 (4x4, stride 2), Conv 64 (3x3,
#: stride 1), no padding. Far fewer activations than the paper's stride-1 trunk on larger images (at least 36x36).
NATURE_CONVS: list[ConvSpec] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)]
#: The named encoder trunks of :class:`CRARCnnEncoder` (its ``convs`` argument).
ENCODER_TRUNKS: dict[str, list[ConvSpec]] = {"paper": ENCODER_CONVS, "nature": NATURE_CONVS}
#: The paper's convolutional head of the structured reward, discount and Q networks.
HEAD_CONVS: list[ConvSpec] = [(16, 2), (32, 3), "pool2", (16, 2), (4, 1)]
#: The paper's structured transition network (followed by a linear 1x1 convolution to the latent channels).
TRANSITION_CONVS: list[ConvSpec] = [(16, 1), (32, 2), (64, 3), (32, 2), (16, 1)]


def check_action_space(action_space: spaces.Space) -> None:
    """
    Refuse an action space CRAR cannot act in: anything but ``Discrete``, or one not numbered from 0.

    :param action_space: the environment's action space
    """
    if not isinstance(action_space, spaces.Discrete):
        raise TypeError(f"action_space: CRAR supports only gymnasium.spaces.Discrete action spaces, got {action_space}")
    if int(action_space.start) != 0:
        raise ValueError(
            f"action_space: actions must be numbered from 0 (Discrete(n, start=0)), got {action_space}; "
            f"wrap the environment to shift its actions"
        )


def _conv_output_shape(net: nn.Module, shape: tuple[int, ...]) -> tuple[int, ...]:
    with th.no_grad():
        return tuple(net(th.zeros(1, *shape)).shape[1:])


#: Number of features of a vector abstract state when neither ``latent_dim`` nor ``features_dim`` is given.
DEFAULT_LATENT_DIM = 3


def agreed_latent_dim(**given: int | None) -> int | None:
    """
    The one number of abstract-state features that several names give (``latent_dim`` and its alias
    ``features_dim``): each given value must be an integer >= 1, and all the given ones must agree.

    :param given: name of the parameter (as the error message calls it) -> its value, or None when not given
    :return: the agreed value, or None when none is given
    :raises ValueError: naming the parameter of a bad value, or both parameters when two values differ
    """
    named = {name: value for name, value in given.items() if value is not None}
    for name, value in named.items():
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name}: the abstract state needs at least one feature (an integer >= 1), got {value!r}")
    values = {int(value) for value in named.values()}
    if len(values) > 1:
        shown = " and ".join(f"{name}={value!r}" for name, value in named.items())
        raise ValueError(
            f"{shown} disagree: both give the number of abstract-state features; pass only one of them (or the same value)"
        )
    return values.pop() if values else None


def encoder_trunk(convs: str | list[ConvSpec] | None) -> list[ConvSpec]:
    """
    The layers of :class:`CRARCnnEncoder`'s convolutional trunk.

    :param convs: None or ``"paper"`` (:data:`ENCODER_CONVS`, stride 1), ``"nature"`` (:data:`NATURE_CONVS`, strided)
        or an explicit list of :data:`ConvSpec`
    :return: the list of layers
    :raises ValueError: for any other value
    """
    if convs is None:
        return ENCODER_CONVS
    if isinstance(convs, str) and convs in ENCODER_TRUNKS:
        return ENCODER_TRUNKS[convs]
    if isinstance(convs, (list, tuple)) and convs and all(_is_conv_spec(item) for item in convs):
        return [item if isinstance(item, str) else tuple(item) for item in convs]  # type: ignore[misc]
    raise ValueError(
        f"convs: expected None or 'paper' (the paper's stride-1 trunk), 'nature' (NatureCNN's strided convolutions) or "
        f"a non-empty list of (channels, kernel_size), (channels, kernel_size, stride) and 'poolK' entries, got {convs!r}"
    )


def _is_conv_spec(item: Any) -> bool:
    if isinstance(item, str):
        return item.startswith("pool") and item[4:].isdigit() and int(item[4:]) >= 1
    return (
        isinstance(item, (list, tuple))
        and len(item) in (2, 3)
        and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 for v in item)
    )


class CRARCnnEncoder(BaseFeaturesExtractor):
    """
    The paper's convolutional encoder e(s): images (channel-first, values in [0, 1] after SB3's preprocessing,
    rescaled here to [-1, 1] as in the paper) to an abstract state.

    :param observation_space: image observation space ``(C, H, W)``
    :param latent_dim: number of features of a vector abstract state (ignored when ``latent_channels`` is set;
        default 3)
    :param latent_channels: if set, the abstract state is a structured ``latent_channels x h x w`` map
        (the conv trunk then a linear 1x1 convolution)
    :param net_arch: hidden sizes of the dense layers after the conv trunk (vector abstract state)
    :param convs: the convolutional trunk: None or ``"paper"`` (the paper's, stride 1), ``"nature"`` (NatureCNN's
        strided convolutions, with this encoder's tanh, for images of 36x36 pixels or more: several times cheaper on
        large images), or a list
        of ``(channels, kernel_size)`` ("same" padding, stride 1), ``(channels, kernel_size, stride)`` (no padding)
        and ``"poolK"`` entries
    :param features_dim: SB3's name for ``latent_dim`` (an alias: give either, or both with the same value)
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | None = None,
        convs: str | list[ConvSpec] | None = None,
        features_dim: int | None = None,
    ):
        shape = observation_space.shape
        if not isinstance(observation_space, spaces.Box) or shape is None or len(shape) != 3:
            raise ValueError(
                f"observation_space: the CNN encoder expects image observations of shape (channels, height, width), "
                f"got {observation_space}. Use 'MlpPolicy' for vector observations."
            )
        latent_dim = agreed_latent_dim(latent_dim=latent_dim, features_dim=features_dim) or DEFAULT_LATENT_DIM
        spec = encoder_trunk(convs)
        if convs in (None, "paper") and min(shape[1:]) < 6:
            raise ValueError(f"observation_space: images must be at least 6x6 for the encoder's poolings, got shape {shape}")
        trunk = conv_stack(shape[0], spec, patch_first=True)
        try:
            trunk_shape = _conv_output_shape(trunk, shape)
        except RuntimeError as error:  # a kernel larger than the (reduced) image
            raise ValueError(
                f"observation_space: images of shape {shape} are too small for the encoder's convolutions convs={convs!r} "
                f"(NatureCNN's need at least 36x36): {error}"
            ) from error
        if latent_channels is None:
            out_shape: tuple[int, ...] = (latent_dim,)
            head: nn.Module = nn.Sequential(
                nn.Flatten(),
                create_mlp(
                    int(np.prod(trunk_shape)), DEFAULT_NET_ARCH["encoder"] if net_arch is None else net_arch, latent_dim
                ),
            )
        else:
            out_shape = (latent_channels, *trunk_shape[1:])
            head = nn.Conv2d(trunk_shape[0], latent_channels, 1)
            try:  # the structured reward, discount and Q heads reduce the abstract state further
                _conv_output_shape(conv_stack(latent_channels, HEAD_CONVS), out_shape)
            except RuntimeError as error:
                raise ValueError(
                    f"observation_space: images of shape {shape} give a {out_shape[1]}x{out_shape[2]} structured "
                    f"abstract state (latent_channels={latent_channels}), too small for the structured heads' "
                    f"convolutions and pooling (at least 2x2: images of at least 12x12 with the paper's encoder); "
                    f"use a vector abstract state (latent_channels=None) or larger images"
                ) from error
        super().__init__(observation_space, int(np.prod(out_shape)))
        self.latent_shape = out_shape
        self.latent_channels = latent_channels
        self.trunk = trunk
        self.head = head
        # channels-last (NHWC) convolution weights: the convolutions then run and return NHWC, where oneDNN's
        # convolutions and PyTorch's max-pooling are several times faster on CPU than in NCHW; the dense layers
        # read the features in NCHW order (flatten copies), so the function and its parameters are unchanged
        self.to(memory_format=th.channels_last)  # type: ignore[call-overload]

    def forward(self, observations: th.Tensor) -> th.Tensor:
        features = self.trunk(observations * 2.0 - 1.0)
        if self.latent_channels is None:  # the dense head reads the features in NCHW order
            features = ToContiguous.apply(features)
        return self.head(features)


class CRARMlpEncoder(BaseFeaturesExtractor):
    """
    A dense encoder e(s) for vector observations: Dense 200, 100, 50, 10 (tanh), then a linear layer to ``latent_dim``.

    :param observation_space: the (flattened) observation space
    :param latent_dim: number of features of the abstract state (default 3)
    :param latent_channels: must be None (a structured abstract state needs the CNN encoder)
    :param net_arch: hidden sizes of the dense layers
    :param features_dim: SB3's name for ``latent_dim`` (an alias: give either, or both with the same value)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | None = None,
        features_dim: int | None = None,
    ):
        if latent_channels is not None:
            raise ValueError("latent_channels: a structured abstract state needs 'CnnPolicy' (image observations)")
        latent_dim = agreed_latent_dim(latent_dim=latent_dim, features_dim=features_dim) or DEFAULT_LATENT_DIM
        super().__init__(observation_space, latent_dim)
        n_input = int(spaces.utils.flatdim(observation_space))
        self.latent_shape: tuple[int, ...] = (latent_dim,)
        self.net = nn.Sequential(
            nn.Flatten(), create_mlp(n_input, DEFAULT_NET_ARCH["encoder"] if net_arch is None else net_arch, latent_dim)
        )

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)


#: The encoders that take ``latent_dim``, ``latent_channels`` and ``net_arch`` (their subclasses too).
CRAR_ENCODERS: tuple[type[BaseFeaturesExtractor], ...] = (CRARCnnEncoder, CRARMlpEncoder)


class ActionConditionedHead(nn.Module):
    """
    A network of ``(x, a)``: the one-hot action is concatenated to a vector abstract state, or broadcast as
    ``n_actions`` constant planes over a structured one. Serves the transition, reward and discount models.

    :param latent_shape: shape of the abstract state, ``(n,)`` or ``(C, h, w)``
    :param n_actions: number of discrete actions
    :param body: the network applied to the concatenation
    """

    def __init__(self, latent_shape: tuple[int, ...], n_actions: int, body: nn.Module):
        super().__init__()
        self.latent_shape = latent_shape
        self.n_actions = n_actions
        self.body = body

    def condition(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        The body's input: ``x`` and the one-hot actions, concatenated along the features (or channels).

        :param x: abstract states, shape ``(batch, *latent_shape)``
        :param actions: the actions, shape ``(batch,)``
        :return: the input of :attr:`body`
        """
        one_hot = F.one_hot(actions.long().flatten(), self.n_actions).to(x.dtype)
        if len(self.latent_shape) == 3:
            one_hot = one_hot[:, :, None, None].expand(-1, -1, *self.latent_shape[1:])
        return th.cat([x, one_hot], dim=1)

    def forward(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.body(self.condition(x, actions))


class FusedModelStep:
    """
    The transition, reward and discount heads of a vector abstract state as one inference-only computation: what the
    planner calls at every tree level, in fewer and larger operations. The same function as the three heads (up to
    floating-point rounding): their first layers, which all read the same input (x, one-hot a), become one matrix
    product whose one-hot part is a row lookup, ``W [x; e_a] + b = W_x x + (W_a^T + b)[a]``; the reward and discount
    networks (of equal depth) then run as one network with block-diagonal weights.

    The fused weights are rebuilt whenever a parameter of the heads changes (:class:`InferenceWeights`: optimizer
    steps and ``load_state_dict`` bump the version counters; a write through ``.data`` would not be seen, and none
    reaches these online heads: the polyak updates write the target networks).

    :param transition: τ's head
    :param reward: ρ's head
    :param discount: g's head
    """

    def __init__(
        self, transition: "ActionConditionedHead", reward: "ActionConditionedHead", discount: "ActionConditionedHead"
    ):
        self.heads = (transition, reward, discount)
        self.weights = InferenceWeights([param for head in self.heads for param in head.parameters()], self._build)

    @staticmethod
    def supports(transition: nn.Module, reward: nn.Module, discount: nn.Module) -> bool:
        """
        :return: whether the three heads are dense tanh networks of a vector abstract state, with reward and discount
            of the same depth (what the fusion handles)
        """
        layers = []
        for head in (transition, reward, discount):
            body = getattr(head, "body", None)
            if not isinstance(body, MLP) or len(getattr(head, "latent_shape", ())) != 1:
                return False
            kinds = [type(m) for m in body]
            if kinds[-1] is not nn.Linear or any(k not in (nn.Linear, nn.Tanh) for k in kinds):
                return False
            if any(kinds[i] is kinds[i + 1] for i in range(len(kinds) - 1)):
                return False
            layers.append(kinds.count(nn.Linear))
        return layers[1] == layers[2]

    def _build(self) -> dict[str, Any]:
        bodies = [head.body for head in self.heads]
        assert all(isinstance(body, MLP) for body in bodies)  # see supports()
        transition, reward, discount = ([m for m in body.children() if isinstance(m, nn.Linear)] for body in bodies)
        latent = self.heads[0].latent_shape[0]
        first = [transition[0], reward[0], discount[0]]
        weight = th.cat([layer.weight for layer in first])  # (H_τ + H_ρ + H_g, latent + n_actions)
        bias = th.cat([layer.bias for layer in first])
        split, width = transition[0].out_features, weight.shape[0]
        chains: dict[str, list[tuple[th.Tensor, th.Tensor]]] = {
            "transition": [(layer.bias, layer.weight.t().contiguous()) for layer in transition[1:]],
            "reward_discount": [
                (th.cat([r.bias, g.bias]), th.block_diag(r.weight, g.weight).t().contiguous())
                for r, g in zip(reward[1:], discount[1:], strict=True)
            ],
        }
        # Each chain's first layer reads the whole shared hidden layer, with zero weights on the other chain's part
        # (no slicing of the hidden layer).
        for name, rows in (("transition", slice(0, split)), ("reward_discount", slice(split, width))):
            layer_bias, weight_t = chains[name][0]
            padded = weight_t.new_zeros(width, weight_t.shape[1])
            padded[rows] = weight_t
            chains[name][0] = (layer_bias, padded)
        return {
            "first_x": weight[:, :latent].t().contiguous(),
            "first_table": (weight[:, latent:].t() + bias).contiguous(),  # (n_actions, H): W_a^T + b
            **chains,
        }

    def __call__(self, x: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param x: abstract states ``(batch, latent_dim)``
        :param actions: one action per state ``(batch,)``
        :return: ρ(x, a) ``(batch,)``, g(x, a) ``(batch,)`` and x + τ(x, a)
        """
        w = self.weights.get()
        hidden = th.tanh(th.addmm(w["first_table"].index_select(0, actions.flatten()), x, w["first_x"]))
        out = []
        for chain in (w["transition"], w["reward_discount"]):
            h = hidden
            for j, (bias, weight_t) in enumerate(chain):
                h = th.addmm(bias, h, weight_t)
                if j < len(chain) - 1:
                    h = th.tanh(h)
            out.append(h)
        tau, reward_discount = out
        reward, discount = reward_discount.unbind(1)
        return reward, discount, x + tau


def make_transition_net(latent_shape: tuple[int, ...], n_actions: int, hidden: list[int]) -> ActionConditionedHead:
    """
    τ(x, a): the change of abstract state, so that x' = x + τ(x, a).

    :param latent_shape: shape of the abstract state
    :param n_actions: number of actions
    :param hidden: hidden sizes (vector abstract state)
    :return: the transition network
    """
    if len(latent_shape) == 1:
        body: nn.Module = create_mlp(latent_shape[0] + n_actions, hidden, latent_shape[0])
    else:
        convs = conv_stack(latent_shape[0] + n_actions, TRANSITION_CONVS)
        last_channels = [spec[0] for spec in TRANSITION_CONVS if isinstance(spec, tuple)][-1]
        body = nn.Sequential(convs, nn.Conv2d(last_channels, latent_shape[0], 1))
    return ActionConditionedHead(latent_shape, n_actions, body)


def _structured_head(in_shape: tuple[int, ...], hidden: list[int], n_out: int) -> nn.Sequential:
    convs = conv_stack(in_shape[0], HEAD_CONVS)
    n_flat = int(np.prod(_conv_output_shape(convs, in_shape)))
    return nn.Sequential(convs, nn.Flatten(), create_mlp(n_flat, hidden, n_out))


def make_scalar_net(latent_shape: tuple[int, ...], n_actions: int, hidden: list[int]) -> ActionConditionedHead:
    """
    A scalar model of ``(x, a)``: the reward model ρ or the discount model g.

    :param latent_shape: shape of the abstract state
    :param n_actions: number of actions
    :param hidden: hidden sizes of the dense layers
    :return: the network, whose output has shape ``(batch, 1)``
    """
    if len(latent_shape) == 1:
        body: nn.Module = create_mlp(latent_shape[0] + n_actions, hidden, 1)
    else:
        body = _structured_head((latent_shape[0] + n_actions, *latent_shape[1:]), hidden, 1)
    return ActionConditionedHead(latent_shape, n_actions, body)


def make_decoder(latent_shape: tuple[int, ...], observation_space: spaces.Space, hidden: list[int]) -> nn.Module:
    """
    d(x): dense layers from the (flattened) abstract state to the observation, for the auto-encoder ablation.

    :param latent_shape: shape of the abstract state
    :param observation_space: the observation space (the output has its shape)
    :param hidden: hidden sizes of the dense layers
    :return: the decoder
    """
    shape = observation_space.shape or (int(spaces.utils.flatdim(observation_space)),)
    return nn.Sequential(
        nn.Flatten(), create_mlp(int(np.prod(latent_shape)), hidden, int(np.prod(shape))), nn.Unflatten(1, tuple(shape))
    )


def make_q_net(latent_shape: tuple[int, ...], n_actions: int, hidden: list[int]) -> nn.Module:
    """
    Q(x, ·): one value per action.

    :param latent_shape: shape of the abstract state
    :param n_actions: number of actions
    :param hidden: hidden sizes of the dense layers
    :return: the Q network
    """
    if len(latent_shape) == 1:
        return create_mlp(latent_shape[0], hidden, n_actions)
    return _structured_head(latent_shape, hidden, n_actions)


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


def parse_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> dict[str, list[int]]:
    """
    The parts of the architecture a user's ``net_arch`` sets.

    :param net_arch: None; a list of hidden layer sizes, the Q head's (what ``net_arch`` means for SB3's DQN); or a
        dict with keys among :data:`DEFAULT_NET_ARCH`, one list of hidden layer sizes per part
    :return: part -> hidden layer sizes, only the parts given (a list gives ``{"q": net_arch}``)
    :raises ValueError: for another type, an unknown key or a size that is not an integer >= 1
    """
    if net_arch is None:
        return {}
    if isinstance(net_arch, (list, tuple)):
        parts = {"q": net_arch}
    elif isinstance(net_arch, dict):
        unknown = set(net_arch) - set(DEFAULT_NET_ARCH)
        if unknown:
            raise ValueError(f"net_arch: unknown keys {sorted(unknown)}; accepted keys are {sorted(DEFAULT_NET_ARCH)}")
        parts = dict(net_arch)
    else:
        raise ValueError(
            f"net_arch: expected a list of hidden layer sizes (the Q head's, as for DQN) or a dict with keys among "
            f"{sorted(DEFAULT_NET_ARCH)}, got {net_arch!r}"
        )
    for part, sizes in parts.items():
        if not isinstance(sizes, (list, tuple)) or not all(
            isinstance(size, (int, np.integer)) and not isinstance(size, bool) and size >= 1 for size in sizes
        ):
            where = "net_arch" if isinstance(net_arch, (list, tuple)) else f"net_arch[{part!r}]"
            raise ValueError(f"{where}: hidden layer sizes must be a list of integers >= 1, got {sizes!r}")
    return {part: [int(size) for size in sizes] for part, sizes in parts.items()}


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
    encoder rescales them to [-1, 1] itself.

    :param observation_space: Observation space
    :param action_space: Action space (Discrete)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param latent_dim: number of features of a vector abstract state (default: 3 with the CRAR encoders, the
        extractor's ``features_dim`` with another extractor)
    :param latent_channels: if set, a structured abstract state with this many channels (``CnnPolicy`` only)
    :param net_arch: a list: the Q head's hidden layer sizes (as for DQN); a dict: hidden layer sizes per part
        (see above); None: the paper's sizes
    :param planning_depth: planning depth D used to act
    :param planning_branching: actions expanded per tree level (see :func:`sb3_crar.planning.resolve_branching`)
    :param features_extractor_class: the encoder class, any ``BaseFeaturesExtractor`` (see above)
    :param features_extractor_kwargs: keyword arguments for the encoder
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, RMSprop by default (as the paper)
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param decoder: also build a decoder d(x) to the observation (the auto-encoder ablation's reconstruction loss;
        CRAR sets it when ``loss_weights["reconstruction"] > 0``)
    :param max_planning_nodes: the most nodes the planning tree of one observation may have; larger planning
        settings are refused (see :func:`sb3_crar.planning.check_planning_tree`)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        planning_depth: int = 1,
        planning_branching: int | list[int] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = CRARMlpEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.RMSprop,
        optimizer_kwargs: dict[str, Any] | None = None,
        decoder: bool = False,
        max_planning_nodes: int = MAX_PLANNING_NODES,
    ):
        check_action_space(action_space)
        if latent_channels is not None and (not isinstance(latent_channels, (int, np.integer)) or latent_channels < 1):
            raise ValueError(
                f"latent_channels: must be None (vector abstract state) or an integer >= 1, got {latent_channels!r}"
            )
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
        self.max_planning_nodes = max_planning_nodes
        self.planning_depth = planning_depth
        self.planning_branching = planning_branching
        self.with_decoder = bool(decoder)
        self._build(lr_schedule)

    # -- planning settings, validated on every change --------------------------------------------------------------
    @property
    def max_planning_nodes(self) -> int:
        """The most nodes the planning tree of one observation may have."""
        return self._max_planning_nodes

    @max_planning_nodes.setter
    def max_planning_nodes(self, max_nodes: int) -> None:
        if hasattr(self, "_planning_branching"):
            check_planning_tree(self._planning_branching, self._planning_depth, self.n_actions, max_nodes)
        else:
            check_planning_tree(None, 0, self.n_actions, max_nodes)
        self._max_planning_nodes: int = int(max_nodes)

    @property
    def planning_depth(self) -> int:
        """Planning depth D (0: act greedily on Q)."""
        return self._planning_depth

    @planning_depth.setter
    def planning_depth(self, depth: int) -> None:
        if not isinstance(depth, (int, np.integer)) or isinstance(depth, bool) or depth < 0:
            raise ValueError(f"planning_depth: must be an integer >= 0, got {depth!r}")
        if hasattr(self, "_planning_branching"):
            check_planning_tree(self._planning_branching, depth, self.n_actions, self.max_planning_nodes)
        self._planning_depth = int(depth)

    @property
    def planning_branching(self) -> int | list[int] | None:
        """Actions expanded per tree level (None: all at the root, 2 below)."""
        return self._planning_branching

    @planning_branching.setter
    def planning_branching(self, branching: int | list[int] | None) -> None:
        check_planning_tree(branching, self.planning_depth, self.n_actions, self.max_planning_nodes)
        self._planning_branching = list(branching) if isinstance(branching, (list, tuple)) else branching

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
            if given is None or len(tuple(given)) != 3 or int(tuple(given)[0]) != self.latent_channels:
                raise ValueError(
                    f"latent_channels: a structured abstract state of {self.latent_channels} channels needs an encoder "
                    f"that exposes latent_shape = (latent_channels, h, w) = ({self.latent_channels}, h, w) and returns "
                    f"(batch, latent_channels, h, w); {name} has latent_shape={given!r}. Use the CRAR encoder "
                    f"(CRARCnnEncoder), or drop latent_channels for a vector abstract state of features_dim features"
                )
            shape = tuple(int(n) for n in given)  # type: ignore[union-attr]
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
        """Copy the encoder and Q network into their targets (θe⁻ ← θe, θQ⁻ ← θQ)."""
        self.encoder_target.load_state_dict(self.encoder.state_dict())
        self.q_net_target.load_state_dict(self.q_net.state_dict())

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
        # the tree's size is checked before anything runs (max_planning_nodes may have changed since the setters)
        branching = (
            check_planning_tree(self.planning_branching, self.planning_depth, self.n_actions, self.max_planning_nodes)
            if self.planning_depth > 0
            else []
        )
        with th.inference_mode():
            x = self.encode(obs)
            if not branching:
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
                planning_depth=self.planning_depth,
                planning_branching=self.planning_branching,
                max_planning_nodes=self.max_planning_nodes,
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
    CRAR policy for image observations: the paper's convolutional encoder.

    :param observation_space: Observation space
    :param action_space: Action space (Discrete)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param latent_dim: number of features of a vector abstract state (see :class:`CRARPolicy`)
    :param latent_channels: if set, a structured abstract state with this many channels
    :param net_arch: a list: the Q head's hidden layer sizes (as for DQN); a dict: per part (see :class:`CRARPolicy`)
    :param planning_depth: planning depth D used to act
    :param planning_branching: actions expanded per tree level
    :param features_extractor_class: the encoder class: :class:`CRARCnnEncoder` (the paper's; ``convs="nature"``
        for NatureCNN's strided trunk) or any SB3 ``BaseFeaturesExtractor`` such as ``NatureCNN``
    :param features_extractor_kwargs: keyword arguments for the encoder (``features_dim`` is ``latent_dim``'s alias)
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, RMSprop by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param decoder: also build a decoder d(x) to the observation (the auto-encoder ablation's reconstruction loss;
        CRAR sets it when ``loss_weights["reconstruction"] > 0``)
    :param max_planning_nodes: the most nodes the planning tree of one observation may have
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        planning_depth: int = 1,
        planning_branching: int | list[int] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = CRARCnnEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.RMSprop,
        optimizer_kwargs: dict[str, Any] | None = None,
        decoder: bool = False,
        max_planning_nodes: int = MAX_PLANNING_NODES,
    ):
        is_3d_box = isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 3
        if issubclass(features_extractor_class, CRARCnnEncoder) and not (
            is_image_space(observation_space, check_channels=False) or is_3d_box
        ):
            raise ValueError(
                f"observation_space: 'CnnPolicy' expects image observations (channel-first (C, H, W) uint8 images), "
                f"got {observation_space}; use 'MlpPolicy' for vector observations"
            )
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            latent_dim,
            latent_channels,
            net_arch,
            planning_depth,
            planning_branching,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            decoder,
            max_planning_nodes,
        )
