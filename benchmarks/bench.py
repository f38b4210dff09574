"""
Side-by-side performance benchmark of sb3-crar, in one process.

Measures, against Stable-Baselines3 baselines where one exists:

1. **Gradient step time** (:mod:`benchmarks.step`): ``CRAR.train()`` per gradient step (``loss_mode="sum"``, its
   ``stop_gradient_next`` variant, and ``"separate"``) against ``DQN.train()`` with the same encoder module
   (``CRARCnnEncoder``) and the same Q head (dense 20, 50, 20, tanh), batch 32, RMSprop, on Catcher (36x36, 3-D
   abstract state) and KeyMaze (48x48, 3-D abstract state, plus CRAR's structured 3x8x8 abstract state), with
   ``--baseline COMMIT`` against that commit's ``sb3_crar`` too. Each source tree is timed in a worker process of its
   own, the configurations and trees round-robin so that a change of machine load hits them alike; the median over
   rounds is reported, with the FLOPs of one step (``torch.utils.flop_counter``, a count that machine load does not
   disturb) and the efficiency: achieved GFLOP/s over the same worker's 1-thread GEMM rate. Also the cost of the
   non-finite guard.
2. **Planning latency per action**: the batched planner (``policy.encode`` then ``sb3_crar.planning.plan``) at depth
   D = 0, 1, 3, 6 with the default branching (all actions at the root, 2 below) for 1 and 16 observations at once,
   against the plain recursive planner that the tests check it against (``sb3_crar._reference``: node by node, one
   head call per node and action, each Q̂^d recomputed from the root).
3. **Throughput**: environment steps per second of each environment (random actions) and whole-run ``learn()``
   throughput on Catcher with ``train_freq=1`` (CRAR, and DQN for comparison), with the share of its time spent outside
   the gradient steps (acting, planning, buffer, logging).
4. **Replay buffer memory** for 2·10^5 key-maze transitions: logical size (``nbytes``) and resident size after
   filling it, with and without ``optimize_memory_usage``; and whether CRAR accepts ``optimize_memory_usage=True``.
5. **Acting with** ``exploration="novelty"`` (:mod:`benchmarks.exploration`): the cost of an environment step against
   the usual policy's, at two replay buffer sizes (bounded by the option's settings, not by the buffer).

Each section is a module of the ``benchmarks`` package (``step``, ``planning``, ``throughput``, ``memory``,
``exploration``; shared helpers in ``helpers``); this driver runs them, checks the targets and writes the report. Results go to
``<output-dir>/bench.json`` and ``<output-dir>/bench.md`` (a Markdown report whose header gives the
machine, torch version, thread count and the exact command); the report ends with PASS/MISS per target.

Usage::

    python -m benchmarks.bench                 # full run (minutes; run it on a quiet machine)
    python -m benchmarks.bench --quick         # CI-sized run, under a minute
    python -m benchmarks.bench --threads 4 --output-dir /tmp/bench
    python -m benchmarks.bench --quick --device cuda   # every model on the GPU (default: cpu, the CPU time)
    python -m benchmarks.bench --baseline ed6c3d9 --profile   # old and new trees side by side, and the time breakdown
"""

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.utils import get_device

from benchmarks.exploration import bench_exploration, markdown_exploration
from benchmarks.helpers import BATCH_SIZE, GIB, SEED, Budget, machine_description, table, timed
from benchmarks.memory import FULL_BUFFER_TRANSITIONS, bench_memory, markdown_memory
from benchmarks.planning import bench_planning, markdown_planning
from benchmarks.step import DEVICES, bench_gradient_steps, markdown_table
from benchmarks.throughput import bench_throughput, markdown_throughput
from examples.records import git_commit
from sb3_crar import CRAR

#: The README's targets, by key. Checked (not asserted) at the end of the report, see :func:`evaluate_targets`.
TARGETS = {
    "speedup": "CRAR gradient step >= 2.5x faster than the baseline commit's (ratio of medians)",
    "efficiency": "CRAR gradient step >= 40 % of the same process's 1-thread GEMM rate (key maze)",
    "step_ratio": "CRAR gradient step <= 1.5x DQN's, reference semantics (ratio of medians)",
    "planning_d3": "planning D=3 <= 2x D=0 per action, single observation, vector abstract state",
    "learn_overhead": "learn() on Catcher, train_freq 1, D=1: time outside the gradient steps <= 10 %",
    "guard_cost": "non-finite guard < 3 % of a gradient step",
    "batched_speedup_d6": "batched planner >= 10x faster than recursive at D=6, single observation",
    "buffer_gib": "replay buffer for 2x10^5 key-maze transitions < 1 GiB",
}


