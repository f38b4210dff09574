"""
An SB3 user's own networks: ``net_arch`` as for DQN, any ``BaseFeaturesExtractor`` as the encoder, ``features_dim``;
images already scaled (``normalize_images=False``), another optimizer, the decoder.
"""

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from crar_envs import CatcherEnv
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, NatureCNN
from torch import nn

from sb3_crar import CRAR, losses
from sb3_crar.networks import DEFAULT_NET_ARCH, ENCODER_CONVS, CRARCnnEncoder, CRARMlpEncoder, conv_stack, parse_net_arch
from sb3_crar.offline import collect_random_transitions

TINY = dict(buffer_size=300, learning_starts=250, batch_size=8, target_update_interval=20)


def hidden_sizes(net: nn.Module) -> list[int]:
    """The output sizes of a network's Linear layers, the last one (its output) left out."""
    return [layer.out_features for layer in net.modules() if isinstance(layer, nn.Linear)][:-1]


class FrameEnv(gym.Env):
    """Atari-like frames: 4 stacked 84x84 uint8 images, 3 actions, random rewards, 10-step episodes."""

    observation_space = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._frame(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return self._frame(), float(self.np_random.normal()), self.t >= 10, False, {}

    def _frame(self) -> np.ndarray:
        """A random frame from the env's own generator, so that a seeded env gives the same frames."""
        return self.np_random.integers(0, 256, self.observation_space.shape, dtype=np.uint8)


class TinyMapEncoder(BaseFeaturesExtractor):
    """A custom extractor of a structured abstract state: one strided convolution to a (channels, h, w) map."""

    def __init__(self, observation_space: spaces.Box, channels: int = 2):
        super().__init__(observation_space, channels * 9 * 9)
        self.latent_shape = (channels, 9, 9)
        self.conv = nn.Conv2d(observation_space.shape[0], channels, 4, stride=4)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.tanh(self.conv(observations))


class WrongSizeExtractor(BaseFeaturesExtractor):
    """Claims 4 features, returns 5."""

    def __init__(self, observation_space: spaces.Space):
        super().__init__(observation_space, 4)
        self.linear = nn.Linear(int(spaces.utils.flatdim(observation_space)), 5)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(observations.flatten(1).float())


# -- net_arch --------------------------------------------------------------------------------------------------------
def test_net_arch_list_is_the_q_head_as_for_dqn(tmp_path, make_crar):
    model = make_crar(policy_kwargs=dict(net_arch=[64, 64]))
    policy = model.policy
    assert hidden_sizes(policy.q_net) == hidden_sizes(policy.q_net_target) == [64, 64]
    # every other part keeps the paper's sizes
    assert hidden_sizes(policy.reward_net) == DEFAULT_NET_ARCH["reward"]
    assert hidden_sizes(policy.transition_net) == DEFAULT_NET_ARCH["transition"]
    assert hidden_sizes(policy.encoder) == DEFAULT_NET_ARCH["encoder"]
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    assert loaded.policy_kwargs["net_arch"] == [64, 64]
    assert loaded.policy._get_constructor_parameters()["net_arch"] == [64, 64]  # what the user gave
    assert hidden_sizes(loaded.policy.q_net) == [64, 64]


def test_net_arch_list_on_a_structured_abstract_state(make_crar):
    model = make_crar("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=10, policy_kwargs=dict(latent_channels=3, net_arch=[16]))
    policy = model.policy
    assert hidden_sizes(policy.q_net) == hidden_sizes(policy.q_net_target) == [16]  # after the Q head's convolutions
    assert hidden_sizes(policy.reward_net) == DEFAULT_NET_ARCH["structured_head"]


def test_net_arch_dict_keeps_per_part_control(make_crar):
    arch = {"encoder": [32], "transition": [7], "reward": [6], "discount": [5], "q": [4], "decoder": [9]}
    model = make_crar(loss_weights={"reconstruction": 1.0}, policy_kwargs=dict(net_arch=arch))
    policy = model.policy
    assert hidden_sizes(policy.encoder) == [32] and hidden_sizes(policy.transition_net) == [7]
    assert hidden_sizes(policy.reward_net) == [6] and hidden_sizes(policy.discount_net) == [5]
    assert hidden_sizes(policy.q_net) == [4] and hidden_sizes(policy.decoder_net) == [9]
    assert parse_net_arch(None) == {} and parse_net_arch([8, 8]) == {"q": [8, 8]}
    assert parse_net_arch([]) == {"q": []}  # a linear Q head, as DQN's net_arch=[]


@pytest.mark.parametrize(
    "net_arch, match",
    [
        ([0], r"net_arch: hidden layer sizes must be a list of integers >= 1, got \[0\]"),
        ([64, -1], r"net_arch: .*integers >= 1"),
        ([2.5], r"net_arch: .*integers >= 1"),
        ({"q": [0]}, r"net_arch\['q'\]: .*integers >= 1"),
        ({"transition": 8}, r"net_arch\['transition'\]: .*integers >= 1"),
        ({"actor": [8]}, r"net_arch: unknown keys \['actor'\]; accepted keys are \['decoder', "),
        (64, r"net_arch: expected a list of hidden layer sizes .* or a dict with keys among"),
    ],
)
def test_bad_net_arch_is_refused(net_arch, match, make_crar):
    with pytest.raises(ValueError, match=match):
        make_crar(policy_kwargs=dict(net_arch=net_arch))


@pytest.mark.parametrize("policy, env_id", [("MlpPolicy", "CartPole-v1"), ("CnnPolicy", "CRAR/Catcher-v0")])
def test_the_sb3_policy_kwargs_build_what_they_say(policy, env_id, make_crar):
    """An SB3 user's policy_kwargs (those of the save/load tests): a Q head of 8, an abstract state of 8 features."""
    policy_kwargs = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
    model = make_crar(policy, env_id, policy_kwargs=policy_kwargs, planning_depth=1, buffer_size=10, seed=0)
    assert hidden_sizes(model.policy.q_net) == [8] and model.policy.latent_shape == (8,)


# -- latent_dim and features_dim -------------------------------------------------------------------------------------
def test_features_dim_is_latent_dim_with_the_crar_encoders(make_crar):
    model = make_crar(
        "CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8))
    )
    assert isinstance(model.policy.encoder, CRARCnnEncoder)
    assert model.policy.latent_dim == 8 and model.policy.latent_shape == (8,) and model.policy.encoder.features_dim == 8
    model = make_crar(policy_kwargs=dict(latent_dim=5, features_extractor_kwargs=dict(features_dim=5)))
    assert isinstance(model.policy.encoder, CRARMlpEncoder) and model.policy.latent_shape == (5,)
    # the encoders take it themselves too (e.g. as SB3 DQN's features extractor)
    assert CRARMlpEncoder(spaces.Box(-1, 1, (4,)), features_dim=6).features_dim == 6
    assert make_crar().policy.latent_dim == 3  # the default


@pytest.mark.parametrize("extractor", [None, NatureCNN])
def test_latent_dim_and_features_dim_that_differ_are_refused(extractor, make_crar):
    policy_kwargs = dict(latent_dim=4, features_extractor_kwargs=dict(features_dim=8))
    if extractor is not None:
        policy_kwargs["features_extractor_class"] = extractor
    with pytest.raises(ValueError, match=r"latent_dim=4 and features_extractor_kwargs\['features_dim'\]=8 disagree"):
        make_crar("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, policy_kwargs=policy_kwargs)
    with pytest.raises(ValueError, match=r"latent_dim=3 and features_dim=5 disagree"):
        CRARCnnEncoder(spaces.Box(0, 1, (1, 36, 36)), latent_dim=3, features_dim=5)
    with pytest.raises(ValueError, match=r"features_extractor_kwargs\['features_dim'\]: .*integer >= 1\), got 0"):
        make_crar(policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=0)))


def test_any_sb3_extractor_is_the_encoder(make_crar):
    # NatureCNN gets the user's kwargs only: the abstract state has its features_dim features
    model = make_crar(
        "CnnPolicy",
        "CRAR/Catcher-v0",
        buffer_size=10,
        policy_kwargs=dict(features_extractor_class=NatureCNN, features_extractor_kwargs=dict(features_dim=3)),
    )
    assert type(model.policy.encoder) is NatureCNN and type(model.policy.encoder_target) is NatureCNN
    assert model.policy.latent_shape == (3,) and model.policy.latent_dim == 3
    # latent_dim alone becomes NatureCNN's features_dim
    model = make_crar(
        "CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, policy_kwargs=dict(features_extractor_class=NatureCNN, latent_dim=5)
    )
    assert model.policy.encoder.features_dim == 5 and model.policy.latent_shape == (5,)
    # an extractor whose size is not a parameter: its own features_dim
    model = make_crar(policy_kwargs=dict(features_extractor_class=FlattenExtractor))
    assert model.policy.latent_shape == (4,)
    with pytest.raises(ValueError, match="latent_dim: FlattenExtractor takes no features_dim argument"):
        make_crar(policy_kwargs=dict(features_extractor_class=FlattenExtractor, latent_dim=2))
    with pytest.raises(ValueError, match=r"WrongSizeExtractor returns features of shape \(5,\).*\(4,\)"):
        make_crar(policy_kwargs=dict(features_extractor_class=WrongSizeExtractor))


def test_structured_abstract_state_with_a_custom_extractor(make_crar):
    for extractor, message in (
        (NatureCNN, r"latent_channels: .*exposes latent_shape.*NatureCNN has latent_shape=None"),
        (TinyMapEncoder, r"latent_channels: .*\(3, h, w\).*TinyMapEncoder has latent_shape=\(2, 9, 9\)"),
    ):
        with pytest.raises(ValueError, match=message):
            policy_kwargs = dict(features_extractor_class=extractor, latent_channels=3)
            make_crar("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, policy_kwargs=policy_kwargs)
    model = make_crar(
        "CnnPolicy",
        "CRAR/Catcher-v0",
        planning_depth=1,
        policy_kwargs=dict(features_extractor_class=TinyMapEncoder, latent_channels=2),
        **TINY,
    )
    assert model.policy.latent_shape == (2, 9, 9)
    model.learn(260)
    action, _ = model.predict(model.observation_space.sample(), deterministic=True)
    assert model.action_space.contains(int(action))


# -- the strided CRAR encoder ----------------------------------------------------------------------------------------
def test_crar_encoder_with_natures_strided_convolutions():
    space = spaces.Box(0, 255, (3, 40, 40), np.uint8)
    encoder = CRARCnnEncoder(space, latent_dim=8, convs="nature")
    strides = [conv.stride for conv in encoder.trunk if isinstance(conv, nn.Conv2d)]
    assert strides == [(4, 4), (2, 2), (1, 1)] and encoder.features_dim == 8
    assert encoder.trunk[0].weight.is_contiguous(memory_format=th.channels_last)
    assert encoder(th.rand(2, 3, 40, 40)).shape == (2, 8)
    # NatureCNN's trunk leaves 1x1 of a 40x40 image: too small for the structured heads (they need 2x2)
    with pytest.raises(ValueError, match=r"1x1 structured abstract state \(latent_channels=3\)"):
        CRARCnnEncoder(space, latent_channels=3, convs="nature")
    structured = CRARCnnEncoder(spaces.Box(0, 255, (3, 84, 84), np.uint8), latent_channels=3, convs="nature")
    assert structured.latent_shape == (3, 7, 7)
    # the paper's trunk is the default, unchanged
    default = CRARCnnEncoder(space)
    assert [type(m).__name__ for m in default.trunk][:3] == ["Identity", "PatchConv2d", "Tanh"]
    assert all(conv.stride == (1, 1) for conv in default.trunk if isinstance(conv, nn.Conv2d))
    custom = CRARCnnEncoder(space, convs=[(4, 3, 2), (8, 3), "pool2"])
    assert custom.trunk[0].stride == (2, 2)
    with pytest.raises(ValueError, match=r"convs: expected None or 'paper'.*'nature'"):
        CRARCnnEncoder(space, convs="resnet")
    with pytest.raises(ValueError, match="convs: "):
        CRARCnnEncoder(space, convs=[(4, 0)])
    with pytest.raises(ValueError, match=r"observation_space: images of shape \(1, 20, 20\) are too small"):
        CRARCnnEncoder(spaces.Box(0, 255, (1, 20, 20), np.uint8), convs="nature")


# -- the item of the issue: NatureCNN on Atari-sized frames ----------------------------------------------------------
def test_nature_cnn_on_84x84_frames_trains_saves_loads_and_plans(tmp_path: Path, make_crar: Callable[..., CRAR]) -> None:
    model = make_crar(
        "CnnPolicy",
        FrameEnv(),
        planning_depth=2,
        policy_kwargs=dict(features_extractor_class=NatureCNN, features_extractor_kwargs=dict(features_dim=3)),
        seed=0,
        **TINY,
    )
    seen: list[float] = []
    assert isinstance(model.policy.encoder, NatureCNN)
    hook = model.policy.encoder.cnn.register_forward_pre_hook(lambda _, args: seen.extend([args[0].min(), args[0].max()]))
    model.learn(260)  # 10 gradient steps
    hook.remove()
    assert model._n_updates > 0
    # SB3's extractors get images in [0, 1] (preprocess_obs divides by 255)
    assert min(seen) >= 0.0 and max(seen) <= 1.0 and max(seen) > 0.5
    obs = np.stack([model.observation_space.sample() for _ in range(5)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    assert type(loaded.policy.encoder) is NatureCNN and loaded.planning_depth == 2 and loaded.policy.latent_shape == (3,)
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)


def test_crar_encoder_rescales_to_minus_one_one(make_crar: Callable[..., CRAR]) -> None:
    model = make_crar("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10)
    seen: list[float] = []
    assert isinstance(model.policy.encoder, CRARCnnEncoder) and model.observation_space.shape is not None
    model.policy.encoder.trunk.register_forward_pre_hook(lambda _, args: seen.extend([args[0].min(), args[0].max()]))
    model.predict(np.full(model.observation_space.shape, 255, np.uint8), deterministic=True)
    model.predict(np.zeros(model.observation_space.shape, np.uint8), deterministic=True)
    assert min(seen) == -1.0 and max(seen) == 1.0


def test_crar_encoder_activation_and_input_range_beyond_the_paper() -> None:
    """``activation_fn`` replaces every tanh of the encoder (convolutions and dense layers); ``input_range=(0, 1)`` gives
    the trunk the images as they are: the function the default encoder, with the same weights, computes on 2x - 1."""
    space = spaces.Box(0, 255, (3, 40, 40), np.uint8)
    relu = CRARCnnEncoder(space, latent_dim=4, convs="nature", net_arch=[16], activation_fn=nn.ReLU)
    activations = [type(m) for m in relu.modules() if isinstance(m, (nn.Tanh, nn.ReLU))]
    assert activations == [nn.ReLU] * 4  # three convolutions and one hidden layer
    default = CRARCnnEncoder(space, latent_dim=4, convs="nature", net_arch=[16])
    unit = CRARCnnEncoder(space, latent_dim=4, convs="nature", net_arch=[16], input_range=(0, 1))
    unit.load_state_dict(default.state_dict())
    images = th.rand(5, 3, 40, 40)
    seen: list[th.Tensor] = []
    hook = unit.trunk.register_forward_pre_hook(lambda _, args: seen.append(args[0]))
    with th.no_grad():
        th.testing.assert_close(unit(images), default((images + 1.0) / 2.0))
    hook.remove()
    assert th.equal(seen[0], images)
    accepted = r"activation_fn: a torch.nn.Module class built without arguments, such as nn.Tanh or nn.ReLU, got "
    with pytest.raises(ValueError, match=accepted + "'relu'"):
        CRARCnnEncoder(space, convs="nature", activation_fn="relu")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=accepted + r"<class 'torch.nn.modules.activation.Threshold'> \("):
        CRARCnnEncoder(space, convs="nature", activation_fn=nn.Threshold)  # its arguments have no defaults
    for bad in [(1, 0), (0, 0), (0, float("inf")), (0,), "01", (False, True), (np.float32(0), np.nan)]:
        with pytest.raises(ValueError, match=r"input_range: a pair \(low, high\) of finite numbers with low < high"):
            CRARCnnEncoder(space, convs="nature", input_range=bad)  # type: ignore[arg-type]
    numpy_range = CRARCnnEncoder(space, convs="nature", input_range=(np.float32(0), np.int64(1)))  # type: ignore[arg-type]  # numpy numbers too
    assert (numpy_range.input_scale, numpy_range.input_shift) == (1.0, 0.0)


# -- normalize_images, the optimizer, the decoder ----------------------------------------------------------------------
class ScaledImages(gym.ObservationWrapper):
    """The catcher's images divided by 255: float32 in [0, 1], as after a user's own scaling."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = spaces.Box(0.0, 1.0, (1, 36, 36), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation.astype(np.float32) / 255.0


def test_images_already_scaled_reach_the_encoder_unscaled(make_crar: Callable[..., CRAR]) -> None:
    """
    ``normalize_images=False``: images in [0, 1] reach the encoder as they are, so the abstract state of a scaled image
    is the one the default policy gives the uint8 image (the same weights).
    """
    scaled = make_crar(
        "CnnPolicy",
        ScaledImages(gym.make("CRAR/Catcher-v0")),
        policy_kwargs=dict(normalize_images=False),
        seed=0,
        **TINY,
    )
    default = make_crar("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, seed=1)
    scaled.policy.load_state_dict(default.policy.state_dict())
    observations, _ = CatcherEnv().enumerate_states()
    images = observations[::10]
    seen: list[th.Tensor] = []
    scaled.policy.encoder.register_forward_pre_hook(lambda _, args: seen.append(args[0]))
    with th.no_grad():
        x_scaled = scaled.policy.encode(th.as_tensor(images.astype(np.float32) / 255.0))
        x_default = default.policy.encode(th.as_tensor(images))
        x_unnormalised = scaled.policy.encode(th.as_tensor(images.astype(np.float32)))  # 0-255 values, not divided
    th.testing.assert_close(seen[0], th.as_tensor(images.astype(np.float32) / 255.0), rtol=0, atol=0)
    th.testing.assert_close(x_scaled, x_default)
    assert not th.allclose(x_unnormalised, x_default, atol=1e-3)
    scaled.learn(260)  # 10 gradient steps on the scaled images
    assert scaled._n_updates == 10 and th.equal(seen[-1], seen[-1].clamp(0.0, 1.0)) and float(seen[-1].max()) == 1.0


@pytest.mark.parametrize("loss_mode", ["sum", "separate"])
def test_optimizer_class_and_kwargs(loss_mode: str, tmp_path: Path, make_crar: Callable[..., CRAR]) -> None:
    """A user's optimizer and its settings: the policy's optimizer and, in ``loss_mode="separate"``, every term's."""
    policy_kwargs = dict(optimizer_class=th.optim.Adam, optimizer_kwargs=dict(eps=1e-6, betas=(0.8, 0.9)))
    model = make_crar(policy_kwargs=policy_kwargs, loss_mode=loss_mode, learning_rate=2e-3, seed=0, tiny=True)
    optimizers = [model.policy.optimizer, *model.term_optimizers.values()]
    assert len(optimizers) == (1 if loss_mode == "sum" else 1 + len(model._active_terms()))
    for optimizer in optimizers:
        assert type(optimizer) is th.optim.Adam
        group = optimizer.param_groups[0]
        assert group["eps"] == 1e-6 and group["betas"] == (0.8, 0.9)
    if loss_mode == "separate":
        assert model.term_optimizers["successive_pairs"].param_groups[0]["lr"] == pytest.approx(0.2 * 2e-3)
    model.learn(300)
    trained = model.term_optimizers.values() if loss_mode == "separate" else [model.policy.optimizer]
    for optimizer in trained:
        assert all("exp_avg" in state for state in optimizer.state.values()) and optimizer.state  # Adam's moments
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    assert type(loaded.policy.optimizer) is th.optim.Adam and loaded.policy.optimizer.param_groups[0]["eps"] == 1e-6
    assert set(loaded.term_optimizers) == set(model.term_optimizers)  # none in "sum" mode
    for optimizer in loaded.term_optimizers.values():
        assert type(optimizer) is th.optim.Adam and optimizer.param_groups[0]["eps"] == 1e-6


@pytest.mark.parametrize("policy, env_id", [("MlpPolicy", "CartPole-v1"), ("CnnPolicy", "CRAR/Catcher-v0")])
def test_decoder_gives_observations_and_learns_to_reconstruct(
    policy: str, env_id: str, make_crar: Callable[..., CRAR]
) -> None:
    """
    ``policy_kwargs=dict(decoder=True)``: a decoder d(x) to the observation's shape, trained by L_reconstruction. After
    100 gradient steps the reconstruction loss of the 300 observations is, as a share of its initial value (seeds 0 and
    1): 0.070 and 0.073 (MlpPolicy), 0.612 and 0.634 (CnnPolicy), against 0.96-1.05 with the reconstruction weight at 0;
    the threshold, 0.8, lies between.
    """
    without = make_crar(policy, env_id, buffer_size=10)
    assert without.policy.decoder_net is None
    with pytest.raises(ValueError, match="decoder"):
        without.policy.decode(th.zeros(1, 3))
    model = make_crar(
        policy, env_id, policy_kwargs=dict(decoder=True), loss_weights={"reconstruction": 1.0}, seed=0, buffer_size=300
    )
    assert model.policy.decoder_net is not None
    decoder_params = {id(p) for p in model.policy.decoder_net.parameters()}
    assert decoder_params <= {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    collect_random_transitions(model, 300)
    assert model.replay_buffer is not None
    observations = model.replay_buffer.observations[:300, 0]
    batch = th.as_tensor(observations)

    def reconstruction_loss() -> float:
        with th.no_grad():
            decoded = model.policy.decode(model.policy.encode(batch))
            assert decoded.shape == batch.shape
            return float(losses.reconstruction_loss(decoded, model.policy.preprocess(batch)))

    before = reconstruction_loss()
    model.learn_offline(100)
    assert reconstruction_loss() < 0.8 * before
    # decoder=True alone builds the decoder, which the loss weights leave untrained
    untrained = make_crar(policy, env_id, policy_kwargs=dict(decoder=True), buffer_size=10)
    assert untrained.policy.decoder_net is not None and "reconstruction" not in untrained._active_terms()


def test_the_structured_encoders_size_check_draws_no_random_numbers() -> None:
    """The check that a structured abstract state is large enough for the heads builds a probe network; its weights
    come from a forked generator, so the seeded initial weights of the networks built after the encoder do not
    depend on the check (from de23014 until the fix they did: a run's numbers changed with it)."""
    space = spaces.Box(0, 255, (1, 32, 32), np.uint8)
    th.manual_seed(0)
    encoder = CRARCnnEncoder(space, latent_channels=3)
    after_encoder = th.rand(4)
    th.manual_seed(0)
    trunk = conv_stack(1, ENCODER_CONVS, patch_first=True)
    head = nn.Conv2d(32, 3, 1)  # from the trunk's last 32 channels to the 3 latent channels
    assert th.equal(th.rand(4), after_encoder)
    assert all(th.equal(a, b) for a, b in zip(encoder.trunk.parameters(), trunk.parameters(), strict=True))
    assert all(th.equal(a, b) for a, b in zip(encoder.head.parameters(), head.parameters(), strict=True))
