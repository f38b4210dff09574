"""Each loss of sb3_crar.losses against a value computed by hand on a tiny batch."""

import math

import pytest
import torch as th

from sb3_crar import CRAR, losses


def test_double_dqn_target_and_model_free_loss():
    rewards = th.tensor([1.0, -1.0])
    discounts = th.tensor([0.9, 0.0])  # second transition is terminal
    q_next_online = th.tensor([[0.0, 2.0], [5.0, 1.0]])  # argmax: 1, 0
    q_next_target = th.tensor([[10.0, 3.0], [7.0, 8.0]])
    target = losses.double_dqn_target(rewards, discounts, q_next_online, q_next_target)
    # 1 + 0.9 * Q_target(s', 1) = 1 + 0.9 * 3; terminal: -1
    assert th.allclose(target, th.tensor([1.0 + 0.9 * 3.0, -1.0]))
    q_taken = th.tensor([3.0, 0.0])
    expected = ((3.0 - 3.7) ** 2 + (0.0 + 1.0) ** 2) / 2
    assert losses.model_free_loss(q_taken, target).item() == pytest.approx(expected)


def test_reward_and_discount_losses():
    assert losses.reward_loss(th.tensor([0.5, 1.0]), th.tensor([1.0, -1.0])).item() == pytest.approx((0.25 + 4.0) / 2)
    assert losses.discount_loss(th.tensor([0.9, 0.1]), th.tensor([0.9, 0.0])).item() == pytest.approx(0.01 / 2)


def test_transition_loss_masks_terminal_transitions():
    x = th.tensor([[0.0, 0.0], [1.0, 1.0]])
    tau = th.tensor([[1.0, 0.0], [5.0, 5.0]])
    x_next = th.tensor([[0.0, 2.0], [0.0, 0.0]])
    # sample 0: error (1, -2) -> mean square 2.5; sample 1 is terminal -> ignored
    value = losses.transition_loss(x, tau, x_next, th.tensor([1.0, 0.0]))
    assert value.item() == pytest.approx(2.5)
    assert losses.transition_loss(x, tau, x_next, th.tensor([0.0, 0.0])).item() == 0.0
    # structured abstract states: the mean over all the features of a sample
    xs = th.zeros(1, 2, 2, 2)
    assert losses.transition_loss(xs, th.ones(1, 2, 2, 2), xs, th.ones(1)).item() == pytest.approx(1.0)


def test_transition_loss_has_no_gradient_from_terminal_samples():
    x = th.randn(4, 3, requires_grad=True)
    tau = th.randn(4, 3)
    x_next = th.randn(4, 3)
    losses.transition_loss(x, tau, x_next, th.tensor([1.0, 0.0, 1.0, 0.0])).backward()
    assert x.grad is not None
    assert th.all(x.grad[[1, 3]] == 0) and th.any(x.grad[[0, 2]] != 0)


def test_distinct_states_loss():
    x1 = th.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    x2 = th.tensor([[3.0, 4.0], [0.1, 0.0], [0.0, 0.0]])
    # distances 5 (clipped to sqrt(10)), 0.1, 0 (clipped to 1e-3)
    expected = (math.exp(-5 * math.sqrt(10)) + math.exp(-5 * 0.1) + math.exp(-5 * 1e-3)) / 3
    assert losses.distinct_states_loss(x1, x2, c_d=5.0).item() == pytest.approx(expected, rel=1e-6)


def test_distinct_states_loss_has_finite_gradient_for_equal_states():
    x = th.zeros(2, 3, requires_grad=True)
    losses.distinct_states_loss(x, x.roll(1, dims=0)).backward()
    assert x.grad is not None and th.isfinite(x.grad).all()


def test_ball_loss():
    x = th.tensor([[0.5, -0.9], [2.0, 0.0], [0.0, -3.0]])
    # ||x||_inf^2 - 1: 0.81 - 1 -> 0; 4 - 1 = 3; 9 - 1 = 8
    assert losses.ball_loss(x).item() == pytest.approx((0.0 + 3.0 + 8.0) / 3)


def test_ball_loss_structured_is_per_location():
    """Structured state: the max over channels at each location, then the mean over locations and samples."""
    x = th.zeros(1, 2, 2, 2)
    x[0, 0, 0, 0] = 2.0  # location (0, 0): max over channels 2 -> 4 - 1 = 3
    x[0, 1, 1, 1] = -3.0  # location (1, 1): 9 - 1 = 8; the two other locations: 0
    assert losses.ball_loss(x).item() == pytest.approx((3.0 + 8.0 + 0.0 + 0.0) / 4)


def test_interpretability_loss():
    tau = th.tensor([[2.0, 0.0, 7.0], [0.0, -1.0, 7.0], [1.0, 1.0, 0.0]])
    actions = th.tensor([0, 0, 1])
    directions = th.tensor([[1.0, 0.0], [0.0, 0.0]])
    has_direction = th.tensor([1.0, 0.0])  # action 1 has no direction: sample 2 ignored
    # cos((2, 0), (1, 0)) = 1; cos((0, -1), (1, 0)) = 0
    value = losses.interpretability_loss(tau, actions, directions, has_direction, eps=0.0)
    assert value.item() == pytest.approx(-0.5)


TERMS = ["mf", "reward", "discount", "transition", "random_pairs", "successive_pairs", "ball"]


