"""
Save and load: parameters, planned predictions, settings, continued training, the replay buffer, and SB3's
conventions as sb3-contrib's ``tests/test_save_load.py`` checks them for QR-DQN (``get_parameters``/``set_parameters``
and their errors, ``load`` with an environment then learning, ``save(exclude=..., include=...)``, the policy saved and
loaded alone) on CRAR with an SB3 user's policy_kwargs (``net_arch`` a list, ``features_dim``). As there, the saved
model (built on the default device, "auto": CUDA where there is one) is loaded on each device, "auto", "cpu" and "cuda"
(skipped without CUDA), and the parameters are compared on the CPU.
"""

from collections import OrderedDict
from collections.abc import Callable
from copy import deepcopy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import get_device

from sb3_crar import CRAR
from sb3_crar.planning import PlanningSettings
from sb3_crar.policies import CnnPolicy, MlpPolicy

#: The settings of sb3-contrib's save/load tests: an SB3 user's policy_kwargs, a 250-step buffer, 100 steps to start.
SB3_TINY = dict(buffer_size=250, learning_starts=100, batch_size=8, target_update_interval=20)
SB3_KWARGS = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
CASES = [("MlpPolicy", "CartPole-v1", MlpPolicy), ("CnnPolicy", "CRAR/Catcher-v0", CnnPolicy)]
IDS = ["MlpPolicy-CartPole", "CnnPolicy-Catcher"]
#: The devices a saved model is loaded on, as in sb3-contrib's tests; "cuda" only where there is a CUDA device.
DEVICES = ["auto", "cpu", pytest.param("cuda", marks=pytest.mark.skipif(not th.cuda.is_available(), reason="no CUDA device"))]


def rand_like(tensor: th.Tensor) -> th.Tensor:
    return th.rand_like(tensor) if th.is_floating_point(tensor) else th.randint_like(tensor, high=10)


@pytest.fixture
def sb3_model(make_crar) -> Callable[..., CRAR]:
    """``sb3_model(policy, env_id, **kwargs)``: CRAR with the SB3 user's policy_kwargs on a 1-env VecEnv, planning 1."""

    def make(policy: str, env_id: str, **kwargs) -> CRAR:
        env = make_vec_env(env_id, n_envs=1, seed=0)
        return make_crar(policy, env, policy_kwargs=deepcopy(SB3_KWARGS), planning_depth=1, seed=0, **SB3_TINY, **kwargs)

    return make


def observations(model: CRAR, n: int = 10) -> np.ndarray:
    return np.stack([model.observation_space.sample() for _ in range(n)])


# -- CRAR's own settings --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "policy, env_id, policy_kwargs",
    [
        ("MlpPolicy", "CartPole-v1", dict(latent_dim=2)),
        ("CnnPolicy", "CRAR/KeyMaze-v0", dict(latent_channels=3)),
    ],
)
def test_save_load_gives_the_same_model(tmp_path, policy, env_id, policy_kwargs, make_crar):
    model = make_crar(
        policy,
        env_id,
        policy_kwargs=policy_kwargs,
        planning_depth=3,
        planning_branching=[2, 2, 1],
        lr_decay_factor=0.9,
        loss_weights={"successive_pairs": 1.0},
        seed=0,
        tiny=True,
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
        assert th.equal(a.cpu(), b.cpu()), name
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    with th.no_grad():
        x = model.policy.encode(th.as_tensor(obs, device=model.device)).cpu()
        np.testing.assert_allclose(loaded.policy.encode(th.as_tensor(obs, device=loaded.device)).cpu().numpy(), x.numpy())


def test_training_continues_after_load(tmp_path, make_crar):
    model = make_crar(seed=0, tiny=True)
    model.learn(300)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", env=model.get_env())
    # the optimizer state came back (RMSprop's running averages, one per parameter), before any new step
    saved_state = model.policy.optimizer.state_dict()["state"]
    loaded_state = deepcopy(loaded.policy.optimizer.state_dict()["state"])
    assert len(saved_state) == len(list(model.policy.online_parameters())) and set(loaded_state) == set(saved_state)
    for index, state in saved_state.items():
        for key, value in state.items():
            assert th.equal(th.as_tensor(value).cpu(), th.as_tensor(loaded_state[index][key]).cpu()), (index, key)
    before = [p.detach().clone() for p in loaded.policy.online_parameters()]
    loaded.learn(30, reset_num_timesteps=False)  # 30 more gradient steps
    assert loaded._n_updates > model._n_updates
    assert any(not th.equal(a, b) for a, b in zip(before, loaded.policy.online_parameters(), strict=True))
    # and it keeps going from there
    assert not th.equal(loaded.policy.optimizer.state_dict()["state"][0]["square_avg"], loaded_state[0]["square_avg"])


def test_interpretability_directions_survive_save_and_load(tmp_path, make_crar):
    # SB3 saves hyperparameters as JSON, which turns the integer actions of the dict into strings
    directions = {0: [1.0, 0.0], 1: [0.0, 1.0]}
    model = make_crar(interpretability_directions=directions, seed=0, tiny=True)
    model.learn(300)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", env=model.get_env())
    assert loaded.interpretability_directions == directions
    loaded.learn(30, reset_num_timesteps=False)  # 30 more gradient steps
    assert loaded._n_updates > model._n_updates


def test_planning_depth_can_change_on_a_loaded_model(tmp_path, make_crar):
    model = make_crar(planning_depth=0, seed=0, tiny=True)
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


def test_replay_buffer_save_load(tmp_path, make_crar):
    model = make_crar("CnnPolicy", "CRAR/Catcher-v0", seed=0, tiny=True)
    model.learn(300)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = make_crar("CnnPolicy", "CRAR/Catcher-v0", seed=1, tiny=True)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer.size() == model.replay_buffer.size() == 300
    np.testing.assert_array_equal(other.replay_buffer.observations, model.replay_buffer.observations)
    other.set_logger(configure(None, [""]))
    other.train(2, 8)  # trains from the loaded buffer


def test_load_with_planning_overrides(tmp_path, make_crar):
    model = make_crar(planning_depth=0, seed=0)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip", planning_depth=3, planning_branching=1)
    assert loaded.planning_depth == 3 and loaded.policy.planning_depth == 3
    assert loaded.policy.planning_branching == 1


def test_policy_kwargs_of_the_caller_are_not_modified():
    policy_kwargs = dict(latent_dim=2)
    CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=policy_kwargs, planning_depth=2)
    assert policy_kwargs == dict(latent_dim=2)
    model = CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(latent_dim=2), planning_depth=2)
    assert model.planning_depth == 2 and model.policy_kwargs["planning"] == PlanningSettings(depth=2)


