"""
Transfer to negative images: the wrapper, the replay-buffer negation and the encoder fit (the experiment,
:mod:`examples.transfer`, runs in ``tests/test_examples.py``).
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from crar_envs import NegativeImage
from crar_envs.wrappers import negative
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

from sb3_crar import CRAR
from sb3_crar.offline import collect_random_transitions
from sb3_crar.transfer import fit_encoder, negate_replay_buffer


def test_negative_image_wrapper_values_and_space():
    env = gym.make("CRAR/Catcher-v0")
    wrapped = NegativeImage(gym.make("CRAR/Catcher-v0"))
    assert wrapped.observation_space == env.observation_space
    obs, info = env.reset(seed=3)
    neg, neg_info = wrapped.reset(seed=3)
    assert neg.dtype == np.uint8 and neg.shape == obs.shape
    np.testing.assert_array_equal(neg, 255 - obs)
    assert neg_info == info
    assert set(np.unique(neg)) == {0, 127, 255}  # ball 0, paddle 127, background 255
    for action in (0, 1, 1):
        obs, reward, *_ = env.step(action)
        neg, neg_reward, *_ = wrapped.step(action)
        np.testing.assert_array_equal(neg, 255 - obs)
        assert neg_reward == reward
        assert wrapped.observation_space.contains(neg)


def test_negative_maps_a_box_with_a_nonzero_low_onto_itself():
    space = spaces.Box(low=10, high=200, shape=(1, 6, 6), dtype=np.uint8)
    x = np.array([10, 100, 200], dtype=np.uint8).reshape(1, 1, 3).repeat(6, axis=1).repeat(2, axis=2)
    neg = negative(x, space)
    assert neg.dtype == np.uint8
    np.testing.assert_array_equal(neg[0, 0], [200, 200, 110, 110, 10, 10])
    np.testing.assert_array_equal(negative(neg, space), x)


def test_negative_image_rejects_non_image_spaces():
    with pytest.raises(TypeError, match="observation_space: negative images need a uint8 Box"):
        NegativeImage(gym.make("CartPole-v1"))


def _catcher_buffer(optimize_memory_usage: bool = False) -> ReplayBuffer:
    env = gym.make("CRAR/Catcher-v0")
    kwargs = dict(optimize_memory_usage=True, handle_timeout_termination=False) if optimize_memory_usage else {}
    buffer = ReplayBuffer(50, env.observation_space, env.action_space, **kwargs)  # type: ignore[arg-type]
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        buffer.add(obs[None], next_obs[None], np.array([action]), np.array([reward]), np.array([terminated]), [info])
        obs = env.reset()[0] if terminated or truncated else next_obs
    return buffer


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_negate_replay_buffer_in_place_and_twice_is_identity(optimize_memory_usage):
    buffer = _catcher_buffer(optimize_memory_usage)
    observations = buffer.observations.copy()
    stored_next = getattr(buffer, "next_observations", None)  # absent with optimize_memory_usage
    next_observations = None if stored_next is None else stored_next.copy()
    array = buffer.observations
    negate_replay_buffer(buffer)
    assert buffer.observations is array  # in place
    np.testing.assert_array_equal(buffer.observations, 255 - observations)
    if next_observations is not None:
        np.testing.assert_array_equal(buffer.next_observations, 255 - next_observations)
    negate_replay_buffer(buffer)
    np.testing.assert_array_equal(buffer.observations, observations)
    if next_observations is not None:
        np.testing.assert_array_equal(buffer.next_observations, next_observations)


def test_negate_replay_buffer_validates_the_buffer():
    box = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    with pytest.raises(TypeError, match=r"buffer\.observation_space: negative images need a uint8 Box"):
        negate_replay_buffer(ReplayBuffer(10, box, spaces.Discrete(2)))
    image = spaces.Box(0, 255, shape=(1, 6, 6), dtype=np.uint8)
    with pytest.raises(TypeError, match=r"buffer\.observation_space: negative images need a uint8 Box"):
        negate_replay_buffer(DictReplayBuffer(10, spaces.Dict({"image": image}), spaces.Discrete(2)))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="buffer: expected a stable_baselines3 ReplayBuffer"):
        negate_replay_buffer(np.zeros((10, 1, 6, 6), dtype=np.uint8))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def pairs():
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", buffer_size=100, seed=0, policy_kwargs=dict(latent_dim=3))
    observations, _ = model.get_env().envs[0].unwrapped.enumerate_states()  # type: ignore[union-attr]
    rng = np.random.default_rng(0)
    observations = observations[rng.choice(len(observations), 40, replace=False)]
    targets = rng.uniform(-1, 1, size=(40, 3)).astype(np.float32)
    return model, observations, targets


def test_fit_encoder_reduces_the_mse_and_trains_only_the_encoder(pairs):
    model, observations, targets = pairs
    policy = model.policy
    others = {
        name: [p.detach().clone() for p in module.parameters()]
        for name, module in [
            ("transition", policy.transition_net),
            ("reward", policy.reward_net),
            ("discount", policy.discount_net),
            ("q", policy.q_net),
        ]
    }
    encoder_before = [p.detach().clone() for p in policy.encoder.parameters()]
    result = fit_encoder(policy, observations, targets, n_train=30, epochs=30, batch_size=10, seed=0)
    assert set(result) == {"train_mse_before", "train_mse_after", "val_mse_before", "val_mse_after", "gradient_steps"}
    assert result["gradient_steps"] == 30 * 3
    assert result["train_mse_after"] < 0.5 * result["train_mse_before"]
    with th.no_grad():
        x = policy.encode(th.as_tensor(observations[:30], device=policy.device))
        mse = float(((x - th.as_tensor(targets[:30], device=policy.device)) ** 2).mean())
    assert mse == pytest.approx(result["train_mse_after"], rel=1e-4)
    assert any(not th.equal(a, b) for a, b in zip(encoder_before, policy.encoder.parameters(), strict=True))
    for name, module in [
        ("transition", policy.transition_net),
        ("reward", policy.reward_net),
        ("discount", policy.discount_net),
        ("q", policy.q_net),
    ]:
        for before, after in zip(others[name], module.parameters(), strict=True):
            assert th.equal(before, after), name
    assert not policy.optimizer.state_dict()["state"]  # the agent's own optimizer took no step
    # the targets now hold the fitted encoder and the (unchanged) Q network
    for online, target in zip(policy.online_target_sources(), policy.target_parameters(), strict=True):
        assert th.equal(online, target)
    assert all(p.grad is None for p in policy.encoder.parameters())


def test_fit_encoder_validates_shapes(pairs):
    model, observations, targets = pairs
    policy = model.policy
    with pytest.raises(ValueError, match=r"observations: expected shape \(n, 1, 36, 36\)"):
        fit_encoder(policy, observations[:, :, :10], targets)
    with pytest.raises(ValueError, match=r"targets: expected shape \(n, 3\)"):
        fit_encoder(policy, observations, targets[:, :2])
    with pytest.raises(ValueError, match="targets: one abstract state per observation"):
        fit_encoder(policy, observations, targets[:20], n_train=10)
    with pytest.raises(ValueError, match=r"n_train: must be in \[1, 39\]"):
        fit_encoder(policy, observations, targets, n_train=40)
    with pytest.raises(ValueError, match="learning_rate/epochs/batch_size"):
        fit_encoder(policy, observations, targets, n_train=30, batch_size=0)


def test_fit_encoder_on_a_structured_abstract_state():
    model = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=100, seed=0, policy_kwargs=dict(latent_channels=3))
    collect_random_transitions(model, 12)
    observations = model.replay_buffer.observations[:12, 0]  # type: ignore[union-attr]
    targets = np.zeros((12, 3, 8, 8), dtype=np.float32)
    result = fit_encoder(model.policy, observations, targets, n_train=8, epochs=3, seed=0)
    assert result["train_mse_after"] < result["train_mse_before"]
