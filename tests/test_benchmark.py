"""
The benchmark (``python -m benchmarks.bench``) runs in quick mode and writes a complete bench.json and bench.md, its
sections run alone, and the layer table (``python -m benchmarks.layers``) covers the trunk: slow tests (5 s to a
minute each), which ``pytest -m slow`` runs. The operator timer's check, and the check that ``--device`` reaches
every model (a tiny run of every section, in this process), are fast.
"""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from benchmarks import bench, planning, step
from benchmarks.step import OP_GROUPS, OperatorTimer, op_group

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ["meta", "memory", "gradient_step", "guard", "planning", "throughput", "targets"]


def _positive(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0


@pytest.mark.slow
def test_quick_benchmark_writes_every_section(tmp_path):
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.bench",
            "--quick",
            "--baseline",
            "HEAD",
            "--device",
            "cpu",
            "--output-dir",
            str(tmp_path),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    results = json.loads((tmp_path / "bench.json").read_text())
    for section in SECTIONS:
        assert section in results, section
    assert results["meta"]["quick"] and results["meta"]["threads"] == 1
    assert results["meta"]["device"] == "cpu" and results["meta"]["torch_device"] == "cpu"

    steps = results["gradient_step"]["rows"]
    assert {(r["algo"], r["env"]) for r in steps} >= {("DQN", "CRAR/Catcher-v0"), ("CRAR", "CRAR/KeyMaze-v0")}
    assert {r["loss_mode"] for r in steps if r["algo"] == "CRAR"} == {"sum", "separate"}
    assert any(r["latent"].startswith("structured") for r in steps)
    assert any(r["options"] == {"stop_gradient_next": True} for r in steps)
    assert results["gradient_step"]["baseline_commit"]
    for row in steps:
        assert row["device"] == "cpu"
        assert _positive(row["ms_per_step"]) and _positive(row["steps_per_s"])
        assert row["ratio_to_dqn"] is None if row["algo"] == "DQN" else _positive(row["ratio_to_dqn"])
        assert 0 < row["efficiency"] < 1 and _positive(row["gflop_per_step"])
        # HEAD's tree has every option but the newest; rows it cannot build have no baseline time
        assert row["speedup_vs_baseline"] is None or _positive(row["speedup_vs_baseline"])
    assert any(_positive(row["speedup_vs_baseline"]) for row in steps)
    assert 0 < results["guard"]["fraction_of_step"] < 1

    planning = results["planning"]["rows"]
    assert {(r["model"], r["depth"], r["n_obs"]) for r in planning} == {
        (model, depth, n_obs)
        for model in ["KeyMaze structured 3x8x8", "Catcher vector 3"]
        for depth in [0, 1, 3, 6]
        for n_obs in [1, 16]
    }
    for row in planning:
        for key in ["batched_ms_per_action", "batched_ratio_to_d0", "recursive_ms_per_action", "speedup_batched_vs_recursive"]:
            assert _positive(row[key]), (key, row)
        assert row["q_plan_agree"], row  # the library's batched planner and the recursive one give the same Q_plan

    throughput = results["throughput"]
    assert {r["env"] for r in throughput["envs"]} == {"CRAR/SimpleMaze-v0", "CRAR/Catcher-v0", "CRAR/KeyMaze-v0"}
    assert all(_positive(r["steps_per_s"]) for r in throughput["envs"])
    assert {r["algo"] for r in throughput["learn"]["rows"]} == {"CRAR", "DQN"}
    assert all(_positive(r["steps_per_s"]) for r in throughput["learn"]["rows"])
    assert all(0 < r["outside_train_fraction"] < 1 for r in throughput["learn"]["rows"])

    memory = results["memory"]
    plain, optimized = sorted(memory["rows"], key=lambda r: r["optimize_memory_usage"])
    assert plain["nbytes_200k"] >= 2 * 200_000 * 48 * 48  # observations and next observations, uint8
    assert 0 < optimized["nbytes_200k"] < plain["nbytes_200k"]
    assert all(_positive(r["resident_after_fill"]) and _positive(r["resident_200k"]) for r in memory["rows"])
    assert isinstance(memory["crar_optimize_memory_usage"]["accepted"], bool)

    assert {t["target"] for t in results["targets"]} == {
        "speedup",
        "efficiency",
        "step_ratio",
        "planning_d3",
        "learn_overhead",
        "guard_cost",
        "batched_speedup_d6",
        "buffer_gib",
    }
    assert all(_positive(t["value"]) and isinstance(t["pass"], bool) for t in results["targets"])

    report = (tmp_path / "bench.md").read_text()
    assert "torch" in report and "--quick" in report and "threads: 1" in report
    assert "| ms / step |" in report and ("PASS" in report or "MISS" in report)


@pytest.mark.slow
def test_sections_run_alone(tmp_path):
    def bench(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "benchmarks.bench", "--quick", "--output-dir", str(tmp_path), *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=150,
        )

    completed = bench("--sections", "memory")
    assert completed.returncode == 0, completed.stderr[-3000:]
    results = json.loads((tmp_path / "bench.json").read_text())
    assert set(results) == {"meta", "memory", "targets"} and results["meta"]["sections"] == ["memory"]
    assert [t["target"] for t in results["targets"]] == ["buffer_gib"]
    assert "## 1. Gradient step" not in (tmp_path / "bench.md").read_text()
    refused = bench("--sections", "guard")
    assert refused.returncode != 0 and "guard needs gradient_step" in refused.stderr


def run_module(module: str, *args: str, timeout: float) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` from the repository root and check that it succeeds."""
    completed = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    return completed


@pytest.mark.slow
def test_layer_table_covers_every_layer_of_the_trunk(tmp_path):
    output = tmp_path / "layers.md"
    run_module("benchmarks.layers", "--batch", "2", "--repeats", "1", "--output", str(output), timeout=120)
    layers, algorithms = output.read_text().split("## Each convolution with each algorithm PyTorch offers")
    rows = [line for line in layers.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 10  # pad, conv, tanh, pad, conv, pool, tanh, conv, pool, tanh
    assert sum("Conv2d" in row for row in rows) == 3 and all(" ms" not in row for row in rows)
    convs = [row.split(" | ")[6] for row in rows if "Conv2d" in row]  # GFLOP, counted: forward and backward
    assert all(float(cell) > 0 for cell in convs)
    # each convolution with each algorithm: oneDNN in both layouts, im2col + GEMM in both, PatchConv2d, NNPACK
    cells = [line.strip("| ").split(" | ") for line in algorithms.splitlines() if line.startswith("| ") and "→" in line]
    assert [row[0] for row in cells] == [shape for shape in ("1→8, 2×2", "8→16, 2×2", "16→32, 3×3") for _ in range(6)]
    for row in cells:
        timed_backward = row[1] != "NNPACK"  # NNPACK's convolution has no backward of its own
        assert (row[4] != "-") == timed_backward and (not timed_backward or float(row[4]) > 0), row


def test_operator_timer_times_forward_and_backward_operators():
    weight = th.randn(8, 1, 2, 2, requires_grad=True)
    timer = OperatorTimer()
    with timer:
        out = th.tanh(th.nn.functional.conv2d(th.randn(2, 1, 6, 6), weight))
        out.sum().backward()
    assert weight.grad is not None and weight.grad.abs().sum() > 0  # the block computed what it computes without it
    assert {"convolution", "convolution_backward", "tanh", "tanh_backward"} <= set(timer.seconds)
    assert all(seconds >= 0 for seconds in timer.seconds.values())
    groups = {name for name, _ in OP_GROUPS}
    assert op_group("convolution_backward") == "convolution backward" and op_group("convolution") == "convolution forward"
    assert op_group("_foreach_addcdiv_") == "optimizer and clipping" and op_group("t") == "views (no data moved)"
    assert op_group("mse_loss") == "other" and {op_group(name) for name in timer.seconds} <= groups | {"other"}


#: A run of every section in seconds: one gradient step per configuration, a handful of environment steps (and, set in
#: the test, planning at depths 0 and 1 of one observation).
TINY_BUDGET = dataclasses.replace(bench.QUICK, separate_envs=(), plan_min_time_s=0.0)
TINY_BUDGET = dataclasses.replace(TINY_BUDGET, buffer_fill=40, step_rounds=1, env_steps=20, env_rounds=1)
TINY_BUDGET = dataclasses.replace(TINY_BUDGET, learn_starts=40, learn_steps=5, buffer_transitions=100)
TINY_BUDGET = dataclasses.replace(TINY_BUDGET, explore_buffers=(50, 120), explore_steps=10)


class InProcessWorker:
    """The gradient-step section's worker (:class:`benchmarks.step.Worker`) in this process, on this checkout."""

    def __init__(self, name: str, tree: Path | None):
        self.models: dict[str, Any] = {}

    def ask(self, command: dict[str, Any]) -> dict[str, Any]:
        answer = step.handle_command(json.loads(json.dumps(command)), self.models)  # the command as the worker reads it
        assert answer is not None
        return answer

    def close(self) -> None:
        pass


def test_device_flag_reaches_every_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    ``--device`` reaches every model the quick benchmark builds, CRAR and DQN, in every section, and the results
    record it. On the CPU whatever the machine: with CUDA hidden, ``auto`` (what every constructor must receive, not
    the default ``cpu``) is the CPU.
    """
    built: list[tuple[str, Any]] = []
    init = OffPolicyAlgorithm.__init__

    def recording_init(self: OffPolicyAlgorithm, *args: Any, **kwargs: Any) -> None:
        built.append((type(self).__name__, kwargs.get("device")))
        init(self, *args, **kwargs)

    monkeypatch.setattr(th.cuda, "is_available", lambda: False)
    monkeypatch.setattr(OffPolicyAlgorithm, "__init__", recording_init)
    monkeypatch.setattr(step, "Worker", InProcessWorker)
    monkeypatch.setattr(bench, "QUICK", TINY_BUDGET)
    monkeypatch.setattr(planning, "PLANNING_DEPTHS", [0, 1])
    monkeypatch.setattr(planning, "PLANNING_BATCHES", [1])
    monkeypatch.setattr(planning, "PLANNING_ROUNDS", 1)
    results = bench.main(["--quick", "--device", "auto", "--output-dir", str(tmp_path)])

    assert {name for name, _ in built} == {"CRAR", "DQN"} and len(built) >= 10
    assert all(device == "auto" for _, device in built), built
    assert results["meta"]["device"] == "auto" and results["meta"]["torch_device"] == "cpu"
    assert results["gradient_step"]["device"] == "auto"
    devices = [row["device"] for row in results["gradient_step"]["rows"] + results["planning"]["rows"]]
    devices += [row["device"] for row in results["throughput"]["learn"]["rows"] + results["exploration"]["rows"]]
    devices += [results["guard"]["device"], results["memory"]["crar_optimize_memory_usage"]["device"]]
    assert devices and set(devices) == {"cpu"}
    assert "device: cpu" in (tmp_path / "bench.md").read_text()
    assert json.loads((tmp_path / "bench.json").read_text())["meta"]["device"] == "auto"


def test_device_cuda_is_refused_without_cuda(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(th.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--device", "cuda", "--output-dir", str(tmp_path)])
    assert "--device cuda: no CUDA device" in capsys.readouterr().err
    assert not (tmp_path / "bench.json").exists()


@pytest.mark.slow
def test_distance_benchmark_writes_its_table_and_both_ways_agree(tmp_path):
    run_module("benchmarks.distances", "--rounds", "1", "--searches", "1", "--output-dir", str(tmp_path), timeout=300)
    result = json.loads((tmp_path / "distances.json").read_text())
    assert [row["features"] for row in result["rows"]] == [8, 16, 32, 64, 128, 512]
    assert all(row["same_actions"] and row["same_novelties"] for row in result["rows"])
    assert all(_positive(row["ms_per_search"][way]) for row in result["rows"] for way in ("exact", "fast"))
    rows = [
        line for line in (tmp_path / "distances.md").read_text().splitlines() if line.startswith("| ") and line[2].isdigit()
    ]
    assert len(rows) == 6 and all(row.endswith(("| exact |", "| fast |")) for row in rows)


def test_committed_distance_benchmark_agrees_with_the_code():
    # the committed run: both ways gave the same results at every width, the search takes the fast ranking where it
    # is faster at 64 features and more, and the threshold it records is the code's
    from sb3_crar.exploration import FAST_DISTANCE_FEATURES

    result = json.loads((ROOT / "benchmarks" / "results" / "distances.json").read_text())
    assert result["fast_distance_features"] == FAST_DISTANCE_FEATURES
    assert all(row["same_actions"] and row["same_novelties"] for row in result["rows"])
    assert all(row["exact_over_fast"] > 1 for row in result["rows"] if row["features"] >= 64)


def test_the_distance_figures_in_the_docs_are_the_committed_run():
    result = json.loads((ROOT / "benchmarks" / "results" / "distances.json").read_text())
    row = {row["features"]: row for row in result["rows"]}
    wide, narrow = row[512], row[8]
    text = " ".join((ROOT / "docs" / "performance.md").read_text().split())
    assert (
        f"At 512 features one search (7 actions, depth 3, 2000 known states) takes {wide['ms_per_search']['fast']:.1f} ms "
        f"against {wide['ms_per_search']['exact']:.1f} ms, {wide['exact_over_fast']:.2f} times less" in text
    )
    assert f"the exact differences alone are faster (ratio {narrow['exact_over_fast']:.2f})" in text
    assert narrow["exact_over_fast"] < 1 and f"From `FAST_DISTANCE_FEATURES` ({result['fast_distance_features']})" in text
