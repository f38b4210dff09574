"""
The optimised training step computes what the paper's equations say.

``CRAR.train`` runs the encoder channels-last, max-pools before the tanh, encodes s and s' in one pass and uses
multi-tensor (foreach) RMSprop and clipping. Here a plain reference written out in the test (NCHW convolutions in
the paper's order conv → tanh → pool, the loss formulas of the paper, for-loop clipping and RMSprop on a copy of the
policy) takes one step on the same fixed batch: the losses and every updated parameter must agree to fp32 accuracy.
"""

import copy
import math
from typing import cast

import pytest
import torch as th
import torch.nn.functional as F

from sb3_crar import CRAR
from sb3_crar.networks import CRARCnnEncoder

C_D = 5.0


def reference_encode(encoder: CRARCnnEncoder, obs: th.Tensor) -> th.Tensor:
    """The paper's encoder from the module's weights: conv → tanh → pool, NCHW, every step written out."""
    convs = [m for m in encoder.trunk if isinstance(m, th.nn.Conv2d)]
    h = obs.float() / 255.0 * 2.0 - 1.0
    w = [(c.weight.contiguous(), c.bias) for c in convs]
    h = th.tanh(F.conv2d(F.pad(h, (0, 1, 0, 1)), *w[0]))  # Conv 8 (2x2), "same"
    h = th.tanh(F.conv2d(F.pad(h, (0, 1, 0, 1)), *w[1]))  # Conv 16 (2x2), "same"
    h = F.max_pool2d(h, 2)
    h = th.tanh(F.conv2d(h, *w[2], padding=1))  # Conv 32 (3x3), "same"
    h = F.max_pool2d(h, 3)
    if encoder.latent_channels is not None:  # structured: a linear 1x1 convolution
        assert isinstance(encoder.head, th.nn.Conv2d)
        return F.conv2d(h, encoder.head.weight.contiguous(), encoder.head.bias)
    x = h.reshape(h.shape[0], -1)
    linears = [m for m in encoder.head.modules() if isinstance(m, th.nn.Linear)]
    for i, linear in enumerate(linears):
        x = F.linear(x, linear.weight, linear.bias)
        x = th.tanh(x) if i < len(linears) - 1 else x
    return x


def reference_losses(policy, data, gamma: float) -> dict[str, th.Tensor]:
    """The paper's loss terms, written out (gradients into e(s'), as the reference code)."""
    a = data.actions.long().flatten()
    r = data.rewards.flatten()
    not_done = 1.0 - data.dones.flatten()
    g = gamma * not_done
    x = reference_encode(policy.encoder, data.observations)
    x_next = reference_encode(policy.encoder, data.next_observations)
    with th.no_grad():
        best = policy.q_net(x_next).argmax(dim=1, keepdim=True)
        q_target = policy.q_net_target(reference_encode(policy.encoder_target, data.next_observations))
        y = r + g * q_target.gather(1, best).squeeze(1)
    q = policy.q_net(x).gather(1, a[:, None]).squeeze(1)
    tau = policy.transition_net(x, a)
    per_sample = (x + tau - x_next).reshape(len(a), -1).pow(2).mean(dim=1)

    def distinct(x1: th.Tensor, x2: th.Tensor) -> th.Tensor:
        distance = (x1 - x2).reshape(len(a), -1).norm(dim=1).clamp(1e-3, math.sqrt(10.0))
        return th.exp(-C_D * distance).mean()

    sup = x.abs().amax(dim=1)  # L∞ over the features (structured: over the channels at each location)
    return {
        "mf": ((q - y) ** 2).mean(),
        "reward": ((policy.reward_net(x, a).squeeze(-1) - r) ** 2).mean(),
        "discount": ((policy.discount_net(x, a).squeeze(-1) - g) ** 2).mean(),
        "transition": (per_sample * not_done).sum() / not_done.sum().clamp(min=1.0),
        "random_pairs": distinct(x, x.roll(1, dims=0)),
        "successive_pairs": distinct(x, x_next),
        "ball": th.relu(sup**2 - 1.0).mean(),
    }


