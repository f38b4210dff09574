"""Offline (batch) training: random data collection, dataset files, no environment step while training."""

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed

from sb3_crar import CRAR
from sb3_crar.offline import collect_random_transitions

KWARGS = dict(buffer_size=500, batch_size=8, seed=0, learning_starts=0, planning_depth=1)


class StepCounter(gym.Wrapper):
    steps = 0

    def step(self, action):
        StepCounter.steps += 1
        return super().step(action)


def test_collect_then_train_offline_takes_no_env_step(tmp_path):
    env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=1, seed=0, wrapper_class=StepCounter)
    model = CRAR("CnnPolicy", env, policy_kwargs=dict(latent_dim=2), **KWARGS)
    StepCounter.steps = 0
    collect_random_transitions(model, 120)
    assert StepCounter.steps == 120 and model.replay_buffer.size() == 120
    eval_env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=1, seed=1, env_kwargs=dict(max_episode_steps=5))
    callback = EvalCallback(eval_env, eval_freq=10, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    model.learn_offline(30, callback=callback)
    assert StepCounter.steps == 120  # only the evaluation env moved
    assert model._n_updates == 30
    assert len(callback.evaluations_timesteps) == 3  # evaluated every 10 gradient steps


def test_terminal_transitions_are_stored():
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", **KWARGS)
    collect_random_transitions(model, 45)  # 5 catcher episodes of 9 steps
    assert model.replay_buffer.dones[:45].sum() == 5


def test_loaded_dataset_gives_the_same_training(tmp_path):
    model = CRAR("MlpPolicy", "CartPole-v1", **KWARGS)
    collect_random_transitions(model, 200)
    model.save_replay_buffer(tmp_path / "dataset.pkl")
    other = CRAR("MlpPolicy", "CartPole-v1", **KWARGS)
    other.load_replay_buffer(tmp_path / "dataset.pkl")
    results = []
    for agent in (model, other):
        set_random_seed(1)
        agent.learn_offline(25)
        results.append(th.cat([p.detach().flatten() for p in agent.policy.parameters()]).numpy())
    np.testing.assert_array_equal(results[0], results[1])


def test_learn_offline_needs_data():
    model = CRAR("MlpPolicy", "CartPole-v1", **KWARGS)
    try:
        model.learn_offline(5)
    except ValueError as error:
        assert "replay buffer" in str(error)
    else:
        raise AssertionError("expected a ValueError")
