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


def test_key_maze_writes_one_result_file_per_agent_and_seed(tmp_path):
    _run(
        "key_maze.py",
        *("--gradient-steps", "4", "--eval-freq", "2", "--eval-steps", "10", "--transitions", "100"),
        *("--final-mazes", "3", "--diagnostic-mazes", "1", "--save-agents", "--output-dir", str(tmp_path)),
    )
    crar = json.loads((tmp_path / "runs" / "crar_seed0.json").read_text())
    ddqn = json.loads((tmp_path / "runs" / "ddqn_seed0.json").read_text())
    assert set(crar["final"]) == {"crar_D0", "crar_D1", "crar_D3", "crar_D6", "model_based_D3"} and set(ddqn["final"]) == {
        "ddqn"
    }
    for result in (crar, ddqn):
        assert all(-5.0 <= value <= 3.0 for value in result["final"].values())
        assert [row["gradient_steps"] for row in result["history"]] == [2, 4]
        assert "--eval-steps" in result["meta"]["argv"] and result["meta"]["commit"] and result["meta"]["machine"]["cpu"]
        assert 0.0 <= result["diagnostics"]["held_out_mazes"]["good_action_rate_D0"] <= 1.0
    assert 0.0 <= crar["diagnostics"]["held_out_mazes"]["good_action_rate_D6"] <= 1.0
    for name in ("crar_seed0.zip", "ddqn_seed0.zip"):
        assert (tmp_path / "agents" / name).stat().st_size > 0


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