FULL = Budget(
    buffer_fill=1000,
    step_warmup=20,
    step_k=10,
    step_rounds=10,
    separate_envs=("CRAR/Catcher-v0", "CRAR/KeyMaze-v0"),
    plan_repeats=15,
    plan_min_time_s=1.0,
    measure_predict=True,
    recursive_repeats=3,
    recursive_max_obs=16,
    env_steps=5000,
    env_rounds=5,
    learn_starts=500,
    learn_steps=1000,
    buffer_transitions=FULL_BUFFER_TRANSITIONS,
    explore_buffers=(2_000, 50_000),
    explore_steps=2_000,
)
QUICK = Budget(
    buffer_fill=300,
    step_warmup=1,
    step_k=1,
    step_rounds=5,
    separate_envs=("CRAR/Catcher-v0",),
    plan_repeats=1,
    plan_min_time_s=0.1,
    measure_predict=False,
    recursive_repeats=1,
    recursive_max_obs=1,
    env_steps=500,
    env_rounds=3,
    learn_starts=100,
    learn_steps=30,
    buffer_transitions=10_000,
    explore_buffers=(500, 5_000),
    explore_steps=300,
)


# -- 1. gradient step time: benchmarks.step ------------------------------------------------------------------------------
def bench_steps(budget: Budget, baseline: str | None, threads: int, breakdown: bool, device: str = "cpu") -> dict[str, Any]:
    """
    The gradient-step section (:func:`step.bench_gradient_steps`): each source tree in a worker process of its own.

    :param budget: sizes of the run
    :param baseline: a commit to compare with (None: this checkout only)
    :param threads: torch threads of each worker
    :param breakdown: also time where a step's time goes, operator by operator
    :param device: the models' device
    :return: the section of the results
    """
    return bench_gradient_steps(
        buffer_fill=budget.buffer_fill,
        k=budget.step_k,
        warmup=budget.step_warmup,
        rounds=budget.step_rounds,
        separate_envs=budget.separate_envs,
        threads=threads,
        baseline=baseline,
        breakdown_steps=10 * budget.step_k if breakdown else 0,
        device=device,
    )


def guard_cost(steps: dict[str, Any], repeats: int = 2000, device: str = "cpu") -> dict[str, Any]:
    """
    Cost of the non-finite guard (``CRAR._check_finite``, one check over every loss term of a step) against the
    catcher's gradient step.

    :param steps: the gradient-step section
    :param repeats: checks timed
    :param device: the model's device
    :return: microseconds per check, the fraction of a step, the number of terms and the device
    """
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", buffer_size=64, learning_starts=64, seed=SEED, device=device)
    model.learn(64)
    terms = model.compute_losses(model.replay_buffer.sample(BATCH_SIZE))  # type: ignore[union-attr]
    terms = {term: value.detach() for term, value in terms.items()}
    model._check_finite(terms)
    seconds = min(timed(partial(model._check_finite, terms))[0] for _ in range(repeats))
    row = next(r for r in steps["rows"] if r["label"] == "CRAR Catcher-v0 vector 3 sum")
    fraction = 1000.0 * seconds / row["ms_per_step"]
    return {"us_per_check": 1e6 * seconds, "fraction_of_step": fraction, "terms": len(terms), "device": str(model.device)}


#: The sections, in the order they run.
SECTIONS = ("memory", "gradient_step", "guard", "planning", "throughput", "exploration")


# -- report -------------------------------------------------------------------------------------------------------------
#: One target check: (key in TARGETS, value, comparison, threshold, how it was measured).
TargetCheck = tuple[str, float, str, float, str]


def _gradient_step_checks(steps: dict[str, Any]) -> list[TargetCheck]:
    """The speedup, efficiency and step-ratio checks, from CRAR's reference rows (summed loss, no options)."""
    checks: list[TargetCheck] = []
    crar_rows = [r for r in steps["rows"] if r["algo"] == "CRAR" and r["loss_mode"] == "sum"]
    reference = [r for r in crar_rows if not r["options"]]
    for r in reference:
        if r["speedup_vs_baseline"] is not None:
            how = f"{r['env']}, {r['latent']}, vs {steps['baseline_commit']}"
            checks.append(("speedup", r["speedup_vs_baseline"], ">=", 2.5, how))
    for r in reference:
        if r["env"] == "CRAR/KeyMaze-v0":
            checks.append(("efficiency", r["efficiency"], ">=", 0.40, f"{r['env']}, {r['latent']}"))
    for r in reference:
        if r["latent"].startswith("vector"):
            checks.append(("step_ratio", r["ratio_to_dqn"], "<=", 1.5, f"{r['env']}, same encoder and Q head"))
    return checks


