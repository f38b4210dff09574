"""
The key maze's statistics over seeds (:mod:`examples.key_maze`'s per-seed result files,
``<folder>/runs/<kind>_seed<k>.json``), with rliable (:mod:`examples.stats`).

Every run file holds ``history`` (the paper's protocol: one row per epoch, a score per policy), ``final`` (the
low-variance protocol: one number per policy) and ``diagnostics.held_out_mazes`` (good-action rates). The policies
are the keys of ``final``; a seed may lack a file (runs land one by one): every number uses the seeds present for
its policy and says how many.

Per policy, over seeds, the mean and the interquartile mean (IQM) with 95 % stratified-bootstrap confidence
intervals (``rly.get_interval_estimates``, percentile method) of three measures:

- ``paper_score``: the running mean over the last 10 epochs of ``history`` (mean of the last min(10, n) scores);
- ``final_score``: ``final``;
- ``good_action_rate``: ``diagnostics.held_out_mazes.good_action_rate_<...>`` (see :func:`good_action_key`).

Pairwise comparisons (the paper's claim "D > 0 beats D = 0, DDQN and the pure model-based planner"): every policy
``<kind>_D<d>`` with ``d > 0`` (a planner of a run kind) against every other policy that is not such a planner
(``crar_D0``, ``ddqn``, ``model_based_D3``): the probability of improvement (``metrics.probability_of_improvement``,
its CI from rliable's independent-samples bootstrap of an exact vectorized equivalent,
:func:`examples.stats.fast_probability_of_improvement`) and whether the 95 % IQM intervals separate (not with a single seed).

The figure ``scores.png``: left, the paper-protocol curve (10-epoch running mean) per policy: the IQM over seeds at
each epoch with its 95 % band, from rliable's stratified bootstrap applied per epoch (the epochs are strata: the
seeds are resampled independently at each epoch, so each band is a marginal, per-epoch interval); right, the
final-score IQM with its CI per policy.

rliable draws its bootstrap indices from NumPy's global generator (not from ``random_state``), so every estimate
seeds it with ``--seed`` (and restores its state afterwards): each number does not depend on which other policies
or runs are present, and reruns give the same numbers.

Writes ``summary.json`` (every number, the seeds per policy, the runs' commits, argv and settings), ``summary.md``
and ``scores.png`` in the folder (or ``--output-dir``), and prints the Markdown:

    python -m examples.key_maze_summary results/key_maze
"""

import argparse
import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from examples.records import load_runs
from examples.stats import interval_estimates, interval_text, iqm_band, probability_of_improvement

MEASURES = ("paper_score", "final_score", "good_action_rate")
MEASURE_TITLES = {"paper_score": "paper score", "final_score": "final score", "good_action_rate": "good-action rate"}
PLANNER = re.compile(r"(?P<kind>.+)_D(?P<depth>\d+)")


def policy_kinds(runs: list[dict[str, Any]]) -> dict[str, str]:
    """
    The policies of the runs (the keys of ``final``, in order of first appearance) and the run kind of each.

    :param runs: the runs from :func:`load_runs`
    :return: policy name -> kind of the runs that evaluate it
    """
    kinds: dict[str, str] = {}
    for run in runs:
        for policy in run.get("final", {}):
            kinds.setdefault(policy, str(run["kind"]))
    return kinds


def good_action_key(policy: str, kind: str) -> str:
    """
    The key of a policy's good-action rate in ``diagnostics``.

    The greedy policy of a run kind (the policy named as the kind, e.g. ``ddqn``) is measured as ``D0``; a policy
    ``<kind>_<rest>`` as ``<rest>`` (``crar_D3`` -> ``good_action_rate_D3``); any other policy by its own name
    (``model_based_D3`` -> ``good_action_rate_model_based_D3``).

    :param policy: the policy's name
    :param kind: the kind of the runs that evaluate it
    :return: the diagnostics key
    """
    if policy == kind:
        return "good_action_rate_D0"
    if policy.startswith(kind + "_"):
        return "good_action_rate_" + policy[len(kind) + 1 :]
    return "good_action_rate_" + policy


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def running_mean(scores: list[float], window: int = 10) -> list[float]:
    """
    The running mean of epoch scores: at epoch ``i``, the mean of the scores of epochs ``max(0, i - window + 1)..i``.

    :param scores: one score per epoch
    :param window: number of epochs averaged
    :return: one running mean per epoch
    """
    return [float(np.mean(scores[max(0, i - window + 1) : i + 1])) for i in range(len(scores))]


