"""
The target networks, CRAR beside SB3's DQN where the comparison means something: the target features extractor is
a module of its own; a refresh copies the parameters (τ = 1), mixes them (0 < τ < 1) or keeps them (τ = 0, a frozen
target) and always copies the buffers (BatchNorm's running statistics), as SB3's DQN does; between refreshes the
targets' statistics do not move, although the target encoder runs on s' at every gradient step.
"""

from typing import Any

import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from test_train_eval_mode import BatchNormDropoutExtractor, extractors, make_model
from torch import nn

from sb3_crar import CRAR


def target_pairs(model: BaseAlgorithm) -> list[tuple[nn.Module, nn.Module]]:
    """:return: (online, target) module pairs that a refresh copies: CRAR's encoder and Q network, DQN's Q network"""
    if isinstance(model, CRAR):
        return [(model.policy.encoder, model.policy.encoder_target), (model.policy.q_net, model.policy.q_net_target)]
    assert isinstance(model, DQN)
    return [(model.q_net, model.q_net_target)]


def buffers_equal(model: BaseAlgorithm, running_only: bool = False) -> bool:
    """
    :param model: CRAR or DQN
    :param running_only: compare only the running statistics (``running_mean``, ``running_var``: what SB3's DQN
        copies), not ``num_batches_tracked``
    :return: whether these buffers of every target equal the online ones
    """
    return all(
        th.equal(source, target)
        for online, target_module in target_pairs(model)
        for (name, source), target in zip(online.named_buffers(), target_module.buffers(), strict=True)
        if not running_only or name.rsplit(".", 1)[-1].startswith("running_")
    )


def force_refresh(model: BaseAlgorithm) -> None:
    """A target refresh now: CRAR's (in ``train``, every ``target_update_interval`` gradient steps) or DQN's."""
    if isinstance(model, CRAR):
        model.policy.refresh_targets(model.tau)
    else:
        assert isinstance(model, DQN)
        model.target_update_interval = 1
        model._on_step()


@pytest.mark.parametrize("algo", [CRAR, DQN])
def test_the_target_features_extractor_is_a_module_of_its_own(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo)
    online, target = extractors(model)
    assert online is not target
    for online_module, target_module in target_pairs(model):
        online_storage = {param.data_ptr() for param in online_module.parameters()}
        assert not online_storage & {param.data_ptr() for param in target_module.parameters()}


def test_crar_target_parameters_take_no_gradient_and_are_not_optimized() -> None:
    model = make_model(CRAR)
    assert isinstance(model, CRAR)
    optimized = {id(param) for group in model.policy.optimizer.param_groups for param in group["params"]}
    for _, target in target_pairs(model):
        for param in target.parameters():
            assert not param.requires_grad and id(param) not in optimized


@pytest.mark.parametrize("algo", [CRAR, DQN])
def test_a_refresh_copies_the_batch_norm_statistics(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo, target_update_interval=10_000)  # no refresh during the run
    model.learn(150)
    online, target = extractors(model)
    assert online.batch_norm.num_batches_tracked is not None and int(online.batch_norm.num_batches_tracked) > 0
    assert not buffers_equal(model, running_only=True)  # trained: the online statistics moved, the target's did not
    force_refresh(model)
    assert buffers_equal(model, running_only=True)
    assert buffers_equal(model) is isinstance(model, CRAR)  # CRAR copies every buffer; DQN not num_batches_tracked
    online_var, target_var = online.batch_norm.running_var, target.batch_norm.running_var
    assert online_var is not None and target_var is not None and th.equal(online_var, target_var)


def test_crar_refreshes_the_statistics_at_every_refresh_of_a_run() -> None:
    """With a refresh at every gradient step, the last step of ``train`` leaves the targets' buffers equal."""
    model = make_model(CRAR, target_update_interval=1)
    model.learn(150)
    assert buffers_equal(model)


@pytest.mark.parametrize("algo", [CRAR, DQN])
def test_tau_zero_freezes_the_target_parameters_and_still_copies_the_statistics(algo: type[BaseAlgorithm]) -> None:
    model = make_model(algo, tau=0.0, target_update_interval=1)
    initial = [param.detach().clone() for _, target in target_pairs(model) for param in target.parameters()]
    model.learn(150)
    force_refresh(model)
    frozen = [param.detach() for _, target in target_pairs(model) for param in target.parameters()]
    assert all(th.equal(a, b) for a, b in zip(initial, frozen, strict=True))
    assert buffers_equal(model, running_only=True)  # the statistics are copied even with tau = 0, as SB3's DQN does
    online_params = [param.detach() for online, _ in target_pairs(model) for param in online.parameters()]
    assert not all(th.equal(a, b) for a, b in zip(online_params, frozen, strict=True))  # the online ones trained


def test_a_soft_refresh_moves_the_targets_by_tau() -> None:
    model = make_model(CRAR, tau=0.25, target_update_interval=10_000)
    assert isinstance(model, CRAR)
    model.learn(150)
    online = [param.detach().clone() for module, _ in target_pairs(model) for param in module.parameters()]
    old = [param.detach().clone() for _, module in target_pairs(model) for param in module.parameters()]
    model.policy.refresh_targets(model.tau)
    refreshed = [param.detach() for _, target in target_pairs(model) for param in target.parameters()]
    for source, previous, new in zip(online, old, refreshed, strict=True):
        th.testing.assert_close(new, 0.25 * source + 0.75 * previous)


def test_the_target_statistics_stay_between_refreshes() -> None:
    """The target encoder runs on s' at every gradient step, in evaluation mode: its statistics stay the initial ones."""
    model = make_model(CRAR, target_update_interval=10_000)
    _, target = extractors(model)
    initial: dict[str, Any] = {name: buffer.clone() for name, buffer in target.named_buffers()}
    model.learn(150)
    assert isinstance(model, CRAR) and model._n_updates > 0
    for name, buffer in target.named_buffers():
        assert th.equal(buffer, initial[name]), name


def test_the_extractor_is_used_as_the_abstract_state() -> None:
    model = make_model(CRAR)
    assert isinstance(model, CRAR)
    assert isinstance(model.policy.encoder, BatchNormDropoutExtractor) and model.policy.latent_shape == (4,)
