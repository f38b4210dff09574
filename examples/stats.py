"""
The statistics over seeds of the example scripts, as rliable computes them: the mean and the interquartile mean
(IQM) with 95 % stratified-bootstrap confidence intervals (``rly.get_interval_estimates``, percentile method), a
mean or IQM band along a curve, the probability of improvement with its bootstrap interval, and their text in the
Markdown summaries.

rliable draws its bootstrap indices from NumPy's global generator (not from ``random_state``), so every estimate
seeds it with its ``seed`` (and restores its state afterwards): each number does not depend on which other
estimates were computed before it, and reruns give the same numbers.

rliable (the ``experiments`` extra) is imported inside the functions that call it: it is an optional dependency,
and a heavy one (pandas, statsmodels, arch and matplotlib, about a second), so the scripts import this module and
run their experiments without it; only their ``--aggregate`` needs it.
"""

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import scipy.stats


def measured_by_all(measures: list[str], runs: list[dict[str, Any]]) -> list[str]:
    """
    The measures every run has, in the order given: a measure added to a script after some of its runs were made is
    reported only once every run has it (the older runs still aggregate on the others).

    :param measures: measure names
    :param runs: one mapping of measure -> value per run
    :return: the measures of ``measures`` present in every run
    """
    return [m for m in measures if all(m in run for run in runs)]


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed NumPy's global generator (which rliable's bootstrap draws from) and restore its state afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _mean_and_iqm(scores: np.ndarray) -> np.ndarray:
    """
    rliable's ``aggregate_mean`` and ``aggregate_iqm`` of ``(runs, tasks)`` scores, computed as they compute them
    (the IQM: ``scipy.stats.trim_mean(scores, 0.25, axis=None)``'s partition and mean, the same numbers) without
    SciPy's per-call argument handling, which made the bootstrap's 2000 calls per interval most of an aggregation's
    time (``tests/test_aggregate.py`` checks the values against rliable's).

    :param scores: a bootstrap sample, ``(runs, tasks)``
    :return: ``[mean, IQM]``
    """
    flat = np.asarray(scores, dtype=float).ravel()
    cut = int(0.25 * flat.size)
    middle = np.partition(flat, (cut, flat.size - cut - 1))[cut : flat.size - cut]
    return np.array([np.mean(np.mean(scores, axis=0)), np.mean(middle)])


