"""
The CRAR networks, built from the paper's appendix (tanh everywhere, last layer linear, "same" padding, stride 1):
the builders (dense layers, convolution stacks), the encoders e(s) and the heads of (x, a): transition τ, reward ρ,
discount g, and Q. Two kinds of abstract state are supported:

- a vector of ``latent_dim`` features (``latent_channels=None``, the default), and
- a structured ``latent_channels x h x w`` feature map that keeps locality (``CnnPolicy`` only), as in the
  paper's key-maze experiment.

The policy (:mod:`sb3_crar.policies`) assembles them; the no-grad speed paths live in :mod:`sb3_crar.inference`,
the fast CPU layers in :mod:`sb3_crar.layers`.
"""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional as F

from sb3_crar.inference import MLP
from sb3_crar.layers import MAX_PATCH_SIZE, PatchConv2d, ToContiguous, WindowMaxPool2d
from sb3_crar.validation import agreed_latent_dim, check_interval, check_module_class, is_int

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


def _conv_output_shape(net: nn.Module, shape: tuple[int, ...]) -> tuple[int, ...]:
    with th.no_grad():
        return tuple(net(th.zeros(1, *shape)).shape[1:])


#: Number of features of a vector abstract state when neither ``latent_dim`` nor ``features_dim`` is given.
DEFAULT_LATENT_DIM = 3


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
    return isinstance(item, (list, tuple)) and len(item) in (2, 3) and all(is_int(v) and v >= 1 for v in item)


class CRARCnnEncoder(BaseFeaturesExtractor):
    """
    The paper's convolutional encoder e(s): images (channel-first, values in [0, 1] after SB3's preprocessing,
    rescaled here to ``input_range``, by default [-1, 1] as in the paper) to an abstract state.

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
    :param activation_fn: the activation after each convolution and each hidden dense layer (default: the paper's
        tanh; beyond the paper, e.g. ``nn.ReLU`` as in SB3's ``NatureCNN``)
    :param input_range: the interval that the [0, 1] images are mapped to before the convolutions (default: the
        paper's (-1, 1); ``(0, 1)`` leaves them as SB3's ``NatureCNN`` reads them)
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        latent_dim: int | None = None,
        latent_channels: int | None = None,
        net_arch: list[int] | None = None,
        convs: str | list[ConvSpec] | None = None,
        features_dim: int | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        input_range: tuple[float, float] = (-1.0, 1.0),
    ):
        shape = observation_space.shape
        if not isinstance(observation_space, spaces.Box) or shape is None or len(shape) != 3:
            raise ValueError(
                f"observation_space: the CNN encoder expects image observations of shape (channels, height, width), "
                f"got {observation_space}. Use 'MlpPolicy' for vector observations."
            )
        check_module_class("activation_fn", activation_fn)
        low, high = check_interval("input_range", input_range)
        latent_dim = agreed_latent_dim(latent_dim=latent_dim, features_dim=features_dim) or DEFAULT_LATENT_DIM
        spec = encoder_trunk(convs)
        if convs in (None, "paper") and min(shape[1:]) < 6:
            raise ValueError(f"observation_space: images must be at least 6x6 for the encoder's poolings, got shape {shape}")
        trunk = conv_stack(shape[0], spec, activation_fn=activation_fn, patch_first=True)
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
                    int(np.prod(trunk_shape)),
                    DEFAULT_NET_ARCH["encoder"] if net_arch is None else net_arch,
                    latent_dim,
                    activation_fn=activation_fn,
                ),
            )
        else:
            out_shape = (latent_channels, *trunk_shape[1:])
            head = nn.Conv2d(trunk_shape[0], latent_channels, 1)
            try:  # the structured reward, discount and Q heads reduce the abstract state further
                with th.random.fork_rng(devices=[]):  # the probe's weights: the seeded networks' do not depend on it
                    probe = conv_stack(latent_channels, HEAD_CONVS)
                _conv_output_shape(probe, out_shape)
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
        self.input_scale, self.input_shift = high - low, low  # [0, 1] -> [low, high]
        # channels-last (NHWC) convolution weights: the convolutions then run and return NHWC, where oneDNN's
        # convolutions and PyTorch's max-pooling are several times faster on CPU than in NCHW; the dense layers
        # read the features in NCHW order (flatten copies), so the function and its parameters are unchanged
        self.to(memory_format=th.channels_last)  # type: ignore[call-overload]

    def forward(self, observations: th.Tensor) -> th.Tensor:
        features = self.trunk(observations * self.input_scale + self.input_shift)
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
        if not isinstance(sizes, (list, tuple)) or not all(is_int(size) and size >= 1 for size in sizes):
            where = "net_arch" if isinstance(net_arch, (list, tuple)) else f"net_arch[{part!r}]"
            raise ValueError(f"{where}: hidden layer sizes must be a list of integers >= 1, got {sizes!r}")
    return {part: [int(size) for size in sizes] for part, sizes in parts.items()}
