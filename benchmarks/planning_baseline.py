"""
Planning cost against a baseline commit: the ratio of one action's latency at D = 3 to D = 0 (encode + plan, and
``model.predict``; one observation, the catcher's vector abstract state, 1 torch thread), for this checkout and for
a commit's ``sb3_crar`` (from ``git archive``, as in :mod:`benchmarks.step`), each in a fresh process per round, the two trees
alternating round by round, so that a change of the machine's load reaches both. Within a process the depths are
interleaved in blocks of 20 calls. Writes ``benchmarks/results/planning_baseline.{json,md}``::

    python -m benchmarks.planning_baseline --baseline 45a6b79
"""

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.helpers import machine_description
from benchmarks.step import ROOT, checkout_baseline, worker_environment

DEPTHS = (0, 3)


def worker(seconds: float) -> dict[str, float]:
    """
    Time the actions of the ``sb3_crar`` this process imports (called in the worker process): encode + plan under
    ``no_grad`` (the planner itself), and ``model.predict`` (what a user calls: SB3's preprocessing, the policy's
    ``_predict``, the conversion back to NumPy).

    :param seconds: how long to time
    :return: the median milliseconds per action of each, at each depth (``d<D>_ms``, ``predict_d<D>_ms``)
    """
    import numpy as np
    import torch as th

    from sb3_crar import CRAR
    from sb3_crar.planning import plan, resolve_branching

    th.set_num_threads(1)
    # on the CPU, as the 1-thread timings say (the default device, "auto", would be CUDA where there is one)
    model = CRAR(
        "CnnPolicy",
        "CRAR/Catcher-v0",
        learning_starts=0,
        buffer_size=10,
        policy_kwargs=dict(latent_dim=3),
        seed=0,
        device="cpu",
    )
    policy = model.policy
    policy.set_training_mode(False)
    env = model.get_env()
    assert env is not None
    obs_np = env.reset()
    assert isinstance(obs_np, np.ndarray)
    obs = th.as_tensor(obs_np, device=policy.device)
    branching = {d: resolve_branching(None, d, policy.n_actions) for d in DEPTHS}

    def act(depth: int) -> Any:
        with th.no_grad():
            x = policy.encode(obs)
            return policy.q_values(x) if depth == 0 else plan(policy, x, branching[depth])[1]

    def predict(depth: int) -> Any:  # the depth is set before each block of calls, outside the timing
        return model.predict(obs_np, deterministic=True)

    calls = {f"d{d}_ms": (act, d) for d in DEPTHS} | {f"predict_d{d}_ms": (predict, d) for d in DEPTHS}
    samples: dict[str, list[float]] = {key: [] for key in calls}
    for _ in range(50):
        for fn, depth in calls.values():
            model.planning_depth = depth
            fn(depth)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        for key, (fn, depth) in calls.items():
            model.planning_depth = depth
            for _ in range(20):
                start = time.perf_counter()
                fn(depth)
                samples[key].append(time.perf_counter() - start)
    return {key: 1000 * float(np.median(values)) for key, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="a commit of this repository, e.g. 45a6b79")
    parser.add_argument("--rounds", type=int, default=3, help="processes per tree, alternating")
    parser.add_argument("--seconds", type=float, default=12.0, help="timing per process")
    parser.add_argument("--output-dir", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.seconds)))
        return
    trees = {"new": ROOT, "baseline": checkout_baseline(args.baseline)}
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for _ in range(args.rounds):
        for name, tree in trees.items():
            command = [sys.executable, "-m", "benchmarks.planning_baseline", "--baseline", args.baseline, "--worker"]
            command += ["--seconds", str(args.seconds)]
            # the tree's sb3_crar: the worker runs from the tree, the tree first on its PYTHONPATH
            env = worker_environment(tree)
            out = subprocess.run(command, capture_output=True, text=True, check=True, cwd=tree, env=env).stdout
            row = json.loads(out.strip().splitlines()[-1])
            row["ratio"] = row["d3_ms"] / row["d0_ms"]
            row["predict_ratio"] = row["predict_d3_ms"] / row["predict_d0_ms"]
            runs[name].append(row)
            print(
                f"{name}: encode + plan D0 {row['d0_ms']:.3f} ms, D3 {row['d3_ms']:.3f} ms ({row['ratio']:.2f}); predict "
                f"D0 {row['predict_d0_ms']:.3f} ms, D3 {row['predict_d3_ms']:.3f} ms ({row['predict_ratio']:.2f})",
                flush=True,
            )
    summary = {name: {key: statistics.median(r[key] for r in rows) for key in rows[0]} for name, rows in runs.items()}
    result: dict[str, Any] = {
        "command": shlex.join(["python", "-m", "benchmarks.planning_baseline", *sys.argv[1:]]),
        "baseline_commit": args.baseline,
        "machine": machine_description(),
        "runs": runs,
        "median": summary,
    }
    args.output_dir.mkdir(parents=True, exist_ok=True)
    (args.output_dir / "planning_baseline.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Planning D = 3 against D = 0 per action, this checkout and a baseline commit",
        "",
        f"- Command: `{result['command']}`",
        f"- Machine: {result['machine']['cpu']}, load average at start {result['machine']['load_average_at_start']}",
        "- Catcher, vector abstract state (3), one observation, 1 torch thread; median over "
        f"{args.rounds} alternating processes per tree of each process's median",
        "- encode + plan: the planner under `no_grad`; predict: `model.predict(obs, deterministic=True)`, the user's call",
        "",
        "| tree | encode + plan D = 0 ms | D = 3 ms | D = 3 / D = 0 | predict D = 0 ms | D = 3 ms | D = 3 / D = 0 |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, row in summary.items():
        label = "this checkout" if name == "new" else f"`{args.baseline}`"
        lines.append(
            f"| {label} | {row['d0_ms']:.3f} | {row['d3_ms']:.3f} | {row['ratio']:.2f} | "
            f"{row['predict_d0_ms']:.3f} | {row['predict_d3_ms']:.3f} | {row['predict_ratio']:.2f} |"
        )
    (args.output_dir / "planning_baseline.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
