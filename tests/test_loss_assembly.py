"""
The loss assembly of CRAR: ``compute_losses`` (which terms, from which encoder passes, with which settings) against
the terms written out from the policy's heads, and ``train`` (the sum and the separate steps, the logged values, the
step counter, the target refresh, the planning agreement's schedule) on a fixed batch.
"""

from typing import Any

import pytest
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.logger import Logger

from sb3_crar import CRAR
from sb3_crar.crar import AGREEMENT_INTERVAL

#: every term on, the auto-encoder ablation included
ALL_WEIGHTS = {"interpretability": 0.5, "reconstruction": 0.3}
DIRECTIONS = {0: [1.0, 0.0], 1: [0.0, 2.0]}


def filled(make_crar, batch: int = 32, **kwargs: Any) -> tuple[CRAR, Any]:
    """A CRAR model whose buffer holds 60 random CartPole transitions (nothing trained), a batch of it, a silent logger."""
    model = make_crar(buffer_size=200, learning_starts=10_000, seed=0, **kwargs)
    model.learn(60)
    model.set_logger(Logger(folder=None, output_formats=[]))
    th.manual_seed(1)
    data = model.replay_buffer.sample(batch)
    assert 0 < data.dones.sum() < batch  # terminal and non-terminal transitions both
    return model, data


def by_hand(model: CRAR, data: Any, discounts: th.Tensor) -> dict[str, th.Tensor]:
    """Every term from the policy's heads, the paper's formulas written out (``discounts``: γ per sample)."""
    policy = model.policy
    a = data.actions.long().flatten()
    r = data.rewards.flatten()
    not_done = 1.0 - data.dones.flatten()
    g = discounts * not_done
    with th.no_grad():
        x = policy.encode(data.observations)
        x_next = policy.encode(data.next_observations)
        best = policy.q_values(x_next).argmax(dim=1, keepdim=True)
        y = r + g * policy.q_values_target(policy.encode_target(data.next_observations)).gather(1, best).squeeze(1)
        tau = policy.transition(x, a)
        c_d = model.distance_constant

        def distinct(x1: th.Tensor, x2: th.Tensor) -> th.Tensor:
            return th.exp(-c_d * (x1 - x2).norm(dim=1).clamp(1e-3, 10.0**0.5)).mean()

        v = th.tensor([DIRECTIONS.get(int(action), [0.0, 0.0]) for action in a])
        u = tau[:, :2]
        cosine = (u * v).sum(dim=1) / (u.norm(dim=1) * v.norm(dim=1) + 1e-6)
        out = {
            "mf": ((policy.q_values(x).gather(1, a[:, None]).squeeze(1) - y) ** 2).mean(),
            "reward": ((policy.reward(x, a) - r) ** 2).mean(),
            "discount": ((policy.discount(x, a) - g) ** 2).mean(),
            "transition": ((x + tau - x_next).pow(2).mean(dim=1) * not_done).sum() / not_done.sum(),
            "random_pairs": distinct(x, x.roll(1, dims=0)),
            "successive_pairs": distinct(x, x_next),
            "ball": F.relu(x.abs().amax(dim=1) ** 2 - 1.0).mean(),
            "interpretability": -cosine.mean(),  # every CartPole action has a direction
        }
        if policy.decoder_net is not None:
            out["reconstruction"] = ((policy.decode(x) - policy.preprocess(data.observations)) ** 2).mean()
        return out


@pytest.mark.parametrize("n_step", [False, True])
def test_compute_losses_is_every_term_by_hand(make_crar, n_step):
    """Every term with distance_constant 2 (not the default 5), directions and a decoder; n-step data.discounts."""
    model, data = filled(
        make_crar, loss_weights=ALL_WEIGHTS, interpretability_directions=DIRECTIONS, distance_constant=2.0, gamma=0.9
    )
    if n_step:  # the n-step buffer's γ^n of each sample, in place of the model's gamma
        data = data._replace(discounts=th.linspace(0.1, 0.5, len(data.rewards))[:, None])
        discounts = data.discounts.flatten()
    else:
        discounts = th.full((len(data.rewards),), 0.9)
    terms = model.compute_losses(data)
    expected = by_hand(model, data, discounts)
    assert set(terms) == set(expected)
    for term, value in terms.items():
        assert value.item() == pytest.approx(expected[term].item(), rel=1e-5, abs=1e-7), term
    # the settings matter: another gamma, and the default C_d, give other values
    other = by_hand(model, data, discounts * 0.5)
    assert terms["discount"].item() != pytest.approx(other["discount"].item(), rel=1e-3)
    assert terms["mf"].item() != pytest.approx(other["mf"].item(), rel=1e-3)
    model.distance_constant = 5.0
    for term in ("random_pairs", "successive_pairs"):
        assert model.compute_losses(data, [term])[term].item() != pytest.approx(terms[term].item(), rel=1e-3)