def _planning_depth3_checks(planning_rows: list[dict[str, Any]]) -> list[TargetCheck]:
    """Depth-3 planning of one vector observation against depth 0, batched and through ``policy.predict``."""
    checks: list[TargetCheck] = []
    for r in planning_rows:
        if r["n_obs"] == 1 and r["depth"] == 3 and "vector" in r["model"]:
            checks.append(("planning_d3", r["batched_ratio_to_d0"], "<=", 2.0, f"{r['model']}, encode + plan"))
            if r["predict_ratio_to_d0"] is not None:
                checks.append(("planning_d3", r["predict_ratio_to_d0"], "<=", 2.0, f"{r['model']}, policy.predict"))
    return checks


def _overhead_checks(results: dict[str, Any]) -> list[TargetCheck]:
    """The time ``learn`` spends outside ``train``, and the non-finite guard's cost, where those sections ran."""
    checks: list[TargetCheck] = []
    if "throughput" in results:
        crar_learn = next(r for r in results["throughput"]["learn"]["rows"] if r["algo"] == "CRAR")
        checks.append(("learn_overhead", crar_learn["outside_train_fraction"], "<=", 0.10, crar_learn["setting"]))
    if "guard" in results:
        guard = results["guard"]
        how = f"{guard['us_per_check']:.0f} µs per check, Catcher"
        checks.append(("guard_cost", guard["fraction_of_step"], "<", 0.03, how))
    return checks


def _planning_depth6_checks(planning_rows: list[dict[str, Any]]) -> list[TargetCheck]:
    """Batched against recursive planning at depth 6, one observation."""
    return [
        ("batched_speedup_d6", r["speedup_batched_vs_recursive"], ">=", 10.0, r["model"])
        for r in planning_rows
        if r["n_obs"] == 1 and r["depth"] == 6
    ]


def _memory_checks(results: dict[str, Any]) -> list[TargetCheck]:
    """The full replay buffer's size (without ``optimize_memory_usage``), where the memory section ran."""
    if "memory" not in results:
        return []
    plain = next(r for r in results["memory"]["rows"] if not r["optimize_memory_usage"])
    buffer_gib = max(plain["nbytes_200k"], plain["resident_200k"]) / GIB
    return [("buffer_gib", buffer_gib, "<", 1.0, "max of nbytes and resident, optimize_memory_usage=False")]


def evaluate_targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """
    Check the README's targets (reported, not asserted), one entry per environment or model.

    :param results: every section
    :return: one entry per check with its value, threshold and verdict
    """
    planning_rows = results.get("planning", {"rows": []})["rows"]
    checks = [
        *_gradient_step_checks(results.get("gradient_step", {"rows": []})),
        *_planning_depth3_checks(planning_rows),
        *_overhead_checks(results),
        *_planning_depth6_checks(planning_rows),
        *_memory_checks(results),
    ]
    out = []
    for key, value, op, threshold, how in checks:
        passed = value <= threshold if op == "<=" else value >= threshold if op == ">=" else value < threshold
        entry = {"target": key, "description": TARGETS[key], "value": value, "op": op, "threshold": threshold, "how": how}
        out.append({**entry, "pass": bool(passed)})
    return out


