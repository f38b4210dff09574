"""What users pass is checked at construction, with an error that names the parameter."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_crar import CRAR


class ContinuousEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (3,), np.float32)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, False, False, {}


def test_continuous_action_space():
    with pytest.raises(TypeError, match="action_space.*Discrete"):
        CRAR("MlpPolicy", ContinuousEnv())


def test_branching_larger_than_the_action_count():
    with pytest.raises(ValueError, match=r"planning_branching.*\[1, n_actions=2\]"):
        CRAR("MlpPolicy", "CartPole-v1", planning_depth=2, planning_branching=3)
    with pytest.raises(ValueError, match="planning_branching"):
        CRAR("MlpPolicy", "CartPole-v1", planning_depth=2, planning_branching=[2, 5])


def test_branching_list_too_short():
    with pytest.raises(ValueError, match="planning_branching.*one entry per tree level"):
        CRAR("MlpPolicy", "CartPole-v1", planning_depth=3, planning_branching=[2, 2])


def test_negative_depth():
    with pytest.raises(ValueError, match="planning_depth.*>= 0"):
        CRAR("MlpPolicy", "CartPole-v1", planning_depth=-1)


def test_latent_dimension_zero():
    with pytest.raises(ValueError, match="latent_dim"):
        CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(latent_dim=0))
    with pytest.raises(ValueError, match="latent_channels"):
        CRAR("CnnPolicy", "CRAR/Catcher-v0", policy_kwargs=dict(latent_channels=0))


def test_structured_latent_needs_cnn():
    with pytest.raises(ValueError, match="latent_channels.*CnnPolicy"):
        CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=dict(latent_channels=3))


def test_cnn_policy_on_vector_observations():
    with pytest.raises(ValueError, match="observation_space.*MlpPolicy"):
        CRAR("CnnPolicy", "CartPole-v1")


def test_bad_loss_settings():
    with pytest.raises(ValueError, match="loss_weights.*unknown"):
        CRAR("MlpPolicy", "CartPole-v1", loss_weights={"bogus": 1.0})
    with pytest.raises(ValueError, match="loss_weights.*>= 0"):
        CRAR("MlpPolicy", "CartPole-v1", loss_weights={"mf": -1.0})
    with pytest.raises(ValueError, match="loss_mode"):
        CRAR("MlpPolicy", "CartPole-v1", loss_mode="fused")
    with pytest.raises(ValueError, match="interpretability_directions"):
        CRAR("MlpPolicy", "CartPole-v1", interpretability_directions={5: [1.0]})
    with pytest.raises(ValueError, match="interpretability_directions"):
        CRAR("MlpPolicy", "CartPole-v1", interpretability_directions={0: [1.0] * 4})  # latent_dim is 3


def test_planning_settings_are_checked_when_changed():
    model = CRAR("MlpPolicy", "CartPole-v1")
    with pytest.raises(ValueError, match="planning_depth"):
        model.planning_depth = -2
    with pytest.raises(ValueError, match="planning_branching"):
        model.planning_branching = 4
    model.planning_depth = 4
    assert model.policy.planning_depth == 4


def test_wrong_observation_shape_at_predict():
    model = CRAR("MlpPolicy", "CartPole-v1")
    with pytest.raises(ValueError):
        model.predict(np.zeros(5, np.float32))
