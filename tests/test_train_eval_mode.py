"""
Training and evaluation modes with BatchNorm and Dropout in the encoder, CRAR beside SB3's DQN: gradient steps run
the online networks in training mode; acting (``collect_rollouts``, ``predict``, the logged planning agreement) runs
them in evaluation mode, so it changes no BatchNorm statistic and ``predict`` is deterministic; the targets are in
evaluation mode throughout.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_crar import CRAR

ALGOS = [CRAR, DQN]


class BatchNormDropoutExtractor(BaseFeaturesExtractor):
    """
    A dense layer, BatchNorm and Dropout over the flattened observation.

    :param observation_space: the observation space
    :param features_dim: number of features (CRAR's abstract state)
    """

    def __init__(self, observation_space: gym.Space, features_dim: int = 4):
        super().__init__(observation_space, features_dim)
        self.linear = nn.Linear(get_flattened_obs_dim(observation_space), features_dim)
        self.batch_norm = nn.BatchNorm1d(features_dim)
        self.dropout = nn.Dropout(0.5)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.dropout(self.batch_norm(self.linear(observations.flatten(1))))


def make_model(algo: type[BaseAlgorithm], **kwargs: Any) -> BaseAlgorithm:
    """
    :param algo: CRAR or DQN
    :param kwargs: the algorithm's arguments
    :return: a small model on CartPole with the BatchNorm and Dropout extractor
    """
    policy_kwargs = dict(features_extractor_class=BatchNormDropoutExtractor, net_arch=[16, 16])
    settings: dict[str, Any] = {"buffer_size": 500, "batch_size": 16, "learning_starts": 50, "seed": 1, **kwargs}
    return algo("MlpPolicy", "CartPole-v1", policy_kwargs=policy_kwargs, **settings)


def extractors(model: BaseAlgorithm) -> tuple[BatchNormDropoutExtractor, BatchNormDropoutExtractor]:
    """:return: the online and the target features extractor of a CRAR or DQN model"""
    if isinstance(model, CRAR):
        online, target = model.policy.encoder, model.policy.encoder_target
    else:
        assert isinstance(model, DQN)
        online, target = model.q_net.features_extractor, model.q_net_target.features_extractor
    assert isinstance(online, BatchNormDropoutExtractor) and isinstance(target, BatchNormDropoutExtractor)
    return online, target


def statistics(model: BaseAlgorithm) -> list[th.Tensor]:
    """:return: copies of the running mean and variance of the online and the target BatchNorm"""
    return [
        tensor.detach().cpu().clone()
        for extractor in extractors(model)
        for tensor in (extractor.batch_norm.running_mean, extractor.batch_norm.running_var)
        if tensor is not None
    ]


def record_modes(model: BaseAlgorithm) -> dict[str, list[tuple[bool, bool]]]:
    """
    :return: for the online and the target BatchNorm, a list that every forward call appends
        ``(module in training mode, gradient enabled)`` to
    """
    calls: dict[str, list[tuple[bool, bool]]] = {"online": [], "target": []}
    for name, extractor in zip(calls, extractors(model), strict=True):

        def hook(module: nn.Module, _: Any, record: list[tuple[bool, bool]] = calls[name]) -> None:
            record.append((module.training, th.is_grad_enabled()))

        extractor.batch_norm.register_forward_pre_hook(hook)
    return calls


@pytest.mark.parametrize("algo", ALGOS)
def test_gradient_steps_train_the_online_networks_in_training_mode(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo, target_update_interval=10_000)  # no target refresh during the run
    before = statistics(model)
    bias = extractors(model)[0].batch_norm.bias.detach().clone()
    calls = record_modes(model)
    model.learn(150)
    # every online call with gradient (the loss of a step) ran in training mode, and there were some
    assert [training for training, grad in calls["online"] if grad] and all(t for t, g in calls["online"] if g)
    # the target never ran in training mode
    assert calls["target"] and not any(training for training, _ in calls["target"])
    after = statistics(model)
    assert not th.allclose(before[0], after[0])  # the online running mean moved
    assert th.equal(before[2], after[2]) and th.equal(before[3], after[3])  # the target's did not
    assert not th.allclose(bias, extractors(model)[0].batch_norm.bias.detach())  # trained


@pytest.mark.parametrize("algo", ALGOS)
def test_collect_rollouts_changes_no_batch_norm_statistic(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo, learning_starts=10, gradient_steps=0, train_freq=1)
    before = statistics(model)
    calls = record_modes(model)
    model.learn(100)
    assert calls["online"] and not any(training for training, _ in calls["online"])  # acted in evaluation mode
    for old, new in zip(before, statistics(model), strict=True):
        assert th.equal(old, new)


@pytest.mark.parametrize("algo", ALGOS)
def test_predict_is_deterministic_and_changes_no_statistic(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo)
    model.learn(120)  # trained a little, so that the statistics are not the initial ones
    before = statistics(model)
    env = model.get_env()
    assert env is not None
    observations = env.reset()
    assert isinstance(observations, np.ndarray)
    first, _ = model.predict(observations, deterministic=True)
    for _ in range(5):
        action, _ = model.predict(observations, deterministic=True)
        np.testing.assert_array_equal(first, action)
    for old, new in zip(before, statistics(model), strict=True):
        assert th.equal(old, new)


def test_the_logged_planning_agreement_is_measured_in_evaluation_mode() -> None:
    model = make_model(CRAR, learning_starts=50, target_update_interval=10_000)
    assert isinstance(model, CRAR)
    model.learn(60)
    model.policy.set_training_mode(True)
    before = statistics(model)
    calls = record_modes(model)
    buffer = model.replay_buffer
    assert buffer is not None
    observations = buffer.sample(16).observations
    agreement = model.planning_agreement(observations)
    assert 0.0 <= agreement <= 1.0
    assert calls["online"] and not any(training for training, _ in calls["online"])
    for old, new in zip(before, statistics(model), strict=True):
        assert th.equal(old, new)
    assert model.policy.training and model.policy.encoder.training  # the mode it had is back


def test_the_targets_stay_in_evaluation_mode() -> None:
    model = make_model(CRAR)
    assert isinstance(model, CRAR)
    online, target = extractors(model)
    for mode in (True, False, True):
        model.policy.set_training_mode(mode)
        assert online.training is mode and not target.training and not model.policy.q_net_target.training
    model.learn(100)
    assert not target.training and not model.policy.q_net_target.training
