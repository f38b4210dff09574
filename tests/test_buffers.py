"""
``SuccessReplayBuffer`` (beyond the paper): which transitions it marks, how it samples, its settings checked, and
CRAR and SB3's DQN learning with it (seeded runs reproducible, saved and loaded with the model).
"""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_crar import CRAR
from sb3_crar.buffers import SuccessReplayBuffer

OBS = spaces.Box(-1e6, 1e6, (1,), dtype=np.float32)
ACTIONS = spaces.Discrete(2)


def make_buffer(size: int = 16, n_envs: int = 1, **kwargs: Any) -> SuccessReplayBuffer:
    return SuccessReplayBuffer(size, OBS, ACTIONS, device="cpu", n_envs=n_envs, **kwargs)


def add_episode(buffer: ReplayBuffer, start: int, rewards: list[float]) -> None:
    """One env's episode: observation ``start + t`` at step t, with the given rewards, done at its last step."""
    for t, reward in enumerate(rewards):
        obs = np.array([[start + t]], dtype=np.float32)
        done = np.array([t == len(rewards) - 1])
        buffer.add(obs, obs + 1, np.array([[0]]), np.array([reward]), done, [{}])


def test_the_episodes_whose_return_exceeds_the_threshold_are_marked_when_they_end():
    buffer = make_buffer()
    add_episode(buffer, 0, [0.0, 0.0, 0.0])  # positions 0-2: return 0
    add_episode(buffer, 10, [0.0, 0.0])  # positions 3, 4
    assert not buffer.successful.any()
    buffer.add(np.array([[20.0]]), np.array([[21.0]]), np.array([[0]]), np.array([1.0]), np.array([False]), [{}])
    assert not buffer.successful.any()  # the episode (positions 5, 6) is still running
    buffer.add(np.array([[21.0]]), np.array([[22.0]]), np.array([[0]]), np.array([0.0]), np.array([True]), [{}])
    assert np.flatnonzero(buffer.successful[:, 0]).tolist() == [5, 6]
    high = make_buffer(success_return=1.0)
    add_episode(high, 0, [0.5, 0.5])  # return 1.0: not above 1.0
    add_episode(high, 10, [0.5, 0.6])
    assert np.flatnonzero(high.successful[:, 0]).tolist() == [2, 3]


def test_overwritten_transitions_are_unmarked():
    buffer = make_buffer(size=4)
    add_episode(buffer, 0, [0.0, 1.0])  # positions 0, 1
    add_episode(buffer, 10, [0.0, 0.0, 0.0])  # positions 2, 3, 0
    assert np.flatnonzero(buffer.successful[:, 0]).tolist() == [1]
    # an episode longer than the buffer: every position holds one of its steps, all marked
    add_episode(buffer, 20, [0.0] * 5 + [1.0])
    assert buffer.successful.all()


def test_each_environment_has_its_own_episodes():
    buffer = make_buffer(n_envs=2)
    for t, (rewards, dones) in enumerate([([0, 0], [False, False]), ([1, 0], [True, False]), ([0, 0], [False, True])]):
        obs = np.full((2, 1), t, dtype=np.float32)
        buffer.add(obs, obs + 1, np.zeros((2, 1)), np.array(rewards, dtype=np.float32), np.array(dones), [{}, {}])
    assert buffer.successful[:, 0].tolist()[:3] == [True, True, False]  # env 0's first episode: steps 0 and 1
    assert not buffer.successful[:, 1].any()  # env 1's episode of 3 steps returned 0


def test_a_share_of_the_batch_comes_from_the_successful_episodes():
    buffer = make_buffer(size=64, success_fraction=0.25)
    for episode in range(10):
        add_episode(buffer, 100 * episode, [0.0, 0.0, 1.0 if episode == 3 else 0.0])
    np.random.seed(0)
    batch = buffer.sample(32)
    observations = batch.observations.flatten().tolist()
    assert len(observations) == 32 and all(obs in (300.0, 301.0, 302.0) for obs in observations[24:])
    # the first 24: uniform over the whole buffer, as SB3's buffer samples them from the same generator state
    plain = ReplayBuffer(64, OBS, ACTIONS, device="cpu")
    for episode in range(10):
        add_episode(plain, 100 * episode, [0.0, 0.0, 1.0 if episode == 3 else 0.0])
    np.random.seed(0)
    assert plain.sample(24).observations.flatten().tolist() == observations[:24]
    assert th.equal(batch.next_observations, batch.observations + 1) and batch.rewards.shape == (32, 1)


def test_before_any_success_or_at_fraction_zero_it_samples_as_sb3():
    for buffer in (make_buffer(size=64), make_buffer(size=64, success_fraction=0.0)):
        plain = ReplayBuffer(64, OBS, ACTIONS, device="cpu")
        for target in (buffer, plain):
            add_episode(target, 0, [0.0, 0.0, 0.0])
            add_episode(target, 10, [0.0, 1.0 if target is buffer and buffer.success_fraction == 0 else 0.0])
        np.random.seed(1)
        ours = buffer.sample(8)
        np.random.seed(1)
        theirs = plain.sample(8)
        assert th.equal(ours.observations, theirs.observations)