def test_planning_settings_live_in_the_policy_and_are_saved_once(tmp_path):
    import pytest

    with pytest.raises(ValueError, match=r"policy_kwargs\['planning_depth'\]: the planning settings are arguments of CRAR"):
        CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(planning_depth=3))
    model = CRAR("MlpPolicy", "CartPole-v1", planning_depth=2, seed=0)
    model.policy.planning_depth = 4  # the policy owns the value; CRAR forwards to it
    assert model.planning_depth == 4
    model.planning_depth = 1
    assert model.policy.planning_depth == 1 and model.planning == model.policy.planning == PlanningSettings(depth=1)
    model.policy.planning_depth = 5  # set on the policy alone: saved all the same
    model.save(tmp_path / "crar.zip")
    assert CRAR.load(tmp_path / "crar.zip").planning_depth == 5
    model.planning_depth = 1
    model.save(tmp_path / "crar.zip")
    assert not any(name.startswith("_planning") or name == "_max_planning_nodes" for name in vars(model))
    loaded = CRAR.load(tmp_path / "crar.zip", planning_depth=12, planning_branching=[2] * 12, max_planning_nodes=10_000)
    assert (loaded.planning_depth, loaded.planning_branching, loaded.max_planning_nodes) == (12, [2] * 12, 10_000)
    assert CRAR.load(tmp_path / "crar.zip").planning_depth == 1


# -- SB3's conventions, as sb3-contrib checks them ------------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_get_set_parameters_then_save_load_and_learn(tmp_path, policy, env_id, _, device, sb3_model):
    model = sb3_model(policy, env_id)
    model.learn(110)  # 10 gradient steps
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
    loaded = CRAR.load(tmp_path / "crar.zip", env=env, device=device)
    expected = get_device(device).type
    assert loaded.device.type == loaded.policy.device.type == expected
    assert loaded.policy_kwargs["net_arch"] == [8] and loaded.policy_kwargs["features_extractor_kwargs"] == {"features_dim": 8}
    loaded_params = loaded.get_parameters()["policy"]
    for key, value in params["policy"].items():
        assert loaded_params[key].device.type == expected, key
        assert th.equal(value.cpu(), loaded_params[key].cpu()), key
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    loaded.learn(110)  # learning goes on with the loaded model


@pytest.mark.parametrize("policy, env_id, _", CASES, ids=IDS)
def test_exclude_include_saved_params(tmp_path, policy, env_id, _, sb3_model):
    model = sb3_model(policy, env_id, verbose=2)
    model.save(tmp_path / "crar", exclude=["verbose"])
    del model
    model = CRAR.load(tmp_path / "crar.zip")
    assert model.verbose != 2  # not saved
    model.verbose = 2
    model.save(tmp_path / "crar", exclude=["verbose"], include=["verbose"])
    del model
    model = CRAR.load(tmp_path / "crar.zip")
    assert model.verbose == 2


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("policy, env_id, policy_class", CASES, ids=IDS)
def test_save_load_policy(tmp_path, policy, env_id, policy_class, device, sb3_model):
    model = sb3_model(policy, env_id)
    model.learn(110)  # 10 gradient steps
    obs = observations(model)
    trained = model.policy
    assert type(trained) is policy_class
    params = deepcopy(trained.state_dict())
    trained.load_state_dict({k: rand_like(v) for k, v in params.items()})
    params = deepcopy(trained.state_dict())
    actions, _ = trained.predict(obs, deterministic=True)

    trained.save(tmp_path / "policy.pkl")
    del trained, model
    loaded = policy_class.load(tmp_path / "policy.pkl", device=device)
    assert type(loaded) is policy_class and loaded.planning_depth == 1 and loaded.latent_shape == (8,)
    expected = get_device(device).type
    assert loaded.device.type == expected
    loaded_params = loaded.state_dict()
    for key, value in params.items():
        assert loaded_params[key].device.type == expected, key
        assert th.equal(value.cpu(), loaded_params[key].cpu()), key
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
