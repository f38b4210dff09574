"""What users pass is checked at construction, with an error that names the parameter."""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_crar import CRAR
from sb3_crar.planning import PlanningSettings


class ContinuousEnv(gym.Env):
    # Space, not Box: the subclasses below replace them with other spaces
    observation_space: spaces.Space[Any] = spaces.Box(-1, 1, (3,), np.float32)
    action_space: spaces.Space[Any] = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, False, False, {}


def test_continuous_action_space():
    with pytest.raises(TypeError, match=r"action_space.*Discrete"):
        CRAR("MlpPolicy", ContinuousEnv())


class ShiftedActionsEnv(ContinuousEnv):
    action_space = spaces.Discrete(3, start=1)


class DictEnv(ContinuousEnv):
    observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (3,), np.float32)})
    action_space = spaces.Discrete(2)


def test_actions_not_numbered_from_zero_are_refused():
    """``Discrete(3, start=1)`` used to build, then fail at the first gradient step (index out of bounds)."""
    with pytest.raises(ValueError, match=r"action_space: actions must be numbered from 0.*start=1"):
        CRAR("MlpPolicy", ShiftedActionsEnv())


def test_dict_observations_are_refused_with_a_way_out():
    """SB3's own message names ``MultiInputPolicy``, which CRAR does not have."""
    with pytest.raises(ValueError, match=r"observation_space: .*not Dict.*FlattenObservation"):
        CRAR("MlpPolicy", DictEnv())
    from sb3_crar.policies import MlpPolicy

    with pytest.raises(ValueError, match=r"observation_space: .*not Dict"):
        CRAR(MlpPolicy, DictEnv())  # a policy class skips SB3's check


def test_tanh_activation_is_accepted(make_crar):
    model = make_crar(buffer_size=10, policy_kwargs=dict(activation_fn=th.nn.Tanh))
    assert "activation_fn" not in model.policy_kwargs


def test_branching_list_entries_must_be_integers(make_crar):
    with pytest.raises(TypeError, match="planning_branching: a list must hold integers"):
        make_crar(planning_depth=2, planning_branching=[2, 1.9])


def test_structured_abstract_state_too_small_for_its_heads():
    """A structured abstract state of 1x1 used to fail with torch's 'Output size is too small'."""

    class SmallImages(ShiftedActionsEnv):
        observation_space = spaces.Box(0, 255, (1, 10, 17), np.uint8)
        action_space = spaces.Discrete(2)

    with pytest.raises(ValueError, match=r"observation_space: images of shape \(1, 10, 17\).*latent_channels=2.*12x12"):
        CRAR("CnnPolicy", SmallImages(), buffer_size=10, policy_kwargs=dict(latent_channels=2))
    CRAR("CnnPolicy", SmallImages(), buffer_size=10)  # a vector abstract state fits


def test_settings_given_to_load_are_checked(tmp_path, make_crar):
    """``CRAR.load(path, **kwargs)`` sets attributes: they are checked as the constructor's are."""
    path = tmp_path / "model.zip"
    make_crar(buffer_size=10, loss_weights={"mf": 0.5}).save(path)
    for kwargs, name in (
        (dict(batch_size=0), "batch_size"),
        (dict(gamma=3.0), "gamma"),
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(loss_weights={"bogus": 2.0}), "loss_weights"),
    ):
        with pytest.raises(ValueError, match=name):
            CRAR.load(path, **kwargs)
    CRAR.load(path, custom_objects={"learning_rate": 0.0})  # how rl_zoo3's enjoy loads a model: accepted
    loaded = CRAR.load(path, loss_weights={"reward": 0.25})  # updates the saved weights, as the constructor does
    assert loaded.loss_weights["mf"] == 0.5 and loaded.loss_weights["reward"] == 0.25
    assert set(loaded.loss_weights) == set(make_crar(buffer_size=10).loss_weights)


def test_branching_larger_than_the_action_count(make_crar):
    with pytest.raises(ValueError, match=r"planning_branching.*\[1, n_actions=2\]"):
        make_crar(planning_depth=2, planning_branching=3)
    with pytest.raises(ValueError, match="planning_branching"):
        make_crar(planning_depth=2, planning_branching=[2, 5])


def test_branching_list_too_short(make_crar):
    with pytest.raises(ValueError, match=r"planning_branching.*one entry per tree level"):
        make_crar(planning_depth=3, planning_branching=[2, 2])


def test_negative_depth(make_crar):
    with pytest.raises(ValueError, match=r"planning_depth.*>= 0"):
        make_crar(planning_depth=-1)


