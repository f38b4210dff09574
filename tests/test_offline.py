"""
Offline (batch) training: random data collection, dataset files, no environment step while training; the ``accept``
hook of collect_random_transitions (rejected transitions are not stored and start a new episode).
"""

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from crar_envs import SimpleMazeEnv
from crar_envs.grid import AGENT
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed

from sb3_crar import CRAR, offline
from sb3_crar.offline import collect_random_transitions

KWARGS = dict(buffer_size=500, batch_size=8, seed=0, learning_starts=0, planning_depth=1)


class StepCounter(gym.Wrapper):
    steps = 0

    def step(self, action):
        StepCounter.steps += 1
        return super().step(action)


class ResetCounter(gym.Wrapper):
    resets = 0

    def reset(self, **kwargs):
        ResetCounter.resets += 1
        return super().reset(**kwargs)


@pytest.fixture
def maze_model(make_crar) -> Callable[..., CRAR]:
    """``maze_model(n_envs=1)``: CRAR on simple mazes that count their resets, a 2-d abstract state, batch 8."""

    def make(n_envs: int = 1) -> CRAR:
        env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=n_envs, seed=0, wrapper_class=ResetCounter)
        return make_crar(
            "CnnPolicy", env, buffer_size=400, batch_size=8, seed=0, learning_starts=0, policy_kwargs=dict(latent_dim=2)
        )

    return make


def rows(observations: np.ndarray) -> np.ndarray:
    """The agent's row in each simple-maze image ``(N, 1, 48, 48)``."""
    cells = observations[:, 0, :: SimpleMazeEnv.CELL_PX, :: SimpleMazeEnv.CELL_PX]
    return np.array([np.argwhere(grid == AGENT)[0][0] for grid in cells])


# -- offline training -----------------------------------------------------------------------------------------------
def test_collect_then_train_offline_takes_no_env_step(tmp_path, make_crar):
    env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=1, seed=0, wrapper_class=StepCounter)
    model = make_crar("CnnPolicy", env, policy_kwargs=dict(latent_dim=2), **KWARGS)
    StepCounter.steps = 0
    collect_random_transitions(model, 120)
    assert StepCounter.steps == 120 and model.replay_buffer.size() == 120
    eval_env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=1, seed=1, env_kwargs=dict(max_episode_steps=5))
    callback = EvalCallback(eval_env, eval_freq=10, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    model.learn_offline(30, callback=callback)
    assert StepCounter.steps == 120  # only the evaluation env moved
    assert model._n_updates == 30
    assert len(callback.evaluations_timesteps) == 3  # evaluated every 10 gradient steps


def test_terminal_transitions_are_stored(make_crar):
    model = make_crar("CnnPolicy", "CRAR/Catcher-v0", **KWARGS)
    collect_random_transitions(model, 45)  # 5 catcher episodes of 9 steps
    assert model.replay_buffer.dones[:45].sum() == 5


def test_loaded_dataset_gives_the_same_training(tmp_path, make_crar):
    model = make_crar(**KWARGS)
    collect_random_transitions(model, 200)
    model.save_replay_buffer(tmp_path / "dataset.pkl")
    other = make_crar(**KWARGS)
    other.load_replay_buffer(tmp_path / "dataset.pkl")
    results = []
    for agent in (model, other):
        set_random_seed(1)
        agent.learn_offline(25)
        results.append(th.cat([p.detach().flatten() for p in agent.policy.parameters()]).cpu().numpy())
    np.testing.assert_array_equal(results[0], results[1])


def test_learn_offline_needs_data(make_crar):
    with pytest.raises(ValueError, match="replay buffer"):
        make_crar(**KWARGS).learn_offline(5)


# -- the accept hook ------------------------------------------------------------------------------------------------
def test_rejected_transitions_are_never_stored_and_each_starts_a_new_episode(maze_model: Callable[..., CRAR]) -> None:
    model = maze_model()
    decisions: list[bool] = []

    def accept(info):
        decisions.append(info["agent_pos"][0] > 3)  # reject every move into rows 1-3
        return decisions[-1]

    ResetCounter.resets = 0
    collect_random_transitions(model, 300, accept=accept)
    buffer = model.replay_buffer
    assert buffer is not None and buffer.size() == 300 and decisions.count(True) == 300
    n_rejected = decisions.count(False)
    assert n_rejected > 10  # a random walk from the doorway (row 4) often moves up
    assert rows(buffer.next_observations[:300, 0]).min() > 3 and rows(buffer.observations[:300, 0]).min() > 3
    assert ResetCounter.resets == 1 + n_rejected  # the first reset, then one after each rejection
    assert not buffer.dones[:300].any()  # a cut episode is not a terminal one
    # After a rejection, the next stored transition starts from the reset state (the doorway).
    doorway = SimpleMazeEnv().observation_of(SimpleMazeEnv.DOORWAY)
    stored = np.cumsum(decisions)  # number of transitions stored after each call
    for call, accepted in enumerate(decisions[:-1]):
        if not accepted and decisions[call + 1]:
            np.testing.assert_array_equal(buffer.observations[stored[call], 0], doorway)


def test_accepting_everything_is_the_plain_collection(maze_model):
    plain, hooked = maze_model(), maze_model()
    collect_random_transitions(plain, 150)
    collect_random_transitions(hooked, 150, accept=lambda info: True)
    for name in ("observations", "next_observations", "actions", "dones"):
        np.testing.assert_array_equal(getattr(plain.replay_buffer, name), getattr(hooked.replay_buffer, name))


def test_accept_needs_a_single_env(maze_model):
    with pytest.raises(ValueError, match="accept"):
        collect_random_transitions(maze_model(n_envs=2), 10, accept=lambda info: True)


def test_rejecting_everything_fails(monkeypatch, maze_model):
    monkeypatch.setattr(offline, "MAX_CONSECUTIVE_REJECTIONS", 20)
    with pytest.raises(RuntimeError, match="accept"):
        collect_random_transitions(maze_model(), 10, accept=lambda info: False)


def test_learn_offline_with_a_progress_bar(make_crar: Callable[..., CRAR], capsys: pytest.CaptureFixture[str]) -> None:
    model = make_crar(**KWARGS)
    collect_random_transitions(model, 50)
    model.learn_offline(20, progress_bar=True)
    assert model._n_updates == model.num_timesteps == 20
    assert "20/20" in "".join(capsys.readouterr())  # the bar counts gradient steps, to the end
