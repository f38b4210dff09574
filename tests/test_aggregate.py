"""
Statistics over seeds (:mod:`examples.stats`, checked against rliable) and the key maze's aggregation
(:mod:`examples.key_maze_summary`) of synthetic per-seed run files (small bootstraps, so it stays fast). The
aggregation's command line runs in ``tests/test_examples.py``.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from examples import key_maze_summary, records, stats

CRAR_POLICIES = ("crar_D0", "crar_D1", "crar_D3", "crar_D6", "model_based_D3")
#: Mean level of each synthetic policy: crar_D1 is crar_D0 exactly (an identical pair), crar_D3 is far above ddqn.
LEVEL = {"crar_D0": -3.0, "crar_D1": -3.0, "crar_D3": 0.0, "crar_D6": -1.0, "model_based_D3": -3.5, "ddqn": -4.0}
EPOCHS = 12
REPS = 50


def _run_file(kind: str, seed: int) -> dict:
    """A synthetic run file of the key maze (:mod:`examples.key_maze`'s format)."""
    rng = np.random.default_rng(seed)
    noise = {name: 0.05 * rng.standard_normal(EPOCHS + 2) for name in LEVEL}
    noise["crar_D1"] = noise["crar_D0"]  # identical to crar_D0, seed by seed
    policies = CRAR_POLICIES if kind == "crar" else ("ddqn",)
    history = [
        {"gradient_steps": 100 * (epoch + 1), **{p: LEVEL[p] + 0.1 * epoch / EPOCHS + noise[p][epoch] for p in policies}}
        for epoch in range(EPOCHS)
    ]
    final = {p: LEVEL[p] + noise[p][EPOCHS] for p in policies}
    rate = {p: 0.5 + LEVEL[p] / 10 + noise[p][EPOCHS + 1] / 10 for p in policies}
    if kind == "crar":
        held_out = {f"good_action_rate_{p[5:] if p.startswith('crar_') else p}": rate[p] for p in policies}
    else:
        held_out = {"good_action_rate_D0": rate["ddqn"]}
    return {
        "experiment": "key_maze",
        "kind": kind,
        "seed": seed,
        "meta": {
            "argv": ["python", "-m", "examples.key_maze", "--seed", str(seed)],
            "commit": "abc1234",
            "machine": {},
            "started": "now",
        },
        "settings": {"gradient_steps": 100 * EPOCHS, "eval_freq": 100, "agent": kind},
        "history": history,
        "final": final,
        "diagnostics": {"held_out_mazes": {**held_out, "random_good_rate": 0.29}, "training_mazes": {}},
    }


def write_runs(folder: Path, seeds=range(5), missing: tuple[str, int] | None = None) -> Path:
    """
    Write synthetic key-maze run files, crar and ddqn, one per seed.

    :param folder: the experiment's folder (``runs/`` is made in it)
    :param seeds: the seeds
    :param missing: a (kind, seed) left out
    :return: ``folder``
    """
    runs = folder / "runs"
    runs.mkdir(parents=True)
    for kind in ("crar", "ddqn"):
        for seed in seeds:
            if (kind, seed) != missing:
                (runs / f"{kind}_seed{seed}.json").write_text(json.dumps(_run_file(kind, seed)))
    return folder


def comparison(result: dict, policy: str, baseline: str, measure: str) -> dict:
    """The one comparison of ``policy`` against ``baseline`` on ``measure`` in an aggregation's result."""
    (row,) = [r for r in result["comparisons"] if (r["policy"], r["baseline"], r["measure"]) == (policy, baseline, measure)]
    return row


def test_policies_and_good_action_keys():
    assert key_maze_summary.good_action_key("ddqn", "ddqn") == "good_action_rate_D0"
    assert key_maze_summary.good_action_key("crar_D3", "crar") == "good_action_rate_D3"
    assert key_maze_summary.good_action_key("model_based_D3", "crar") == "good_action_rate_model_based_D3"
    kinds = {p: "crar" for p in CRAR_POLICIES} | {"ddqn": "ddqn"}
    pairs = key_maze_summary.claim_pairs(kinds)
    assert len(pairs) == 9
    assert {p for p, _ in pairs} == {"crar_D1", "crar_D3", "crar_D6"}
    assert {b for _, b in pairs} == {"crar_D0", "ddqn", "model_based_D3"}
    assert key_maze_summary.running_mean([1.0, 2.0, 3.0], window=2) == [1.0, 1.5, 2.5]


def test_aggregate_five_seeds(tmp_path):
    folder = write_runs(tmp_path / "key_maze")
    runs = records.load_runs(folder)
    assert [(r["kind"], r["seed"]) for r in runs] == [("crar", s) for s in range(5)] + [("ddqn", s) for s in range(5)]
    result = key_maze_summary.aggregate(folder, reps=REPS)
    assert list(result["policies"]) == [*CRAR_POLICIES, "ddqn"]
    for policy, row in result["policies"].items():
        assert row["seeds"] == [0, 1, 2, 3, 4]
        for measure in key_maze_summary.MEASURES:
            estimate = row[measure]
            assert estimate["n"] == 5
            for key in ("mean", "iqm"):
                low, high = estimate[f"{key}_ci"]
                assert low <= estimate[key] <= high, (policy, measure, key)
    # the paper score of a seed is the mean of its last 10 epoch scores
    crar0 = _run_file("crar", 0)
    expected = np.mean([row["crar_D3"] for row in crar0["history"][-10:]])
    assert result["policies"]["crar_D3"]["paper_score"]["values"][0] == pytest.approx(expected)
    ddqn_rate = _run_file("ddqn", 0)["diagnostics"]["held_out_mazes"]["good_action_rate_D0"]
    assert result["policies"]["ddqn"]["good_action_rate"]["values"][0] == pytest.approx(ddqn_rate)
    model_based_rate = crar0["diagnostics"]["held_out_mazes"]["good_action_rate_model_based_D3"]
    assert result["policies"]["model_based_D3"]["good_action_rate"]["values"][0] == pytest.approx(model_based_rate)
    for measure in key_maze_summary.MEASURES:
        separated = comparison(result, "crar_D3", "ddqn", measure)
        assert separated["separate"] and separated["higher"] == "crar_D3"
        assert separated["probability_of_improvement"] == pytest.approx(1.0)
        assert "intervals separate (crar_D3 higher)" in separated["sentence"]
        identical = comparison(result, "crar_D1", "crar_D0", measure)
        assert not identical["separate"] and identical["higher"] is None
        assert identical["probability_of_improvement"] == pytest.approx(0.5)
        assert "intervals overlap" in identical["sentence"]
    curve = result["curves"]["crar_D3"]
    assert curve["n"] == 5 and curve["gradient_steps"] == [100 * (e + 1) for e in range(EPOCHS)]
    assert all(lo <= m <= hi for lo, m, hi in zip(curve["ci_low"], curve["iqm"], curve["ci_high"], strict=True))
    assert result["runs"][0]["commit"] == "abc1234" and result["runs"][0]["argv"][2] == "examples.key_maze"
    assert result["settings"] == {"eval_freq": 100, "gradient_steps": 100 * EPOCHS}
    assert set(result["settings_differing"]) == {"agent"}
    # reproducible: a fixed bootstrap seed gives the same numbers
    again = key_maze_summary.aggregate(folder, reps=REPS)
    assert again["policies"] == result["policies"] and again["comparisons"] == result["comparisons"]


def test_fast_probability_of_improvement_matches_rliable():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for n_x, n_y in ((5, 5), (5, 4), (1, 3), (7, 2)):
        x, y = rng.integers(0, 4, (n_x, 2)).astype(float), rng.integers(0, 4, (n_y, 2)).astype(float)  # with ties
        assert stats.fast_probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))
    x = rng.standard_normal((5, 1))
    assert stats.fast_probability_of_improvement(x, x.copy()) == pytest.approx(0.5)


def test_mean_and_iqm_are_rliables():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for shape in ((1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (7, 1), (10, 1), (5, 3)):
        for scores in (rng.standard_normal(shape), rng.integers(0, 3, shape).astype(float)):  # ties too
            mean, iqm = stats._mean_and_iqm(scores)
            assert mean == metrics.aggregate_mean(scores) and iqm == metrics.aggregate_iqm(scores), (shape, scores)


def test_a_single_seed_never_separates(tmp_path):
    result = key_maze_summary.aggregate(write_runs(tmp_path / "key_maze", seeds=[0]), reps=REPS)
    assert result["policies"]["crar_D3"]["final_score"]["n"] == 1
    row = comparison(result, "crar_D3", "ddqn", "final_score")
    assert not row["separate"] and "not testable" in row["sentence"]
