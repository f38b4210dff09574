"""An SB3 user's own networks: ``net_arch`` as for DQN, any ``BaseFeaturesExtractor`` as the encoder, ``features_dim``."""

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, NatureCNN
from torch import nn

from sb3_crar import CRAR
from sb3_crar.networks import DEFAULT_NET_ARCH, CRARCnnEncoder, CRARMlpEncoder, parse_net_arch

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
        return self.observation_space.sample(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return self.observation_space.sample(), float(self.np_random.normal()), self.t >= 10, False, {}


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
    with pytest.raises(ValueError, match=r"latent_channels: .*exposes latent_shape.*NatureCNN has latent_shape=None"):
        make_crar(
            "CnnPolicy",
            "CRAR/Catcher-v0",
            buffer_size=10,
            policy_kwargs=dict(features_extractor_class=NatureCNN, latent_channels=3),
        )
    with pytest.raises(ValueError, match=r"latent_channels: .*\(3, h, w\).*TinyMapEncoder has latent_shape=\(2, 9, 9\)"):
        make_crar(
            "CnnPolicy",
            "CRAR/Catcher-v0",
            buffer_size=10,
            policy_kwargs=dict(features_extractor_class=TinyMapEncoder, latent_channels=3),
        )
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