def interval_estimates(values: list[float], reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Mean and IQM over seeds with their 95 % stratified-bootstrap confidence intervals (rliable, percentile method).

    :param values: one value per seed (at least one)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: ``n``, ``values``, ``mean``, ``mean_ci``, ``iqm``, ``iqm_ci`` (CIs as ``[low, high]``)
    """
    from rliable import library as rly

    scores = np.asarray(values, dtype=float).reshape(-1, 1)  # (runs, tasks = 1)
    with _seeded(seed):
        points, intervals = rly.get_interval_estimates({"x": scores}, _mean_and_iqm, reps=reps)
    point, interval = points["x"], intervals["x"]
    return {
        "n": len(values),
        "values": [float(v) for v in values],
        "mean": float(point[0]),
        "mean_ci": [float(interval[0, 0]), float(interval[1, 0])],
        "iqm": float(point[1]),
        "iqm_ci": [float(interval[0, 1]), float(interval[1, 1])],
    }


def mean_band(curves: np.ndarray, reps: int = 2000, seed: int = 0) -> dict[str, list]:
    """
    The mean over seeds of a curve at every step, with its 95 % percentile-bootstrap interval: the seeds resampled
    with replacement ``reps`` times, the same resample for every step (one task, so the stratified bootstrap of
    rliable is this plain one; vectorized over the steps instead of one rliable call per step).

    :param curves: one curve per seed, ``(seeds, steps)``
    :param reps: bootstrap replications
    :param seed: seed of the resampling
    :return: ``{"mean": [...], "ci": [[low, high], ...]}``, one entry per step
    """
    n = curves.shape[0]
    index = np.random.default_rng(seed).integers(0, n, size=(reps, n))
    means = curves[index].mean(axis=1)  # (reps, steps)
    low, high = np.percentile(means, [2.5, 97.5], axis=0)
    return {"mean": curves.mean(axis=0).tolist(), "ci": np.stack([low, high], axis=1).tolist()}


def _iqm_per_step(scores: np.ndarray) -> np.ndarray:
    """IQM over runs at each step of ``scores`` (runs, 1, steps): ``metrics.aggregate_iqm`` of each step, vectorized."""
    return np.asarray(scipy.stats.trim_mean(scores[:, 0, :], proportiontocut=0.25, axis=0))


def iqm_band(curves: np.ndarray, reps: int = 2000, seed: int = 0) -> dict[str, list[float]]:
    """
    The IQM over seeds of a curve at every step, with its 95 % band from rliable's stratified bootstrap applied per
    step (the steps are strata: the seeds are resampled independently at each step, so each band is a marginal,
    per-step interval).

    :param curves: one curve per seed, ``(seeds, steps)``
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: ``{"iqm": [...], "ci_low": [...], "ci_high": [...]}``, one entry per step
    """
    from rliable import library as rly

    scores = np.asarray(curves)[:, None, :]  # (runs, tasks = 1, steps)
    with _seeded(seed):
        points, intervals = rly.get_interval_estimates({"x": scores}, _iqm_per_step, reps=reps)
    return {
        "iqm": [float(v) for v in points["x"]],
        "ci_low": [float(v) for v in intervals["x"][0]],
        "ci_high": [float(v) for v in intervals["x"][1]],
    }


def probability_of_improvement(x: list[float], y: list[float], reps: int = 2000, seed: int = 0) -> tuple[float, list[float]]:
    """
    P(X > Y) for a seed of X against a seed of Y, with its 95 % CI (rliable's independent-samples bootstrap).

    :param x: values of policy X, one per seed
    :param y: values of policy Y, one per seed
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the probability of improvement and ``[low, high]``
    """
    from rliable import library as rly
    from rliable import metrics

    pair = (np.asarray(x, dtype=float).reshape(-1, 1), np.asarray(y, dtype=float).reshape(-1, 1))
    with _seeded(seed):
        _, intervals = rly.get_interval_estimates({"x,y": pair}, fast_probability_of_improvement, reps=reps)
    interval = np.asarray(intervals["x,y"]).reshape(2)
    return float(metrics.probability_of_improvement(*pair)), [float(interval[0]), float(interval[1])]


def fast_probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """
    ``metrics.probability_of_improvement``, vectorized: the Mann-Whitney U of X over Y divided by ``n_x * n_y``,
    i.e. P(x > y) + P(x = y) / 2 over all pairs of runs, averaged over tasks (identical X and Y give 0.5, as in
    rliable). The same numbers as rliable's, about 30 times faster in the bootstrap, which calls it ``reps`` times.

    :param scores_x: (runs of X, tasks)
    :param scores_y: (runs of Y, tasks)
    :return: the probability of improvement of X over Y
    """
    x, y = scores_x[:, None, :], scores_y[None, :, :]
    return float(np.mean(np.mean(x > y, axis=(0, 1)) + 0.5 * np.mean(x == y, axis=(0, 1))))


def interval_text(estimate: dict[str, Any], key: str = "iqm", digits: int = 2) -> str:
    """
    :param estimate: from :func:`interval_estimates`
    :param key: ``"iqm"`` or ``"mean"``
    :param digits: decimals
    :return: ``"value [low, high]"``
    """
    low, high = estimate[f"{key}_ci"]
    return f"{estimate[key]:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def measures_table(rows: dict[str, dict[str, Any]], measures: dict[str, str], label: str, digits: int = 2) -> list[str]:
    """
    A Markdown table of interval estimates: one row per entry, a mean and an IQM column (with their 95 % intervals) per
    measure.

    :param rows: row name -> measure key -> estimate (from :func:`interval_estimates`)
    :param measures: measure key -> column title, in column order
    :param label: the title of the first column
    :param digits: decimals
    :return: the table's lines
    """
    lines = [
        f"| {label} | " + " | ".join(f"{title}: mean | IQM" for title in measures.values()) + " |",
        "|---|" + "---|---|" * len(measures),
    ]
    for name, entry in rows.items():
        cells = [f"{interval_text(entry[m], 'mean', digits)} | {interval_text(entry[m], digits=digits)}" for m in measures]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def compare_means(
    name: str,
    a: dict[str, Any],
    baseline: str,
    b: dict[str, Any],
    title: str,
    reps: int = 2000,
    seed: int = 0,
    digits: int = 2,
) -> dict[str, Any]:
    """
    One policy against a baseline on one measure, by their mean over seeds: the probability of improvement and whether
    the 95 % intervals of the means separate (never with a single seed on either side: its interval is a point).

    :param name: the policy
    :param a: its estimate (:func:`interval_estimates`)
    :param baseline: the baseline
    :param b: the baseline's estimate
    :param title: the measure, in words
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param digits: decimals in the sentence
    :return: ``policy``, ``baseline``, ``separate``, ``higher`` (None unless separate), ``probability_of_improvement``
        and its ``_ci``, and a plain-words ``sentence``
    """
    prob, prob_ci = probability_of_improvement(a["values"], b["values"], reps, seed)
    higher = name if a["mean_ci"][0] > b["mean_ci"][1] else baseline if b["mean_ci"][0] > a["mean_ci"][1] else None
    if min(a["n"], b["n"]) < 2:
        higher, verdict = None, "not testable (one seed)"
    else:
        verdict = f"mean intervals separate ({higher} higher)" if higher else "mean intervals overlap"
    return {
        "policy": name,
        "baseline": baseline,
        "separate": higher is not None,
        "higher": higher,
        "probability_of_improvement": prob,
        "probability_of_improvement_ci": prob_ci,
        "sentence": (
            f"{name} vs {baseline} ({title}, {a['n']} vs {b['n']} seeds): mean {interval_text(a, 'mean', digits)} vs "
            f"{interval_text(b, 'mean', digits)}: {verdict}; P({name} > {baseline}) = {prob:.2f} "
            f"[{prob_ci[0]:.2f}, {prob_ci[1]:.2f}]"
        ),
    }
