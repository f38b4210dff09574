"""The paper's experiment scripts run end to end at a tiny size and write their results and figures."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str) -> None:
    completed = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), "--threads", "1", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert completed.returncode == 0, completed.stderr[-3000:]


def test_simple_maze_writes_metrics_and_figures(tmp_path):
    _run("simple_maze.py", "--gradient-steps", "5", "--transitions", "100", "--output-dir", str(tmp_path))
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["variants"]) == {"crar", "interpretability", "no_Ld", "autoencoder"}
    for name, row in results["variants"].items():
        assert 0.0 <= row["trustworthiness"] <= 1.0 and 0.0 <= row["transition_accuracy"] <= 1.0
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert not (tmp_path / "dataset.pkl").exists()


def test_key_maze_writes_score_curves_and_agents(tmp_path):
    _run(
        "key_maze.py",
        *("--gradient-steps", "4", "--eval-freq", "2", "--eval-steps", "10", "--transitions", "100"),
        *("--output-dir", str(tmp_path)),
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["summary"]) == {"crar_D0", "crar_D1", "crar_D3", "crar_D6", "model_based_D3", "ddqn"}
    for row in results["summary"].values():
        assert -5.0 <= row["final_running_mean"] <= 3.0
    assert [row["gradient_steps"] for row in results["runs"]["crar_seed0"]["history"]] == [2, 4]
    for name in ("scores.png", "crar_seed0.zip", "ddqn_seed0.zip"):
        assert (tmp_path / name).stat().st_size > 0


def test_catcher_writes_catch_rates_and_figures(tmp_path):
    output = tmp_path / "catcher.json"
    _run(
        "catcher.py",
        *("--timesteps", "150", "--eval-freq", "150", "--eval-episodes", "2"),
        *("--output", str(output), "--tensorboard-log", str(tmp_path / "runs")),
    )
    results = json.loads(output.read_text())
    assert 0.0 <= results["catch_rate_d0"] <= 1.0 and len(results["history"]) == 1
    for figure in results["figures"].values():
        assert Path(figure).stat().st_size > 0
    assert (tmp_path / "runs" / "catcher" / "progress.csv").exists()