def test_fraction_one_samples_successful_transitions_only_and_memory_optimisation_skips_the_write_position():
    buffer = make_buffer(size=4, success_fraction=1.0, optimize_memory_usage=True, handle_timeout_termination=False)
    add_episode(buffer, 0, [0.0, 0.0, 0.0, 1.0])  # fills the buffer, every position marked; pos back to 0
    assert buffer.full and buffer.pos == 0 and buffer.successful.all()
    np.random.seed(0)
    batch = buffer.sample(64)
    assert set(batch.observations.flatten().tolist()) == {1.0, 2.0, 3.0}  # not position 0, whose next obs is overwritten


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"success_fraction": 1.5}, r"replay_buffer_kwargs\['success_fraction'\]: must be in \[0.0, 1.0\]"),
        ({"success_fraction": "half"}, r"replay_buffer_kwargs\['success_fraction'\]"),
        ({"success_return": float("nan")}, r"replay_buffer_kwargs\['success_return'\]"),
    ],
)
def test_bad_settings_fail_with_the_parameter_named(kwargs: dict[str, Any], message: str):
    with pytest.raises(ValueError, match=message):
        make_buffer(**kwargs)
    with pytest.raises(ValueError, match=message):  # before any training, from the algorithm's arguments
        CRAR("MlpPolicy", "CartPole-v1", replay_buffer_class=SuccessReplayBuffer, replay_buffer_kwargs=kwargs)


def success_model(make_crar: Callable[..., CRAR], **changes: Any) -> CRAR:
    settings: dict[str, Any] = dict(
        tiny=True,
        learning_starts=50,
        seed=3,
        replay_buffer_class=SuccessReplayBuffer,
        replay_buffer_kwargs={"success_fraction": 0.5, "success_return": 15.0},
    )
    return make_crar(**(settings | changes))


def test_crar_learns_with_it_reproducibly(make_crar: Callable[..., CRAR]):
    runs = [success_model(make_crar).learn(300) for _ in range(2)]
    buffers = [run.replay_buffer for run in runs]
    assert all(isinstance(buffer, SuccessReplayBuffer) for buffer in buffers)
    assert isinstance(buffers[0], SuccessReplayBuffer) and isinstance(buffers[1], SuccessReplayBuffer)
    assert buffers[0].successful.any()  # CartPole episodes longer than 15 steps
    for a, b in zip(runs[0].policy.parameters(), runs[1].policy.parameters(), strict=True):
        assert th.equal(a, b)
    np.testing.assert_array_equal(buffers[0].successful, buffers[1].successful)


def test_save_and_load_keep_the_buffer_and_its_settings(make_crar: Callable[..., CRAR], tmp_path: Path):
    model = success_model(make_crar).learn(150)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = CRAR.load(tmp_path / "model", env=model.get_env())
    assert loaded.replay_buffer_class is SuccessReplayBuffer
    assert loaded.replay_buffer_kwargs == {"success_fraction": 0.5, "success_return": 15.0}
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert isinstance(loaded.replay_buffer, SuccessReplayBuffer) and isinstance(model.replay_buffer, SuccessReplayBuffer)
    np.testing.assert_array_equal(loaded.replay_buffer.successful, model.replay_buffer.successful)
    loaded.learn(100, reset_num_timesteps=False)


def test_sb3s_dqn_learns_with_it():
    model = DQN(
        "MlpPolicy",
        "CartPole-v1",
        buffer_size=400,
        learning_starts=50,
        batch_size=8,
        replay_buffer_class=SuccessReplayBuffer,
        replay_buffer_kwargs={"success_return": 15.0},
        seed=0,
    ).learn(200)
    assert isinstance(model.replay_buffer, SuccessReplayBuffer) and model.replay_buffer.successful.any()


def test_the_novelty_options_known_states_are_a_uniform_sample_of_the_buffer(
    make_crar: Callable[..., CRAR], monkeypatch: pytest.MonkeyPatch
):
    # the option's refresh draws its memory_size states with SB3's uniform sample, not the successes-first one
    sizes: list[int] = []
    original = SuccessReplayBuffer.sample

    def spy(self: SuccessReplayBuffer, batch_size: int, env: Any = None) -> Any:
        sizes.append(batch_size)
        return original(self, batch_size, env)

    monkeypatch.setattr(SuccessReplayBuffer, "sample", spy)
    novelty = {"episode_fraction": 1.0, "memory_size": 16, "refresh_interval": 50}
    model = success_model(make_crar, exploration="novelty", exploration_kwargs=novelty).learn(200)
    assert model._explorer is not None
    known = model._explorer.known
    assert known is not None and known.shape[0] == 16  # refreshed with 16 states
    assert sizes and set(sizes) == {8}  # the training batches only