def test_compute_losses_computes_the_terms_asked_for(make_crar):
    model, data = filled(make_crar, interpretability_directions=DIRECTIONS)
    assert set(model.compute_losses(data, ["reward"])) == {"reward"}
    assert set(model.compute_losses(data, ["ball", "mf"])) == {"ball", "mf"}
    value = model.compute_losses(data, ["interpretability"])["interpretability"]
    assert value.item() == pytest.approx(by_hand(model, data, th.zeros(1))["interpretability"].item(), rel=1e-5)


@pytest.mark.parametrize(
    "terms, stop_gradient_next, passes",
    [
        # e(s') only as a target: s and s' encoded apart, s' without a graph
        (["mf", "reward", "discount", "random_pairs", "ball"], False, [(32, True), (32, False)]),
        # L_τ or L'_d1: s and s' in one pass, with a graph through e(s')
        (["transition"], False, [(64, True)]),
        (["successive_pairs"], False, [(64, True)]),
        (["transition", "successive_pairs", "reward"], False, [(64, True)]),
        (["transition", "successive_pairs"], True, [(32, True), (32, False)]),
    ],
)
def test_encoder_passes(make_crar, terms, stop_gradient_next, passes):
    model, data = filled(make_crar)
    model.stop_gradient_next = stop_gradient_next
    encode, calls = model.policy.encode, []

    def spy(obs: th.Tensor) -> th.Tensor:
        calls.append((obs.shape[0], th.is_grad_enabled()))
        return encode(obs)

    model.policy.encode = spy  # type: ignore[method-assign]
    model.compute_losses(data, terms)
    assert calls == passes


@pytest.mark.parametrize(
    "terms, calls",
    [(["mf", "reward", "discount", "ball"], 0), (["interpretability"], 1), (["transition", "interpretability"], 1)],
)
def test_transition_head_is_called_once_when_needed(make_crar, terms, calls):
    model, data = filled(make_crar, interpretability_directions=DIRECTIONS)
    transition, called = model.policy.transition, []
    model.policy.transition = lambda x, a: called.append(1) or transition(x, a)  # type: ignore[method-assign]
    assert set(model.compute_losses(data, terms)) == set(terms)
    assert len(called) == calls


def spy_train(model: CRAR, data: Any) -> dict[str, list]:
    """Record what ``train`` does: the samples it asks for, the policy's mode and the terms it computes, the refreshes."""
    record: dict[str, list] = {"sample": [], "training": [], "terms": [], "refresh": [], "agreement": []}
    compute_losses, refresh, agreement = model.compute_losses, model.policy.refresh_targets, model.planning_agreement

    def sample(batch_size: int, env: Any = "missing") -> Any:
        record["sample"].append((batch_size, env))
        return data

    def compute(batch: Any, terms: list[str] | None = None) -> dict[str, th.Tensor]:
        record["training"].append(model.policy.training)
        out = compute_losses(batch, terms)
        record["terms"].append({t: v.item() for t, v in out.items()})
        return out

    def refresh_targets(tau: float) -> None:
        record["refresh"].append((model._n_updates, tau))
        refresh(tau)

    def planning_agreement(observations: th.Tensor) -> float:
        value = agreement(observations)
        record["agreement"].append((observations.shape[0], value))
        return value

    model.replay_buffer.sample = sample  # type: ignore[method-assign, union-attr]
    model.compute_losses = compute  # type: ignore[method-assign, assignment]
    model.policy.refresh_targets = refresh_targets  # type: ignore[method-assign]
    model.planning_agreement = planning_agreement  # type: ignore[method-assign]
    return record


