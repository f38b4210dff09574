"""
SB3's save/load conventions, as sb3-contrib's ``tests/test_save_load.py`` checks them for QR-DQN, on CRAR with an SB3
user's policy_kwargs (``net_arch`` a list, ``features_dim``): ``get_parameters``/``set_parameters`` and their errors,
``load`` with an environment then learning, ``set_env``, ``save(exclude=..., include=...)``, and the policy saved
and loaded alone. (``tests/test_save_load.py`` covers the planning settings, the replay buffer and resuming.)
"""

from collections import OrderedDict
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_crar import CRAR
from sb3_crar.policies import CnnPolicy, MlpPolicy

TINY = dict(buffer_size=250, learning_starts=100, batch_size=8, target_update_interval=20)
SB3_KWARGS = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
CASES = [("MlpPolicy", "CartPole-v1", MlpPolicy), ("CnnPolicy", "CRAR/Catcher-v0", CnnPolicy)]
IDS = ["MlpPolicy-CartPole", "CnnPolicy-Catcher"]


def rand_like(tensor: th.Tensor) -> th.Tensor:
    return th.rand_like(tensor) if th.is_floating_point(tensor) else th.randint_like(tensor, high=10)


def make_model(policy: str, env_id: str, **kwargs) -> CRAR:
    env = make_vec_env(env_id, n_envs=1, seed=0)
    return CRAR(policy, env, policy_kwargs=deepcopy(SB3_KWARGS), planning_depth=1, seed=0, **TINY, **kwargs)


def observations(model: CRAR, n: int = 10) -> np.ndarray:
    return np.stack([model.observation_space.sample() for _ in range(n)])


@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_the_sb3_policy_kwargs_build_what_they_say(policy, env_id, _):
    model = make_model(policy, env_id)
    q_hidden = [layer.out_features for layer in model.policy.q_net.modules() if isinstance(layer, th.nn.Linear)][:-1]
    assert q_hidden == [8] and model.policy.latent_shape == (8,)


@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_save_load(tmp_path, policy, env_id, _):
    model = make_model(policy, env_id)
    model.learn(150)
    obs = observations(model)
    original = deepcopy(model.get_parameters())
    assert set(original) == {"policy", "policy.optimizer"}

    invalid = deepcopy(original)
    invalid["I_should_not_be_a_valid_object"] = "and_I_am_an_invalid_tensor"
    with pytest.raises(ValueError):
        model.set_parameters(invalid, exact_match=True)
    with pytest.raises(ValueError):
        model.set_parameters(invalid, exact_match=False)
    with pytest.raises(ValueError):  # exact_match notices a missing object
        model.set_parameters({"policy": original["policy"]}, exact_match=True)
    with pytest.raises(RuntimeError):  # and a missing tensor (torch's strict load_state_dict)
        model.set_parameters({k: OrderedDict(list(v.items())[:-1]) for k, v in original.items()}, exact_match=True)

    # new values for every tensor of the policy but its last one
    last = list(original["policy"])[-1]
    random = {
        "policy": OrderedDict((k, rand_like(v)) for k, v in original["policy"].items() if k != last),
        "policy.optimizer": original["policy.optimizer"],
    }
    model.set_parameters(random, exact_match=False)
    params = model.get_parameters()
    for key, value in original["policy"].items():
        assert th.equal(value, params["policy"][key]) == (key == last), key
    params = deepcopy(params)
    actions, _ = model.predict(obs, deterministic=True)

    model.save(tmp_path / "crar.zip")
    env = model.get_env()
    del model
    loaded = CRAR.load(tmp_path / "crar.zip", env=env, device="cpu")
    assert loaded.device.type == loaded.policy.device.type == "cpu"
    assert loaded.policy_kwargs["net_arch"] == [8] and loaded.policy_kwargs["features_extractor_kwargs"] == {"features_dim": 8}
    for key, value in params["policy"].items():
        assert th.equal(value, loaded.get_parameters()["policy"][key]), key
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    loaded.learn(150)  # learning goes on with the loaded model


@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_set_env(policy, env_id, _):
    model = make_model(policy, env_id)
    model.learn(150)
    model.set_env(make_vec_env(env_id, n_envs=1, seed=1))  # another VecEnv
    model.learn(150)
    n_updates = model._n_updates
    model.set_env(gym.make(env_id))  # a plain env, wrapped by set_env
    assert isinstance(model.get_env(), DummyVecEnv)
    model.learn(150)
    assert model._n_updates > n_updates


@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_exclude_include_saved_params(tmp_path, policy, env_id, _):
    model = make_model(policy, env_id, verbose=2)
    model.save(tmp_path / "crar", exclude=["verbose"])
    del model
    model = CRAR.load(tmp_path / "crar.zip")
    assert model.verbose != 2  # not saved
    model.verbose = 2
    model.save(tmp_path / "crar", exclude=["verbose"], include=["verbose"])
    del model
    model = CRAR.load(tmp_path / "crar.zip")
    assert model.verbose == 2


@pytest.mark.parametrize("policy, env_id, policy_class", CASES, ids=IDS)
def test_save_load_policy(tmp_path, policy, env_id, policy_class):
    model = make_model(policy, env_id)
    model.learn(150)
    obs = observations(model)
    trained = model.policy
    assert type(trained) is policy_class
    params = deepcopy(trained.state_dict())
    trained.load_state_dict({k: rand_like(v) for k, v in params.items()})
    params = deepcopy(trained.state_dict())
    actions, _ = trained.predict(obs, deterministic=True)

    trained.save(tmp_path / "policy.pkl")
    del trained, model
    loaded = policy_class.load(tmp_path / "policy.pkl")
    assert type(loaded) is policy_class and loaded.planning_depth == 1 and loaded.latent_shape == (8,)
    for key, value in params.items():
        assert th.equal(value, loaded.state_dict()[key]), key
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