def test_latent_dimension_zero(make_crar):
    with pytest.raises(ValueError, match="latent_dim"):
        make_crar(policy_kwargs=dict(latent_dim=0))
    with pytest.raises(ValueError, match="latent_channels"):
        make_crar("CnnPolicy", "CRAR/Catcher-v0", policy_kwargs=dict(latent_channels=0))


def test_structured_latent_needs_cnn(make_crar):
    with pytest.raises(ValueError, match=r"latent_channels.*CnnPolicy"):
        make_crar(policy_kwargs=dict(latent_channels=3))


def test_cnn_policy_on_vector_observations():
    with pytest.raises(ValueError, match=r"observation_space.*MlpPolicy"):
        CRAR("CnnPolicy", "CartPole-v1")


def test_bad_loss_settings(make_crar):
    with pytest.raises(ValueError, match=r"loss_weights.*unknown"):
        make_crar(loss_weights={"bogus": 1.0})
    with pytest.raises(ValueError, match=r"loss_weights.*>= 0"):
        make_crar(loss_weights={"mf": -1.0})
    with pytest.raises(ValueError, match="loss_mode"):
        make_crar(loss_mode="fused")
    with pytest.raises(ValueError, match="interpretability_directions"):
        make_crar(interpretability_directions={5: [1.0]})
    with pytest.raises(ValueError, match="interpretability_directions"):
        make_crar(interpretability_directions={0: [1.0] * 4})  # latent_dim is 3


def test_planning_settings_are_checked_when_changed(make_crar):
    model = make_crar()
    with pytest.raises(ValueError, match="planning_depth"):
        model.planning_depth = -2
    with pytest.raises(ValueError, match="planning_branching"):
        model.planning_branching = 4
    model.planning_depth = 4
    assert model.policy.planning_depth == 4


def test_wrong_observation_shape_at_predict(make_crar):
    model = make_crar()
    with pytest.raises(ValueError):
        model.predict(np.zeros(5, np.float32))


# -- every setting is checked before anything trains -----------------------------------------------------------------
REFUSED: list[tuple[str, dict[str, Any]]] = [
    ("batch_size", dict(batch_size=0)),
    ("batch_size", dict(batch_size=-3)),
    ("batch_size", dict(batch_size=8.0)),
    ("gamma", dict(gamma=2.0)),
    ("gamma", dict(gamma=-0.1)),
    ("gamma", dict(gamma=float("nan"))),
    ("learning_starts", dict(learning_starts=-5)),
    ("buffer_size", dict(buffer_size=0)),
    ("tau", dict(tau=1.5)),
    ("gradient_steps", dict(gradient_steps=-2)),
    ("gradient_steps", dict(gradient_steps=1.5)),
    ("train_freq", dict(train_freq=0)),
    ("train_freq", dict(train_freq=(0, "step"))),
    ("train_freq", dict(train_freq=(4, "epoch"))),
    ("train_freq", dict(train_freq=(2.0, "step"))),
    ("train_freq", dict(train_freq="4")),
    ("exploration_fraction", dict(exploration_fraction=1.5)),
    ("exploration_fraction", dict(exploration_fraction=-0.1)),
    ("exploration_initial_eps", dict(exploration_initial_eps=1.1)),
    ("exploration_final_eps", dict(exploration_final_eps=-0.5)),
    ("max_grad_norm", dict(max_grad_norm=0.0)),
    ("max_grad_norm", dict(max_grad_norm=-1.0)),
    ("learning_rate", dict(learning_rate=0.0)),
    ("learning_rate", dict(learning_rate=-1e-3)),
    ("learning_rate", dict(learning_rate=float("inf"))),
    ("latent_dim", dict(policy_kwargs=dict(latent_dim=0))),
    ("latent_dim", dict(policy_kwargs=dict(latent_dim=2.5))),
    ("max_planning_nodes", dict(max_planning_nodes=0)),
    ("max_planning_nodes", dict(max_planning_nodes=1.5)),
    ("target_update_interval", dict(target_update_interval=0)),
    ("target_update_interval", dict(target_update_interval=2.5)),
    ("target_update_interval", dict(target_update_interval="10")),
    ("lr_decay_interval", dict(lr_decay_interval=0)),
    ("lr_decay_interval", dict(lr_decay_interval=1.5)),
    ("lr_decay_factor", dict(lr_decay_factor=1.5)),
    ("lr_decay_factor", dict(lr_decay_factor=float("nan"))),
    ("distance_constant", dict(distance_constant=0.0)),
    ("distance_constant", dict(distance_constant=float("nan"))),
    ("distance_constant", dict(distance_constant="5")),
    ("stats_window_size", dict(stats_window_size=0)),
    ("loss_weights", dict(loss_weights={"mf": float("nan")})),
    ("loss_weights", dict(loss_weights={"reward": float("inf")})),
    ("loss_weights", dict(loss_weights={"mf": "1"})),
    ("interpretability_directions", dict(interpretability_directions={True: [1.0]})),
    ("interpretability_directions", dict(interpretability_directions={0.5: [1.0]})),
    ("interpretability_directions", dict(interpretability_directions={0: [float("nan")]})),
    ("interpretability_directions", dict(interpretability_directions={0: [0.0, 0.0]})),
    ("interpretability_directions", dict(interpretability_directions={0: ["a"]})),
    ("activation_fn", dict(policy_kwargs=dict(activation_fn=th.nn.ReLU))),
]


