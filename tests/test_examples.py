"""The paper's experiment scripts run end to end at a tiny size and write their results and figures."""

import argparse
import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_crar import CRAR
from sb3_crar.metrics import neighbour_r2

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("examples_common", ROOT / "examples" / "common.py")
assert _spec is not None and _spec.loader is not None
common = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(common)


def test_common_flags_and_quick_run():
    parser = argparse.ArgumentParser()
    parser.add_argument("--gradient-steps", type=int, default=100)
    common.add_common_arguments(parser, "results/x", threads=0, quick="a short run")
    args = parser.parse_args(["--quick"])
    common.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert (args.gradient_steps, args.threads, args.output_dir) == (3, 0, Path("results/x_quick"))
    args = parser.parse_args(["--quick", "--output-dir", "elsewhere"])
    common.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert args.output_dir == Path("elsewhere")
    args = parser.parse_args([])
    common.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert (args.gradient_steps, args.output_dir) == (100, Path("results/x"))
    assert set(common.run_metadata()) == {"argv", "commit", "machine", "started"}


def test_true_transitions_of_the_simple_maze():
    maze = gym.make("CRAR/SimpleMaze-v0").unwrapped
    observations, states, next_index, labels = common.true_transitions(maze)
    assert len(observations) == len(states) == len(next_index) == len(labels) == 31 and next_index.shape[1] == 4
    for i, (row, col) in enumerate(states.tolist()):
        for action in range(4):
            nxt = states[next_index[i, action]]
            assert abs(nxt[0] - row) + abs(nxt[1] - col) <= 1  # one move, or none into a wall


def test_simple_maze_writes_metrics_and_figures(tmp_path, run_example):
    run_example(
        "simple_maze.py", *("--gradient-steps", "5", "--transitions", "100", "--threads", "1", "--output-dir", str(tmp_path))
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["variants"]) == {"crar", "interpretability", "no_Ld", "autoencoder"}
    for name, row in results["variants"].items():
        assert 0.0 <= row["trustworthiness"] <= 1.0 and 0.0 <= row["transition_accuracy"] <= 1.0
        assert -1.0 <= row["direction_cosine"] <= 1.0
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert not (tmp_path / "dataset.pkl").exists()


def test_simple_maze_stopped_and_resumed_computes_the_same_metrics(tmp_path, run_example):
    args = ["--gradient-steps", "4", "--transitions", "100", "--threads", "1", "--variants", "no_Ld"]
    run_example("simple_maze.py", *args, "--output-dir", str(tmp_path / "whole"))
    cut = [*args, "--output-dir", str(tmp_path / "cut"), "--checkpoint-every", "2", "--stop-after", "0"]
    assert "stopped at gradient step 2 of 4" in run_example("simple_maze.py", *cut).stdout
    assert "resuming from gradient step 2 of 4" in run_example("simple_maze.py", *cut).stdout
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())["variants"]["no_Ld"]
    resumed = json.loads((tmp_path / "cut" / "results.json").read_text())["variants"]["no_Ld"]
    assert [(s["from_step"], s["to_step"]) for s in resumed["segments"]] == [(0, 2), (2, 4)]
    for key in ("train_wall_seconds", "figure", "segments"):
        whole.pop(key), resumed.pop(key)
    assert resumed == whole and not (tmp_path / "cut" / "checkpoints").exists()
    with pytest.raises(AssertionError, match="one variant a run"):
        run_example("simple_maze.py", "--checkpoint-every", "2", "--variants", "crar", "no_Ld", "--output-dir", str(tmp_path))


def test_simple_maze_aggregates_seeds(tmp_path, run_example):
    folders = []
    for seed, value in enumerate([0.9, 0.7, 0.8]):
        folder = tmp_path / f"seed{seed}"
        folder.mkdir()
        variants = {"crar": {"trustworthiness": value, "transition_accuracy": value / 2, "spread": 1.0}}
        variants["crar"] |= {"direction_cosine": value} if seed > 0 else {}  # a measure that seed 0's run predates
        if seed < 2:
            variants["no_Ld"] = {"trustworthiness": 0.5, "transition_accuracy": 0.0, "spread": 0.001}
        run = {"seed": seed, "gradient_steps": 30, "stop_gradient_next": False, "variants": variants, "argv": ["x"]}
        (folder / "results.json").write_text(json.dumps(run))
        folders.append(str(folder))
    run_example("simple_maze.py", "--aggregate", *folders, "--output-dir", str(tmp_path / "summary"))
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    crar = summary["variants"]["crar"]
    assert summary["seeds"] == [0, 1, 2] and crar["seeds"] == [0, 1, 2] and summary["variants"]["no_Ld"]["seeds"] == [0, 1]
    assert abs(crar["trustworthiness"]["mean"] - 0.8) < 1e-9 and 0.7 - 1e-9 <= crar["trustworthiness"]["mean_ci"][0] < 0.8
    assert "direction_cosine" not in crar and "trustworthiness" in summary["variants"]["no_Ld"]
    assert (
        "| crar | 3 |" in (tmp_path / "summary" / "summary.md").read_text()
        and "| –" in (tmp_path / "summary" / "summary.md").read_text()
    )