def test_train_sums_the_terms_and_logs_them(make_crar):
    model, data = filled(make_crar, target_update_interval=2, tau=0.5, loss_weights={"successive_pairs": 0.7})
    record = spy_train(model, data)
    model._vec_normalize_env = normalize = object()  # type: ignore[assignment]
    model.policy.set_training_mode(False)
    before = [p.detach().clone() for p in model.policy.online_parameters()]
    model.train(3)  # the default batch size: 32
    assert record["sample"] == [(32, normalize)] * 3
    assert record["training"] == [True] * 3
    assert model._n_updates == 3
    assert record["refresh"] == [(2, 0.5)]
    assert record["agreement"] == []  # 3 % AGREEMENT_INTERVAL >= 3 gradient steps: not this call
    assert any(not th.equal(p, q) for p, q in zip(before, model.policy.online_parameters(), strict=True))
    active = model._active_terms()
    assert [set(step) for step in record["terms"]] == [set(active)] * 3
    logs, excluded = model.logger.name_to_value, model.logger.name_to_excluded
    assert set(logs) == {"train/n_updates", "train/learning_rate", "train/loss"} | {f"train/{t}_loss" for t in active}
    assert logs["train/n_updates"] == 3 and excluded["train/n_updates"] == ("tensorboard",)
    for term in active:
        mean = sum(step[term] for step in record["terms"]) / 3
        assert logs[f"train/{term}_loss"] == pytest.approx(mean, rel=1e-6), term
    total = sum(model.loss_weights[t] * step[t] for step in record["terms"] for t in active) / 3
    assert logs["train/loss"] == pytest.approx(total, rel=1e-6)


def test_train_on_zero_steps_does_nothing(make_crar):
    model, data = filled(make_crar)
    record = spy_train(model, data)
    model.train(0)
    assert model._n_updates == 0 and record["sample"] == [] and record["agreement"] == []
    assert set(model.logger.name_to_value) == {"train/n_updates"}


def test_separate_mode_steps_each_term_in_order(make_crar):
    """loss_mode="separate": per term, its loss on the current weights, then its optimizer's step, as written out."""
    kwargs = dict(loss_mode="separate", loss_weights={"successive_pairs": 0.7})
    model, data = filled(make_crar, **kwargs)
    reference, _ = filled(make_crar, **kwargs)
    reference.policy.load_state_dict(model.policy.state_dict())
    record = spy_train(model, data)
    model.train(1)

    reference._update_learning_rate(reference.policy.optimizer)
    values = {}
    for term, optimizer in reference.term_optimizers.items():
        values[term] = reference.compute_losses(data, [term])[term]
        reference._optimizer_step(optimizer, values[term])
    assert list(values) == model._active_terms() and len(values) > 1
    assert record["terms"] == [{t: pytest.approx(v.item(), rel=1e-6)} for t, v in values.items()]
    for p, q in zip(model.policy.online_parameters(), reference.policy.online_parameters(), strict=True):
        th.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)
    logs = model.logger.name_to_value
    for term, value in values.items():
        assert logs[f"train/{term}_loss"] == pytest.approx(value.item(), rel=1e-6)
    assert logs["train/loss"] == pytest.approx(sum(model.loss_weights[t] * v.item() for t, v in values.items()), rel=1e-6)


@pytest.mark.parametrize(
    "depth, n_updates, gradient_steps, logged",
    [
        (1, AGREEMENT_INTERVAL - 1, 1, True),  # reaches the interval
        (1, AGREEMENT_INTERVAL, 1, False),  # one past it
        (1, AGREEMENT_INTERVAL - 2, 3, True),  # passes it
        (1, AGREEMENT_INTERVAL // 2, 1, False),
        (2, 2 * AGREEMENT_INTERVAL - 1, 1, True),
        (0, AGREEMENT_INTERVAL - 1, 1, False),  # no planning, nothing to agree with
    ],
)
def test_planning_agreement_every_interval(make_crar, depth, n_updates, gradient_steps, logged):
    model, data = filled(make_crar)
    model.planning_depth = depth
    record = spy_train(model, data)
    model._n_updates = n_updates
    model.train(gradient_steps)
    if logged:
        assert [n for n, _ in record["agreement"]] == [16]  # 16 observations of the last batch of 32
        assert model.logger.name_to_value["train/planning_agreement"] == record["agreement"][0][1]
    else:
        assert record["agreement"] == [] and "train/planning_agreement" not in model.logger.name_to_value