@pytest.mark.parametrize("name, kwargs", REFUSED, ids=[f"{name}={next(iter(kw.values()))}" for name, kw in REFUSED])
def test_refused_setting_names_the_parameter(name, kwargs, make_crar):
    with pytest.raises(ValueError, match=name):
        make_crar(**kwargs)


def test_latent_channels_zero_is_refused_at_construction():
    with pytest.raises(ValueError, match=r"latent_channels.*>= 1"):
        CRAR("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, policy_kwargs=dict(latent_channels=0))


def test_error_messages_give_the_accepted_range(make_crar):
    with pytest.raises(ValueError, match=r"gamma: must be in \[0.0, 1.0\], got 2.0"):
        make_crar(gamma=2.0)
    with pytest.raises(ValueError, match=r"tau: must be in \[0.0, 1.0\], got 1.5"):
        make_crar(tau=1.5)
    with pytest.raises(ValueError, match="batch_size: must be an integer >= 1, got 0"):
        make_crar(batch_size=0)
    with pytest.raises(ValueError, match=r"gradient_steps: must be an integer >= 0 .*, or -1"):
        make_crar(gradient_steps=-2)
    with pytest.raises(ValueError, match=r"train_freq: .*'step' or 'episode'"):
        make_crar(train_freq=(4, "epoch"))


def test_episode_train_freq_needs_one_env():
    from stable_baselines3.common.env_util import make_vec_env

    with pytest.raises(ValueError, match=r"train_freq.*n_envs=2"):
        CRAR("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), train_freq=(1, "episode"))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(gamma=0.0),
        dict(gamma=1.0),
        dict(tau=1.0, learning_starts=0, buffer_size=1, batch_size=1),
        dict(gradient_steps=-1),
        dict(gradient_steps=0),
        dict(train_freq=(2, "episode")),
        dict(exploration_fraction=0.0, exploration_initial_eps=0.0, exploration_final_eps=1.0),
        dict(max_grad_norm=None),
        dict(learning_rate=lambda progress: 1e-3 * progress),
        dict(learning_rate=np.float32(1e-3), batch_size=np.int64(4)),
    ],
)
def test_edge_values_are_accepted(kwargs, make_crar):
    model = make_crar(**kwargs)
    for name, value in kwargs.items():
        stored = getattr(model, name)
        if name == "train_freq":  # SB3 turns it into a TrainFreq
            assert (stored.frequency, stored.unit.value) == value
        elif callable(value):
            assert stored is value and model.lr_schedule(0.5) == pytest.approx(5e-4)
        else:
            assert stored == value
    if "learning_rate" in kwargs and not callable(kwargs["learning_rate"]):
        assert type(model.learning_rate) is float  # SB3's schedule takes Python numbers


def test_batch_size_zero_fails_before_training(make_crar):
    """The issue's report: ``batch_size=0`` used to fail deep inside train() with 'not enough values to unpack'."""
    with pytest.raises(ValueError, match="batch_size"):
        make_crar(batch_size=0, learning_starts=10).learn(20)


# -- the planning tree's size is checked before it is expanded ------------------------------------------------------
def test_planning_depth_60_is_refused_at_construction_before_any_tree_is_built():
    with pytest.raises(ValueError, match=r"planning_depth=60.*2,305,843,009,213,693,951 nodes.*max_planning_nodes=1,000,000"):
        CRAR("CnnPolicy", "CRAR/Catcher-v0", planning_depth=60)


def test_planning_depth_60_is_refused_by_the_setter_before_any_tree_is_built():
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", buffer_size=10, planning_depth=3)
    # 10**12: even the list of the levels' branching (let alone the tree) would not fit in memory
    for depth in (60, 22, 10**12):
        with pytest.raises(ValueError, match=r"planning_depth.*max_planning_nodes"):
            model.planning_depth = depth
    # a refused setting changes nothing
    assert model.planning_depth == model.policy.planning_depth == 3
    assert model.planning == PlanningSettings(depth=3)
    with pytest.raises(ValueError, match="planning_depth"):
        model.policy.planning_depth = 60
    assert model.policy.planning_depth == 3