def markdown(results: dict[str, Any]) -> str:
    """
    The Markdown report.

    :param results: every section plus ``meta`` and ``targets``
    :return: the report
    """
    meta = results["meta"]
    machine = meta["machine"]
    lines = [
        "# sb3-crar benchmark" + (" (quick mode)" if meta["quick"] else ""),
        "",
        f"- Command: `{meta['command']}`" + (f", at commit `{meta['commit']}`" if meta.get("commit") else ""),
        f"- Machine: {machine['cpu']}, {machine['cpu_count']} logical CPUs, {machine['memory_total']} RAM, "
        f"{machine['platform']}, load average at start {machine['load_average_at_start']}",
        f"- Python {machine['python']}, torch {machine['torch']}, stable-baselines3 {machine['stable_baselines3']}, "
        f"numpy {machine['numpy']}",
        f"- torch threads: {machine['torch_threads']}; device: {meta.get('torch_device', 'cpu')}"
        + (f" ({meta['cuda_device_name']})" if meta.get("cuda_device_name") else "")
        + f"; seed {SEED}; wall time {meta['wall_time_s']:.1f} s",
    ]
    if "gradient_step" in results:
        lines += ["", "## 1. Gradient step time (batch 32)", "", *markdown_table(results["gradient_step"])]
    if "guard" in results:
        lines += [
            "",
            f"Non-finite guard (`CRAR._check_finite`, one `isfinite` over the {results['guard']['terms']} loss terms): "
            f"{results['guard']['us_per_check']:.1f} µs per gradient step, "
            f"{100 * results['guard']['fraction_of_step']:.2f} % of the catcher's step.",
        ]
    if "planning" in results:
        lines += ["", *markdown_planning(results["planning"])]
    if "throughput" in results:
        lines += ["", *markdown_throughput(results["throughput"])]
    if "memory" in results:
        lines += ["", *markdown_memory(results["memory"])]
    if "exploration" in results:
        lines += ["", *markdown_exploration(results["exploration"])]
    lines += [
        "",
        "## Targets",
        "",
        "Reported, not asserted."
        + (
            " Quick mode takes few samples, so its timings are noisy (more so on a loaded machine): quote a full run."
            if meta["quick"]
            else ""
        ),
        "",
    ]
    columns = [("target", "l"), ("checked on", "l"), ("value", "r"), ("threshold", "r"), ("verdict", "l")]
    rows = [
        [t["description"], t["how"], f"{t['value']:.3f}", f"{t['op']} {t['threshold']:g}", "PASS" if t["pass"] else "MISS"]
        for t in results["targets"]
    ]
    return "\n".join(lines + table(columns, rows)) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """
    Run every benchmark and write ``bench.json`` and ``bench.md``.

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: the results
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="CI-sized run (under a minute)")
    parser.add_argument(
        "--output-dir",
        type=Path,
        default=Path(__file__).resolve().parent / "results",
        help="where to write the results (default: benchmarks/results)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument(
        "--profile", action="store_true", help="add where a step's time goes (each operator timed: step.OperatorTimer)"
    )
    parser.add_argument("--baseline", help="a commit of this repository to time side by side, e.g. ed6c3d9")
    parser.add_argument(
        "--device",
        default="cpu",
        choices=DEVICES,
        help="device of every model built, CRAR and DQN (default cpu: the benchmark measures CPU time; auto: CUDA where "
        "there is one)",
    )
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=list(SECTIONS),
        default=list(SECTIONS),
        help="run only these sections (guard needs gradient_step; default: all)",
    )
    args = parser.parse_args(argv)
    if "guard" in args.sections and "gradient_step" not in args.sections:
        parser.error("--sections: guard needs gradient_step")
    if args.device == "cuda" and not th.cuda.is_available():
        parser.error("--device cuda: no CUDA device here")
    device = get_device(args.device)
    argv_used = sys.argv[1:] if argv is None else argv

    start = time.perf_counter()
    th.set_num_threads(args.threads)
    th.manual_seed(SEED)
    np.random.seed(SEED)
    budget = QUICK if args.quick else FULL
    results: dict[str, Any] = {
        "meta": {
            "command": shlex.join(["python", "-m", "benchmarks.bench", *argv_used]),
            "commit": git_commit(),  # the measured tree (+dirty: with uncommitted changes)
            "python_executable": sys.executable,
            "quick": args.quick,
            "threads": args.threads,
            "device": args.device,
            "torch_device": str(device),
            "cuda_device_name": th.cuda.get_device_name(device) if device.type == "cuda" else None,
            "seed": SEED,
            "budget": budget.__dict__,
            "sections": args.sections,
            "machine": machine_description(),
        }
    }
    steps = partial(bench_steps, baseline=args.baseline, threads=args.threads, breakdown=args.profile, device=args.device)
    sections: list[tuple[str, Callable[[Budget], dict[str, Any]]]] = [
        ("memory", partial(bench_memory, device=args.device)),
        ("gradient_step", steps),
        ("guard", lambda _: guard_cost(results["gradient_step"], device=args.device)),
        ("planning", partial(bench_planning, device=args.device)),
        ("throughput", partial(bench_throughput, device=args.device)),
        ("exploration", partial(bench_exploration, device=args.device)),
    ]
    for name, bench in sections:
        if name not in args.sections:
            continue
        section_start = time.perf_counter()
        results[name] = bench(budget)
        results[name]["wall_time_s"] = time.perf_counter() - section_start
        print(f"[bench] {name}: {results[name]['wall_time_s']:.1f} s", flush=True)
    results["targets"] = evaluate_targets(results)
    results["meta"]["wall_time_s"] = time.perf_counter() - start

    args.output_dir.mkdir(parents=True, exist_ok=True)
    (args.output_dir / "bench.json").write_text(json.dumps(results, indent=2) + "\n")
    report = markdown(results)
    (args.output_dir / "bench.md").write_text(report)
    print(report)
    return results


if __name__ == "__main__":
    main()
