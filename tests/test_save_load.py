"""Save and load: parameters, planned predictions, settings, continued training, replay buffer."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_crar import CRAR


@pytest.mark.parametrize(
    "policy, env_id, policy_kwargs",
    [
        ("MlpPolicy", "CartPole-v1", dict(latent_dim=2)),
        ("CnnPolicy", "CRAR/KeyMaze-v0", dict(latent_channels=3)),
    ],
)
def test_save_load_gives_the_same_model(tmp_path, policy, env_id, policy_kwargs, tiny_settings):
    model = CRAR(
        policy,
        env_id,
        policy_kwargs=policy_kwargs,
        planning_depth=3,
        planning_branching=[2, 2, 1],
        lr_decay_factor=0.9,
        loss_weights={"successive_pairs": 1.0},
        seed=0,
        **tiny_settings,
    )
    model.learn(300)
    obs = np.stack([model.observation_space.sample() for _ in range(6)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "crar.zip")

    loaded = CRAR.load(tmp_path / "crar.zip")
    assert loaded.planning_depth == 3 and loaded.planning_branching == [2, 2, 1]
    assert loaded.loss_weights["successive_pairs"] == 1.0 and loaded.lr_decay_factor == 0.9
    assert loaded.policy.latent_shape == model.policy.latent_shape
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(a, b), name
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    with th.no_grad():
        x = model.policy.encode(th.as_tensor(obs))
        np.testing.assert_allclose(loaded.policy.encode(th.as_tensor(obs)).numpy(), x.numpy())


def test_training_continues_after_load(tmp_path, tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", seed=0, **tiny_settings)
    model.learn(300)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", env=model.get_env())
    before = [p.detach().clone() for p in loaded.policy.online_parameters()]
    loaded.learn(300, reset_num_timesteps=False)
    assert loaded._n_updates > model._n_updates
    assert any(not th.equal(a, b) for a, b in zip(before, loaded.policy.online_parameters(), strict=True))
    assert loaded.policy.optimizer.state  # the optimizer state came back and keeps going


def test_interpretability_directions_survive_save_and_load(tmp_path, tiny_settings):
    # SB3 saves hyperparameters as JSON, which turns the integer actions of the dict into strings
    directions = {0: [1.0, 0.0], 1: [0.0, 1.0]}
    model = CRAR("MlpPolicy", "CartPole-v1", interpretability_directions=directions, seed=0, **tiny_settings)
    model.learn(300)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", env=model.get_env())
    assert loaded.interpretability_directions == directions
    loaded.learn(300, reset_num_timesteps=False)
    assert loaded._n_updates > model._n_updates


def test_planning_depth_can_change_on_a_loaded_model(tmp_path, tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", planning_depth=0, seed=0, **tiny_settings)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    loaded.planning_depth = 2
    loaded.planning_branching = 1
    assert loaded.policy.planning_depth == 2
    loaded.save(tmp_path / "crar2.zip")
    assert CRAR.load(tmp_path / "crar2.zip").policy.planning_depth == 2
    obs = model.observation_space.sample()
    action, _ = loaded.predict(obs, deterministic=True)
    assert action.shape == ()


def test_replay_buffer_save_load(tmp_path, tiny_settings):
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", seed=0, **tiny_settings)
    model.learn(300)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = CRAR("CnnPolicy", "CRAR/Catcher-v0", seed=1, **tiny_settings)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer.size() == model.replay_buffer.size() == 300
    np.testing.assert_array_equal(other.replay_buffer.observations, model.replay_buffer.observations)
    other.set_logger(configure(None, [""]))
    other.train(2, 8)  # trains from the loaded buffer


def test_load_with_planning_overrides(tmp_path):
    model = CRAR("MlpPolicy", "CartPole-v1", planning_depth=0, seed=0)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", planning_depth=3, planning_branching=1)
    assert loaded.planning_depth == 3 and loaded.policy.planning_depth == 3
    assert loaded.policy.planning_branching == 1


def test_policy_kwargs_of_the_caller_are_not_modified():
    policy_kwargs = dict(latent_dim=2)
    CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=policy_kwargs, planning_depth=2)
    assert policy_kwargs == dict(latent_dim=2)
    model = CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(planning_depth=2), planning_depth=2)
    assert model.planning_depth == 2


def test_planning_settings_live_in_the_policy_and_are_saved_once(tmp_path):
    import pytest

    with pytest.raises(ValueError, match=r"planning_depth: given twice, 3 in policy_kwargs and 1 as an argument"):
        CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(planning_depth=3))
    model = CRAR("MlpPolicy", "CartPole-v1", planning_depth=2, seed=0)
    model.policy.planning_depth = 4  # the policy owns the value; CRAR forwards to it
    assert model.planning_depth == 4
    model.planning_depth = 1
    assert model.policy.planning_depth == 1 and model.policy_kwargs["planning_depth"] == 1
    model.save(tmp_path / "crar.zip")
    assert not any(name.startswith("_planning") or name == "_max_planning_nodes" for name in vars(model))
    loaded = CRAR.load(tmp_path / "crar.zip", planning_depth=12, planning_branching=[2] * 12, max_planning_nodes=10_000)
    assert (loaded.planning_depth, loaded.planning_branching, loaded.max_planning_nodes) == (12, [2] * 12, 10_000)
    assert CRAR.load(tmp_path / "crar.zip").planning_depth == 1