def test_simple_maze_aggregates_variants_run_apart(tmp_path, run_example):
    # the long runs: one folder per variant, all seed 0; one (variant, seed) twice is refused
    folders = []
    for name in ("crar", "no_Ld", "crar"):
        folder = tmp_path / f"{name}{len(folders)}"
        folder.mkdir()
        variants = {name: {"trustworthiness": 0.9, "transition_accuracy": 0.8, "spread": 1.0}}
        run = {"seed": 0, "gradient_steps": 30, "stop_gradient_next": False, "variants": variants, "argv": ["x"]}
        (folder / "results.json").write_text(json.dumps(run))
        folders.append(str(folder))
    run_example("simple_maze.py", "--aggregate", *folders[:2], "--output-dir", str(tmp_path / "summary"))
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    assert summary["seeds"] == [0] and list(summary["variants"]) == ["crar", "no_Ld"]
    with pytest.raises(AssertionError, match=r"\(variant, seed\) appears twice"):
        run_example("simple_maze.py", "--aggregate", *folders, "--output-dir", str(tmp_path / "twice"))


def test_key_maze_writes_one_result_file_per_agent_and_seed(tmp_path, run_example):
    run_example(
        "key_maze.py",
        *("--gradient-steps", "4", "--eval-freq", "2", "--eval-steps", "10", "--transitions", "100", "--threads", "1"),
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


def test_key_maze_random_walk_is_scored_and_aggregated(tmp_path, run_example):
    """``--random-walk`` scores a uniformly random policy under both protocols, and the aggregation reports it."""
    args = ("--random-walk", "--seed", "0", "1", "--final-mazes", "3", "--eval-steps", "20", "--threads", "1")
    run_example("key_maze.py", *args, "--output-dir", str(tmp_path))
    walk = json.loads((tmp_path / "random_walk.json").read_text())
    assert walk["seeds"] == [0, 1] and walk["final_mazes"] == 3 and "--random-walk" in walk["meta"]["argv"]
    for protocol in ("final_score", "paper_score"):
        assert len(walk[protocol]) == 2 and all(-5.0 <= value <= 3.0 for value in walk[protocol])
    # the same seed gives the same scores; the aggregation reads the file beside the runs
    run_example("key_maze.py", *args, "--output-dir", str(tmp_path / "again"))
    assert json.loads((tmp_path / "again" / "random_walk.json").read_text())["final_score"] == walk["final_score"]
    spec = importlib.util.spec_from_file_location("aggregate", ROOT / "examples" / "aggregate.py")
    assert spec is not None and spec.loader is not None
    aggregate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(aggregate)
    estimates = aggregate.random_walk_estimates(tmp_path, reps=20)
    assert estimates["seeds"] == [0, 1] and estimates["final_score"]["values"] == walk["final_score"]
    assert aggregate.random_walk_estimates(tmp_path / "nothing") is None


def test_catcher_writes_catch_rates_and_figures(tmp_path, run_example):
    output = tmp_path / "catcher.json"
    run_example(
        "catcher.py",
        *("--timesteps", "150", "--eval-freq", "150", "--eval-episodes", "2", "--threads", "1"),
        *("--output", str(output), "--tensorboard-log", str(tmp_path / "runs")),
    )
    results = json.loads(output.read_text())
    assert 0.0 <= results["catch_rate_d0"] <= 1.0 and len(results["history"]) == 1
    for figure in results["figures"].values():
        assert Path(figure).stat().st_size > 0
    assert (tmp_path / "runs" / "catcher" / "progress.csv").exists()
    for measure in ("linear_r2", "neighbour_r2"):
        assert set(results[measure]) == {"ball_row", "ball_side", "paddle_col", "paddle_distance"}
        assert all(0.0 <= r2 <= 1.0 for r2 in results[measure].values())
    # the stored abstract states are the ones measured: the measure computed again from the file agrees
    abstract_states = np.array(results["abstract_states"])
    env = gym.make("CRAR/Catcher-v0")
    _, states = env.unwrapped.enumerate_states()
    ball_col, paddle_col = states[:, 1], states[:, 2]
    factors = np.stack([states[:, 0], ball_col > 0, paddle_col, np.abs(paddle_col - ball_col)], axis=1).astype(float)
    again = neighbour_r2(abstract_states, factors)
    assert abstract_states.shape == (200, 3)
    assert again == pytest.approx(
        [results["neighbour_r2"][k] for k in ("ball_row", "ball_side", "paddle_col", "paddle_distance")], abs=1e-3
    )
    assert "loss" in results["losses"] and all(set(ends) == {"first", "last"} for ends in results["losses"].values())


def test_catcher_aggregates_the_seeds_present(tmp_path, run_example):
    for seed in (0, 1):
        run_example(
            "catcher.py",
            *("--timesteps", "120", "--eval-freq", "60", "--eval-episodes", "2", "--threads", "1", "--seed", str(seed)),
            *("--output", str(tmp_path / "runs" / f"crar_seed{seed}.json"), "--tensorboard-log", str(tmp_path / "tb")),
        )
    printed = run_example("catcher.py", "--aggregate", str(tmp_path)).stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["curves"]["timesteps"] == [60, 120]
    runs = [json.loads((tmp_path / "runs" / f"crar_seed{seed}.json").read_text()) for seed in (0, 1)]
    rates = [run["catch_rate_d0"] for run in runs]
    assert summary["measures"]["catch_rate_d0"]["values"] == rates
    assert summary["measures"]["catch_rate_d0"]["mean"] == pytest.approx(sum(rates) / 2)
    assert (tmp_path / "catch_rate.png").stat().st_size > 0 and "greedy (D = 0) catch rate" in printed
    references = summary["neighbour_r2_references"]
    assert min(references["true_factors"].values()) > 0.95 and max(references["random"].values()) < 0.05
    assert "nn_r2_paddle_distance" in summary["measures"] and "the true factors, standardised" in printed
    # a run made before a factor was added: that factor's measures are left out, the others still aggregate
    older = tmp_path / "runs" / "crar_seed1.json"
    run = json.loads(older.read_text())
    for measure in ("linear_r2", "neighbour_r2"):
        del run[measure]["paddle_distance"]
    older.write_text(json.dumps(run))
    run_example("catcher.py", "--aggregate", str(tmp_path))
    measures = json.loads((tmp_path / "summary.json").read_text())["measures"]
    assert "nn_r2_paddle_col" in measures and "nn_r2_paddle_distance" not in measures and "r2_paddle_distance" not in measures


def test_key_maze_diagnostics_reads_the_saved_agents(tmp_path, run_example):
    """Untrained agents, as ``key_maze.py --save-agents`` writes them (``agents/``) or beside the results."""
    kwargs = dict(buffer_size=10, seed=0, policy_kwargs=dict(latent_channels=3))
    (tmp_path / "agents").mkdir()
    CRAR("CnnPolicy", "CRAR/KeyMaze-v0", **kwargs).save(tmp_path / "agents" / "crar_seed0.zip")
    CRAR("CnnPolicy", "CRAR/KeyMaze-v0", **kwargs).save(tmp_path / "ddqn_seed1.zip")
    run_example("key_maze_diagnostics.py", "--results-dir", str(tmp_path), "--mazes", "1", "--threads", "1")
    report = json.loads((tmp_path / "diagnostics.json").read_text())
    assert report["mazes"] == 1 and "--mazes" in report["argv"] and report["commit"]
    crar, ddqn = report["crar_seed0"], report["ddqn_seed1"]
    for measures in (crar["training_mazes"], crar["held_out_mazes"], ddqn["held_out_mazes"]):
        assert measures["states"] > 0
        assert 0.0 <= measures["good_action_rate_D0"] <= 1.0 and 0.0 <= measures["random_good_rate"] <= 1.0
    for rate in ("D1", "D3", "D6", "model_based_D3"):
        assert 0.0 <= crar["held_out_mazes"][f"good_action_rate_{rate}"] <= 1.0
    assert 0.0 <= crar["held_out_mazes"]["key_detection_rate"] <= 1.0
    assert "reward_on_key" not in ddqn["held_out_mazes"]  # no trained model: the planner is not measured