def paper_curve(run: dict[str, Any], policy: str, window: int = 10) -> tuple[list[int], list[float]]:
    """
    A run's paper-protocol curve for one policy: the running mean of its epoch scores in ``history``.

    :param run: one run
    :param policy: the policy's name
    :param window: number of epochs of the running mean
    :return: the gradient steps of the epochs that score the policy, and the running mean at each
    """
    rows = [row for row in run.get("history", []) if _finite(row.get(policy))]
    return [int(row["gradient_steps"]) for row in rows], running_mean([float(row[policy]) for row in rows], window)


def per_seed_values(
    runs: list[dict[str, Any]], kinds: dict[str, str], window: int = 10
) -> dict[str, dict[str, dict[int, float]]]:
    """
    Every measure's value per policy and seed (a seed without a finite value for a measure is left out of it).

    :param runs: the runs from :func:`load_runs`
    :param kinds: policy -> kind, from :func:`policy_kinds`
    :param window: number of epochs of the paper protocol's running mean
    :return: measure -> policy -> seed -> value
    """
    values: dict[str, dict[str, dict[int, float]]] = {measure: {policy: {} for policy in kinds} for measure in MEASURES}
    for run in runs:
        seed = int(run["seed"])
        held_out = run.get("diagnostics", {}).get("held_out_mazes", {})
        for policy, kind in kinds.items():
            if run["kind"] != kind:
                continue
            curve = paper_curve(run, policy, window)[1]
            if curve:
                values["paper_score"][policy][seed] = curve[-1]
            final = run.get("final", {}).get(policy)
            if _finite(final):
                values["final_score"][policy][seed] = float(final)
            rate = held_out.get(good_action_key(policy, kind))
            if _finite(rate):
                values["good_action_rate"][policy][seed] = float(rate)
    return values