def test_planning_branching_setter_checks_the_tree_size():
    model = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=10, planning_depth=10)  # [4, 2, ...]: 4,093 nodes
    with pytest.raises(ValueError, match=r"planning_branching=4.*1,398,101 nodes"):
        model.planning_branching = 4  # [4, 4, ...]: (4^11 - 1) / 3 nodes
    assert model.planning_branching is None and model.policy.planning_branching is None
    model.planning_branching = 3
    assert model.policy.planning_branching == 3


def test_max_planning_nodes_raises_and_lowers_the_limit(tmp_path, make_crar):
    with pytest.raises(ValueError, match="max_planning_nodes=100"):
        make_crar(planning_depth=6, max_planning_nodes=100)  # 127 nodes
    model = make_crar(planning_depth=6, max_planning_nodes=127, buffer_size=10)
    assert model.policy.max_planning_nodes == 127
    with pytest.raises(ValueError, match="max_planning_nodes=126"):
        model.max_planning_nodes = 126
    assert model.max_planning_nodes == model.policy.max_planning_nodes == 127
    model.max_planning_nodes = 10**7
    model.planning_depth = 22  # 8,388,607 nodes: allowed by the raised limit
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    assert loaded.max_planning_nodes == loaded.policy.max_planning_nodes == 10**7
    assert loaded.planning_depth == loaded.policy.planning_depth == 22
    with pytest.raises(ValueError, match="max_planning_nodes"):
        CRAR.load(tmp_path / "crar.zip", max_planning_nodes=1000)
    relaxed = CRAR.load(tmp_path / "crar.zip", max_planning_nodes=10**8)
    assert relaxed.policy.max_planning_nodes == 10**8


def test_max_planning_nodes_is_a_crar_argument_not_a_second_policy_kwarg():
    model = CRAR("MlpPolicy", "CartPole-v1", buffer_size=10, max_planning_nodes=50)
    assert model.max_planning_nodes == model.policy.max_planning_nodes == 50
    with pytest.raises(
        ValueError, match=r"policy_kwargs\['max_planning_nodes'\]: the planning settings are arguments of CRAR"
    ):
        CRAR("MlpPolicy", "CartPole-v1", buffer_size=10, policy_kwargs=dict(max_planning_nodes=50))


def test_predict_checks_the_tree_before_expanding_it(make_crar):
    model = make_crar(buffer_size=10, planning_depth=4)
    object.__setattr__(model.policy.planning, "max_nodes", 10)  # bypasses every check: predict() still refuses
    with pytest.raises(ValueError, match=r"planning_depth=4.*31 nodes.*max_planning_nodes=10"):
        model.predict(np.zeros(4, np.float32), deterministic=True)


def test_set_planning_checks_the_changes_together(make_crar: Callable[..., CRAR]) -> None:
    """
    ``set_planning`` changes several settings at once and checks the result, not each step: a deeper tree and a higher
    node limit (refused one by one in that order), and two changes each fine alone but refused together (nothing
    changes then). On CartPole (2 actions) depth D expands 2^(D+1) - 1 nodes.
    """
    model = make_crar(buffer_size=10, planning_depth=1, max_planning_nodes=3)
    with pytest.raises(ValueError, match=r"planning_depth=6.*max_planning_nodes=3"):
        model.planning_depth = 6  # the deeper tree first: over the old limit
    assert model.planning == PlanningSettings(depth=1, max_nodes=3)
    model.set_planning(planning_depth=6, max_planning_nodes=127)
    assert model.planning == model.policy.planning == PlanningSettings(depth=6, max_nodes=127)
    # field names too, three at once: 1 + 2 + 2 + 2 nodes
    model.set_planning(depth=3, branching=[2, 1, 1], max_nodes=7)
    assert model.policy.planning == PlanningSettings(depth=3, branching=[2, 1, 1], max_nodes=7)
    action, _ = model.predict(np.zeros(4, np.float32), deterministic=True)
    assert action.shape == ()
    model.set_planning(planning_depth=1, planning_branching=None, max_planning_nodes=127)
    # depth 6 alone fits 127 nodes, a limit of 3 alone fits depth 1; together they are refused, and nothing changes
    model.planning_depth = 6
    model.planning_depth = 1
    model.max_planning_nodes = 3
    model.max_planning_nodes = 127
    with pytest.raises(ValueError, match=r"planning_depth=6.*max_planning_nodes=3"):
        model.set_planning(planning_depth=6, max_planning_nodes=3)
    with pytest.raises(TypeError, match="bogus"):
        model.set_planning(planning_depth=2, bogus=1)
    assert model.planning == model.policy.planning == PlanningSettings(depth=1, max_nodes=127)