@pytest.mark.parametrize("term", TERMS)
def test_zero_weight_removes_the_term_and_its_gradient(term, make_crar):
    """With every weight 0 but one, only that term is computed and only the heads it involves get a gradient."""
    weights = {t: 0.0 for t in TERMS} | {term: 1.0}
    model = make_crar(loss_weights=weights, buffer_size=100, learning_starts=0, seed=0)
    model.learn(40)  # fill the buffer a little
    if term == "ball":  # push the abstract states out of the unit ball, where L_d2 has a gradient
        with th.no_grad():
            model.policy.encoder.net[-1][-1].weight.mul_(100.0)
    data = model.replay_buffer.sample(8)
    terms = model.compute_losses(data)
    assert set(terms) == {term}
    model.policy.optimizer.zero_grad()
    terms[term].backward()
    heads = {
        "q_net": model.policy.q_net,
        "reward_net": model.policy.reward_net,
        "discount_net": model.policy.discount_net,
        "transition_net": model.policy.transition_net,
    }
    expected_head = {"mf": "q_net", "reward": "reward_net", "discount": "discount_net", "transition": "transition_net"}.get(
        term
    )
    for name, head in heads.items():
        has_grad = any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
        assert has_grad == (name == expected_head), name
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.encoder.parameters())


def test_interpretability_term_is_computed_only_with_directions(make_crar):
    kwargs = dict(buffer_size=100, learning_starts=0, seed=0)
    model = make_crar(**kwargs)
    model.learn(20)
    assert "interpretability" not in model.compute_losses(model.replay_buffer.sample(4))
    model = make_crar(interpretability_directions={0: [1.0, 0.0]}, **kwargs)
    model.learn(20)
    assert "interpretability" in model.compute_losses(model.replay_buffer.sample(4))


def test_reconstruction_loss():
    decoded = th.tensor([[0.0, 1.0], [0.5, 0.5]])
    observations = th.tensor([[0.0, 0.0], [1.0, 0.5]])
    assert losses.reconstruction_loss(decoded, observations).item() == pytest.approx((1.0 + 0.25) / 4)


def test_reconstruction_weight_builds_a_decoder_and_trains_it(tmp_path, make_crar):
    kwargs = dict(buffer_size=100, learning_starts=0, seed=0)
    model = make_crar(**kwargs)
    assert model.policy.decoder_net is None
    model.learn(20)
    assert "reconstruction" not in model.compute_losses(model.replay_buffer.sample(4))
    with pytest.raises(ValueError, match="decoder"):
        model.policy.decode(th.zeros(1, 3))
    weights = {"random_pairs": 0.0, "successive_pairs": 0.0, "ball": 0.0, "reconstruction": 1.0}
    model = make_crar(loss_weights=weights, **kwargs)
    assert model.policy.decoder_net is not None
    model.learn(20)
    data = model.replay_buffer.sample(8)
    assert model.policy.decode(model.policy.encode(data.observations)).shape == data.observations.shape
    terms = model.compute_losses(data, ["reconstruction"])
    model.policy.optimizer.zero_grad()
    terms["reconstruction"].backward()
    for module in (model.policy.decoder_net, model.policy.encoder):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    decoder_ids = {id(p) for p in model.policy.decoder_net.parameters()}
    assert decoder_ids <= {id(p) for p in model.policy.online_parameters()}
    model.save(tmp_path / "ae.zip")
    loaded = CRAR.load(tmp_path / "ae.zip")
    assert loaded.policy.decoder_net is not None
    for p, q in zip(model.policy.decoder_net.parameters(), loaded.policy.decoder_net.parameters(), strict=True):
        assert th.equal(p, q)


def test_interpretability_loss_normalises_both_vectors_and_adds_eps():
    """cos(u, v) = u·v / (‖u‖‖v‖ + ε), with non-unit directions and the default ε = 1e-6, in float64."""
    tau = th.tensor([[3.0, 4.0, 9.0], [1e-3, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=th.float64)
    actions = th.tensor([0, 1, 2])
    directions = th.tensor([[0.0, 2.0], [1e-3, 0.0], [5.0, 5.0]], dtype=th.float64)
    has_direction = th.tensor([1.0, 1.0, 0.0])
    # sample 0: 8 / (5 · 2 + ε); sample 1: 1e-6 / (1e-6 + 1e-6) = 0.5; sample 2: its action has no direction
    expected = -(8.0 / (10.0 + 1e-6) + 0.5) / 2
    assert losses.interpretability_loss(tau, actions, directions, has_direction).item() == pytest.approx(expected, rel=1e-12)
    value = losses.interpretability_loss(tau, actions, directions, has_direction, eps=0.0).item()
    assert value == pytest.approx(-(0.8 + 1.0) / 2, rel=1e-12)


def test_interpretability_loss_without_any_direction_is_zero_with_a_gradient():
    tau = th.tensor([[1.0, 2.0], [3.0, 4.0]], requires_grad=True)
    value = losses.interpretability_loss(tau, th.tensor([0, 0]), th.ones(2, 2), th.tensor([0.0, 1.0]))
    assert value.item() == 0.0
    value.backward()  # a graph, so that the summed loss still backpropagates
    assert tau.grad is not None and th.equal(tau.grad, th.zeros(2, 2))