def reference_step(model: CRAR, data) -> tuple[dict[str, th.Tensor], list[th.Tensor]]:
    """One plain gradient step on a copy of the policy: summed loss, for-loop clipping and RMSprop."""
    policy = copy.deepcopy(model.policy)
    params = list(policy.online_parameters())
    terms = reference_losses(policy, data, model.gamma)
    total = cast(th.Tensor, sum(model.loss_weights[t] * v for t, v in terms.items()))  # sum's start 0 never stays alone
    assert isinstance(model.learning_rate, float) and model.max_grad_norm is not None  # the test's settings
    optimizer = th.optim.RMSprop(params, lr=model.learning_rate, alpha=0.9, eps=1e-4, foreach=False)
    optimizer.zero_grad()
    total.backward()
    th.nn.utils.clip_grad_norm_(params, model.max_grad_norm, foreach=False)
    optimizer.step()
    return {t: v.detach() for t, v in terms.items()}, [p.detach() for p in params]


@pytest.mark.parametrize(
    "env_id, policy_kwargs",
    [
        ("CRAR/Catcher-v0", dict(latent_dim=3)),
        ("CRAR/KeyMaze-v0", dict(latent_dim=3)),
        ("CRAR/KeyMaze-v0", dict(latent_channels=3)),
    ],
)
def test_train_step_matches_the_plain_reference(env_id, policy_kwargs):
    model = CRAR("CnnPolicy", env_id, buffer_size=200, learning_starts=200, batch_size=32, seed=0, policy_kwargs=policy_kwargs)
    model.learn(200)  # fills the buffer with random transitions, trains nothing
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, [""]))
    th.manual_seed(1)
    data = model.replay_buffer.sample(32)
    model.replay_buffer.sample = lambda *args, **kwargs: data  # every step sees this batch

    expected_terms, expected_params = reference_step(model, data)
    terms = model.compute_losses(data)
    assert set(terms) == set(expected_terms)
    for term, value in terms.items():
        assert value.item() == pytest.approx(expected_terms[term].item(), rel=1e-5, abs=1e-7), term

    model.train(gradient_steps=1, batch_size=32)
    for new, expected in zip(model.policy.online_parameters(), expected_params, strict=True):
        th.testing.assert_close(new.detach(), expected, rtol=1e-5, atol=1e-6)


def test_encoder_runs_channels_last_and_pools_before_tanh():
    model = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=10, seed=0)
    trunk = model.policy.encoder.trunk
    assert all(m.weight.is_contiguous(memory_format=th.channels_last) for m in trunk if isinstance(m, th.nn.Conv2d))
    kinds = [type(m).__name__ for m in trunk]
    # the first convolution is a product over patches that also makes the second one's zero padding
    pool = "WindowMaxPool2d"
    assert kinds == ["Identity", "PatchConv2d", "Tanh", "Identity", "Conv2d", pool, "Tanh", "Conv2d", pool, "Tanh"]


def test_stop_gradient_next_keeps_e_next_out_of_the_graph():
    """With stop_gradient_next, L_τ and L'_d1 do not reach the encoder through e(s'), only through e(s)."""
    kwargs = dict(buffer_size=100, learning_starts=100, batch_size=8, seed=0)
    weights = {t: 0.0 for t in ["mf", "reward", "discount", "random_pairs", "ball"]}
    grads = {}
    for stop in (False, True):
        model = CRAR("CnnPolicy", "CRAR/Catcher-v0", loss_weights=weights, stop_gradient_next=stop, **kwargs)
        model.learn(100)
        th.manual_seed(0)
        data = model.replay_buffer.sample(8)
        # the same batch, its next observations replaced by the observations: with the gradient through e(s'),
        # L'_d1 and L_τ of x vs itself would get gradients from both sides
        terms = model.compute_losses(data)
        total = terms["transition"] + 0.2 * terms["successive_pairs"]
        model.policy.optimizer.zero_grad()
        total.backward()
        grads[stop] = th.cat([p.grad.flatten() for p in model.policy.encoder.parameters()])
        # recompute by hand: the stopped version equals the gradient with e(s') detached
        if stop:
            x = model.policy.encode(data.observations)
            x_next = model.policy.encode(data.next_observations).detach()
            tau = model.policy.transition(x, data.actions.long().flatten())
            from sb3_crar import losses

            nd = 1.0 - data.dones.flatten()
            by_hand = losses.transition_loss(x, tau, x_next, nd) + 0.2 * losses.distinct_states_loss(x, x_next)
            model.policy.optimizer.zero_grad()
            by_hand.backward()
            expected = th.cat([p.grad.flatten() for p in model.policy.encoder.parameters()])
            th.testing.assert_close(grads[True], expected, rtol=1e-5, atol=1e-7)
    assert not th.allclose(grads[False], grads[True])