def summarize_policies(
    values: dict[str, dict[str, dict[int, float]]], kinds: dict[str, str], reps: int = 2000, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """
    The interval estimates of every measure of every policy.

    :param values: measure -> policy -> seed -> value, from :func:`per_seed_values`
    :param kinds: policy -> kind
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: policy -> ``kind``, ``seeds`` (every seed with a value for some measure) and, per measure with at least
        one seed, its estimates (:func:`interval_estimates`) and ``seeds``
    """
    summary: dict[str, dict[str, Any]] = {}
    for policy, kind in kinds.items():
        seeds = sorted({s for measure in MEASURES for s in values[measure][policy]})
        row: dict[str, Any] = {"kind": kind, "seeds": seeds}
        for measure in MEASURES:
            by_seed = values[measure][policy]
            if by_seed:
                row[measure] = {
                    "seeds": sorted(by_seed),
                    **interval_estimates([by_seed[s] for s in sorted(by_seed)], reps, seed),
                }
        summary[policy] = row
    return summary


def claim_pairs(kinds: dict[str, str]) -> list[tuple[str, str]]:
    """
    The pairs of the claim "D > 0 beats D = 0 and the other baselines".

    The candidates are the planners of a run kind, ``<kind>_D<d>`` with ``d > 0``; the baselines every other policy
    (``crar_D0``, ``ddqn``, ``model_based_D3``: a ``model_based`` policy is not a run kind).

    :param kinds: policy -> kind
    :return: (candidate, baseline) pairs
    """
    run_kinds = set(kinds.values())

    def is_planner(policy: str) -> bool:
        match = PLANNER.fullmatch(policy)
        return match is not None and match["kind"] in run_kinds and int(match["depth"]) > 0

    candidates = [p for p in kinds if is_planner(p)]
    baselines = [p for p in kinds if not is_planner(p)]
    return [(candidate, baseline) for candidate in candidates for baseline in baselines]


def compare(
    summary: dict[str, dict[str, Any]],
    values: dict[str, dict[str, dict[int, float]]],
    pairs: list[tuple[str, str]],
    reps: int = 2000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """
    Every pair on every measure: probability of improvement and whether the 95 % IQM intervals separate.

    :param summary: from :func:`summarize_policies`
    :param values: measure -> policy -> seed -> value
    :param pairs: (candidate, baseline) pairs
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: one row per pair and measure having seeds for both policies, with a plain-words ``sentence``; ``separate``
        is ``False`` when either policy has a single seed
    """
    rows = []
    for measure in MEASURES:
        for policy, baseline in pairs:
            if measure not in summary[policy] or measure not in summary[baseline]:
                continue
            a, b = summary[policy][measure], summary[baseline][measure]
            x = [values[measure][policy][s] for s in a["seeds"]]
            y = [values[measure][baseline][s] for s in b["seeds"]]
            p, p_ci = probability_of_improvement(x, y, reps, seed)
            higher = policy if a["iqm_ci"][0] > b["iqm_ci"][1] else baseline if b["iqm_ci"][0] > a["iqm_ci"][1] else None
            verdict = f"intervals separate ({higher} higher)" if higher else "intervals overlap"
            if min(a["n"], b["n"]) < 2:  # one seed: its bootstrap interval is a point, any difference would "separate"
                higher, verdict = None, "not testable (a single seed: its interval is a point)"
            digits = 3 if measure == "good_action_rate" else 2
            sentence = (
                f"{policy} vs {baseline} ({MEASURE_TITLES[measure]}, {a['n']} vs {b['n']} seeds): "
                f"IQM {interval_text(a, digits=digits)} vs {interval_text(b, digits=digits)}: {verdict}; "
                f"P({policy} > {baseline}) = {p:.2f} [{p_ci[0]:.2f}, {p_ci[1]:.2f}]"
            )
            rows.append(
                {
                    "measure": measure,
                    "policy": policy,
                    "baseline": baseline,
                    "n": [a["n"], b["n"]],
                    "iqm": [a["iqm"], b["iqm"]],
                    "iqm_ci": [a["iqm_ci"], b["iqm_ci"]],
                    "separate": higher is not None,
                    "higher": higher,
                    "probability_of_improvement": p,
                    "probability_of_improvement_ci": p_ci,
                    "sentence": sentence,
                }
            )
    return rows


def curves(
    runs: list[dict[str, Any]], kinds: dict[str, str], reps: int = 2000, seed: int = 0, window: int = 10
) -> dict[str, Any]:
    """
    The paper-protocol curve of every policy: the IQM over seeds of the running mean at each epoch, with its 95 % band.

    Only the epochs (gradient steps) that every seed of the policy has are kept.

    :param runs: the runs from :func:`load_runs`
    :param kinds: policy -> kind
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param window: number of epochs of the running mean
    :return: policy -> ``n`` (seeds), ``gradient_steps``, ``iqm``, ``ci_low``, ``ci_high``
    """
    result: dict[str, Any] = {}
    for policy, kind in kinds.items():
        per_seed = [dict(zip(*paper_curve(run, policy, window), strict=True)) for run in runs if run["kind"] == kind]
        per_seed = [curve for curve in per_seed if curve]
        if not per_seed:
            continue
        steps = sorted(set.intersection(*(set(curve) for curve in per_seed)))
        if not steps:
            continue
        band = iqm_band(np.array([[curve[s] for s in steps] for curve in per_seed]), reps, seed)
        result[policy] = {"n": len(per_seed), "gradient_steps": steps, **band}
    return result


def _settings(runs: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The settings every run shares, and per differing key its value in each run (file name -> value)."""
    keys = sorted({key for run in runs for key in run.get("settings", {})})
    common, differing = {}, {}
    missing = object()
    for key in keys:
        by_run = {run["file"]: run.get("settings", {}).get(key, missing) for run in runs}
        distinct = {json.dumps(v, sort_keys=True, default=str) for v in by_run.values() if v is not missing}
        if len(distinct) == 1 and missing not in by_run.values():
            common[key] = next(iter(by_run.values()))
        else:
            differing[key] = {name: (None if v is missing else v) for name, v in by_run.items()}
    return common, differing


def aggregate(
    folder: str | Path, reps: int = 2000, seed: int = 0, window: int = 10, random_walk: str | Path | None = None
) -> dict[str, Any]:
    """
    Every statistic of an experiment's runs (see the module's docstring).

    :param folder: the experiment's folder (holding ``runs/``)
    :param reps: bootstrap replications
    :param seed: seed of the bootstraps
    :param window: number of epochs of the paper protocol's running mean
    :param random_walk: the random policy's file (``python -m examples.key_maze --random-walk``); default
        ``<folder>/random_walk.json``. It does not depend on the training length, so runs of another length can
        share one file.
    :return: the content of ``summary.json``
    """
    runs = load_runs(folder)
    if not runs:
        raise FileNotFoundError(f"no run file <kind>_seed<k>.json under {folder}")
    kinds = policy_kinds(runs)
    values = per_seed_values(runs, kinds, window)
    summary = summarize_policies(values, kinds, reps, seed)
    settings, settings_differing = _settings(runs)
    random_rates = [
        float(rate)
        for run in runs
        if _finite(rate := run.get("diagnostics", {}).get("held_out_mazes", {}).get("random_good_rate"))
    ]
    return {
        "experiment": next((run["experiment"] for run in runs if "experiment" in run), Path(folder).name),
        "bootstrap": {
            "method": "rliable stratified bootstrap, percentile intervals",
            "reps": reps,
            "seed": seed,
            "confidence": 0.95,
        },
        "paper_window": window,
        "policies": summary,
        "comparisons": compare(summary, values, claim_pairs(kinds), reps, seed),
        "curves": curves(runs, kinds, reps, seed, window),
        "random_good_rate": float(np.mean(random_rates)) if random_rates else None,
        "random_walk": random_walk_estimates(folder if random_walk is None else random_walk, reps, seed),
        "runs": [
            {
                "file": run["file"],
                "kind": run["kind"],
                "seed": run["seed"],
                **{key: run.get("meta", {}).get(key) for key in ("commit", "argv", "started", "wall_seconds", "machine")},
            }
            for run in runs
        ],
        "settings": settings,
        "settings_differing": settings_differing,
    }


def random_walk_estimates(path: str | Path, reps: int = 2000, seed: int = 0) -> dict[str, Any] | None:
    """
    A uniformly random policy's scores (the file written by ``python -m examples.key_maze --random-walk``), with the agents'
    intervals.

    :param path: the file, or a folder holding it as ``random_walk.json``
    :param reps: bootstrap replications
    :param seed: seed of the bootstraps
    :return: ``{"file", "seeds", "final_score": estimate, "paper_score": estimate, "command"}``, or None without
        the file
    """
    path = Path(path)
    if path.is_dir():
        path = path / "random_walk.json"
    if not path.is_file():
        return None
    walk = json.loads(path.read_text())
    return {
        "file": str(path),
        "seeds": walk["seeds"],
        "final_score": interval_estimates(walk["final_score"], reps, seed),
        "paper_score": interval_estimates(walk["paper_score"], reps, seed),
        "command": " ".join(walk["meta"]["argv"]),
    }


def _seeds_text(seeds: list[int]) -> str:
    return f"{len(seeds)} ({', '.join(map(str, seeds))})"


def markdown(result: dict[str, Any]) -> str:
    """
    The Markdown summary: one table row per policy, then the claim sentences, one section per measure.

    :param result: from :func:`aggregate`
    :return: the Markdown text
    """
    policies = result["policies"]
    bootstrap = result["bootstrap"]
    lines = [
        f"# {result['experiment']}: {len(result['runs'])} runs",
        "",
        f"IQM over seeds [95 % CI: {bootstrap['method']}, {bootstrap['reps']} reps, seed {bootstrap['seed']}]. "
        f"Paper score: running mean over the last {result['paper_window']} epochs; final score: the low-variance "
        "protocol; good-action rate: held-out mazes.",
        "",
        "| policy | seeds | paper score IQM [CI] | final score IQM [CI] | good-action rate IQM [CI] |",
        "|---|---|---|---|---|",
    ]
    for policy, row in policies.items():
        cells = []
        for measure in MEASURES:
            if measure not in row:
                cells.append("-")
                continue
            cell = interval_text(row[measure], digits=3 if measure == "good_action_rate" else 2)
            if row[measure]["seeds"] != row["seeds"]:
                cell += f" (n={row[measure]['n']})"
            cells.append(cell)
        lines.append(f"| {policy} | {_seeds_text(row['seeds'])} | " + " | ".join(cells) + " |")
    if result.get("random_good_rate") is not None:
        lines += ["", f"Good-action rate of a uniformly random action: {result['random_good_rate']:.3f}."]
    if (walk := result.get("random_walk")) is not None:
        lines += [
            "",
            f"A uniformly random policy (`{walk['command']}`, seeds {walk['seeds']}): paper score "
            f"{interval_text(walk['paper_score'])}, final score {interval_text(walk['final_score'])} (IQM [CI]).",
        ]
    for measure in MEASURES:
        sentences = [row["sentence"] for row in result["comparisons"] if row["measure"] == measure]
        if sentences:
            lines += ["", f"## Claims on the {MEASURE_TITLES[measure]}", ""] + [f"- {s}" for s in sentences]
    commits = sorted({str(run["commit"]) for run in result["runs"] if run.get("commit")})
    lines += ["", f"Commits of the runs: {', '.join(commits) if commits else 'unknown'}.", ""]
    return "\n".join(lines)


def plot(result: dict[str, Any], path: str | Path) -> None:
    """
    Save the figure: the paper-protocol IQM curves with their bands, and the final-score IQM intervals.

    :param result: from :func:`aggregate`
    :param path: the image file
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    colors: Callable[[int], Any] = plt.get_cmap("tab10")
    names = list(result["policies"])
    for i, policy in enumerate(names):
        curve = result["curves"].get(policy)
        if curve is None:
            continue
        left.plot(curve["gradient_steps"], curve["iqm"], color=colors(i), label=f"{policy} (n={curve['n']})")
        left.fill_between(curve["gradient_steps"], curve["ci_low"], curve["ci_high"], color=colors(i), alpha=0.2)
    walk = result.get("random_walk")
    if walk is not None:
        left.axhline(walk["paper_score"]["iqm"], color="gray", linestyle="--", label="uniformly random policy")
    left.set_xlabel("gradient steps")
    left.set_ylabel(f"score ({result['paper_window']}-epoch running mean)")
    left.set_title("Paper protocol: IQM over seeds, 95 % bootstrap band")
    left.legend(fontsize="small")
    left.grid(alpha=0.3)
    rows = [(i, policy) for i, policy in enumerate(names) if "final_score" in result["policies"][policy]]
    for y, (i, policy) in enumerate(rows):
        estimate = result["policies"][policy]["final_score"]
        low, high = estimate["iqm_ci"]
        right.plot([low, high], [y, y], color=colors(i), linewidth=6, alpha=0.5, solid_capstyle="butt")
        right.plot([estimate["iqm"]], [y], "|", color="black", markersize=14)
    right.set_yticks(
        range(len(rows)), [f"{policy} (n={result['policies'][policy]['final_score']['n']})" for _, policy in rows]
    )
    if walk is not None:
        right.axvline(walk["final_score"]["iqm"], color="gray", linestyle="--", label="uniformly random policy")
        right.legend(fontsize="small", loc="upper left")
    right.invert_yaxis()
    right.set_xlabel("final score")
    right.set_title("Final score: IQM, 95 % CI")
    right.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """
    Aggregate a folder's runs, write ``summary.json``, ``summary.md`` and ``scores.png`` and print the Markdown.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: the content of ``summary.json``
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("folder", type=Path, help="the experiment's folder, holding runs/<kind>_seed<k>.json")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default 0)")
    parser.add_argument("--window", type=int, default=10, help="epochs of the paper protocol's running mean (default 10)")
    parser.add_argument("--output-dir", type=Path, default=None, help="where to write the outputs (default: the folder)")
    parser.add_argument(
        "--random-walk",
        type=Path,
        default=None,
        help="the random policy's scores (examples.key_maze --random-walk; default: <folder>/random_walk.json)",
    )
    args = parser.parse_args(argv)
    result = aggregate(args.folder, args.reps, args.seed, args.window, args.random_walk)
    output_dir = args.output_dir or args.folder
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown(result)
    (output_dir / "summary.md").write_text(text)
    plot(result, output_dir / "scores.png")
    print(text)
    return result


if __name__ == "__main__":
    main()
