"""
The example scripts (``python -m examples.<name>``): the shared flags and records, each script's pure functions, and
each script run end to end at a tiny size. The end-to-end runs that take more than a few seconds are marked slow
(``pytest -m slow`` runs them).
"""

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from test_aggregate import REPS, comparison, write_runs

from examples import (
    catcher,
    cli,
    exploration,
    exploration_online,
    key_maze,
    key_maze_diagnostics,
    key_maze_summary,
    records,
    simple_maze,
    transfer,
)
from sb3_crar import CRAR
from sb3_crar.exploration import NoveltyExploration
from sb3_crar.metrics import neighbour_r2

ROOT = Path(__file__).resolve().parents[1]


# -- what the scripts share --------------------------------------------------------------------------------------------
def test_common_flags_and_quick_run():
    parser = argparse.ArgumentParser()
    parser.add_argument("--gradient-steps", type=int, default=100)
    cli.add_common_arguments(parser, "results/x", threads=0, quick="a short run")
    args = parser.parse_args(["--quick"])
    cli.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert (args.gradient_steps, args.threads, args.output_dir) == (3, 0, Path("results/x_quick"))
    args = parser.parse_args(["--quick", "--output-dir", "elsewhere"])
    cli.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert args.output_dir == Path("elsewhere")
    args = parser.parse_args([])
    cli.apply_quick(args, {"gradient_steps": 3}, "results/x")
    assert (args.gradient_steps, args.output_dir) == (100, Path("results/x"))
    assert set(records.run_metadata()) == {"argv", "commit", "machine", "started"}


def test_settings_given_as_key_value(capsys):
    parser = argparse.ArgumentParser()
    assert cli.parse_settings(parser, "--novelty", ["epsilon=0.3", "along_path=True", "depth=2"]) == {
        "epsilon": 0.3,
        "along_path": True,
        "depth": 2,
    }
    assert cli.parse_settings(parser, "--novelty", []) == {}
    for item, message in (("epsilon", "KEY=VALUE expected, got 'epsilon'"), ("depth=two", "must be a Python literal")):
        with pytest.raises(SystemExit):
            cli.parse_settings(parser, "--novelty", [item])
        assert message in capsys.readouterr().err


def test_the_command_line_is_recorded_as_typed(monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(ROOT / "examples" / "catcher.py"), "--quick"])
    monkeypatch.setattr(sys.modules["__main__"], "__spec__", argparse.Namespace(name="examples.catcher"))
    assert records.command_line()[1:] == ["-m", "examples.catcher", "--quick"]
    monkeypatch.setattr(sys.modules["__main__"], "__spec__", None)  # a file run as a script
    assert records.command_line()[1:] == [str(ROOT / "examples" / "catcher.py"), "--quick"]


# -- simple maze -------------------------------------------------------------------------------------------------------
def test_true_transitions_of_the_simple_maze():
    maze = gym.make("CRAR/SimpleMaze-v0").unwrapped
    observations, states, next_index, labels = simple_maze.true_transitions(maze)
    assert len(observations) == len(states) == len(next_index) == len(labels) == 31 and next_index.shape[1] == 4
    for i, (row, col) in enumerate(states.tolist()):
        for action in range(4):
            nxt = states[next_index[i, action]]
            assert abs(nxt[0] - row) + abs(nxt[1] - col) <= 1  # one move, or none into a wall


@pytest.mark.slow
def test_simple_maze_writes_metrics_and_figures(tmp_path, run_example):
    run_example(
        "simple_maze", *("--gradient-steps", "5", "--transitions", "100", "--threads", "1", "--output-dir", str(tmp_path))
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["variants"]) == {"crar", "interpretability", "no_Ld", "autoencoder"}
    for name, row in results["variants"].items():
        assert 0.0 <= row["trustworthiness"] <= 1.0 and 0.0 <= row["transition_accuracy"] <= 1.0
        assert -1.0 <= row["direction_cosine"] <= 1.0
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert not (tmp_path / "dataset.pkl").exists()


@pytest.mark.slow
def test_simple_maze_stopped_and_resumed_computes_the_same_metrics(tmp_path, run_example):
    args = ["--gradient-steps", "4", "--transitions", "100", "--threads", "1", "--variants", "no_Ld"]
    run_example("simple_maze", *args, "--output-dir", str(tmp_path / "whole"))
    cut = [*args, "--output-dir", str(tmp_path / "cut"), "--checkpoint-every", "2", "--stop-after", "0"]
    assert "stopped at gradient step 2 of 4" in run_example("simple_maze", *cut).stdout
    assert "resuming from gradient step 2 of 4" in run_example("simple_maze", *cut).stdout
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())["variants"]["no_Ld"]
    resumed = json.loads((tmp_path / "cut" / "results.json").read_text())["variants"]["no_Ld"]
    assert [(s["from_step"], s["to_step"]) for s in resumed["segments"]] == [(0, 2), (2, 4)]
    for key in ("train_wall_seconds", "figure", "segments"):
        whole.pop(key), resumed.pop(key)
    assert resumed == whole and not (tmp_path / "cut" / "checkpoints").exists()
    with pytest.raises(AssertionError, match="one variant a run"):
        run_example("simple_maze", "--checkpoint-every", "2", "--variants", "crar", "no_Ld", "--output-dir", str(tmp_path))


def test_simple_maze_aggregates_seeds(tmp_path):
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
        folders.append(folder)
    simple_maze.aggregate_runs(folders, tmp_path / "summary", reps=REPS)
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    crar = summary["variants"]["crar"]
    assert summary["seeds"] == [0, 1, 2] and crar["seeds"] == [0, 1, 2] and summary["variants"]["no_Ld"]["seeds"] == [0, 1]
    assert abs(crar["trustworthiness"]["mean"] - 0.8) < 1e-9 and 0.7 - 1e-9 <= crar["trustworthiness"]["mean_ci"][0] < 0.8
    assert "direction_cosine" not in crar and "trustworthiness" in summary["variants"]["no_Ld"]
    assert (
        "| crar | 3 |" in (tmp_path / "summary" / "summary.md").read_text()
        and "| –" in (tmp_path / "summary" / "summary.md").read_text()
    )


def test_simple_maze_aggregates_variants_run_apart(tmp_path):
    # the long runs: one folder per variant, all seed 0; one (variant, seed) twice is refused
    folders = []
    for name in ("crar", "no_Ld", "crar"):
        folder = tmp_path / f"{name}{len(folders)}"
        folder.mkdir()
        variants = {name: {"trustworthiness": 0.9, "transition_accuracy": 0.8, "spread": 1.0}}
        run = {"seed": 0, "gradient_steps": 30, "stop_gradient_next": False, "variants": variants, "argv": ["x"]}
        (folder / "results.json").write_text(json.dumps(run))
        folders.append(folder)
    simple_maze.aggregate_runs(folders[:2], tmp_path / "summary", reps=REPS)
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    assert summary["seeds"] == [0] and list(summary["variants"]) == ["crar", "no_Ld"]
    with pytest.raises(SystemExit, match=r"\(variant, seed\) appears twice"):
        simple_maze.aggregate_runs(folders, tmp_path / "twice", reps=REPS)


# -- exploration -------------------------------------------------------------------------------------------------------
def test_exploration_reads_cells_and_summarizes_episodes():
    maze = gym.make("CRAR/SimpleMaze-v0").unwrapped
    observations, states = maze.enumerate_states()
    assert exploration.agent_cells(observations) == [tuple(state) for state in states.tolist()]
    episodes = [[(3, 1), (2, 1), (1, 1), (2, 1), (1, 1)], [(3, 1), (3, 2), (3, 2), (3, 3), (4, 3)]]
    summary = exploration.summarize(episodes, top_rows={1, 2})
    assert summary["top_cells_per_episode"] == [2, 0] and summary["reach_fraction"] == 0.5
    assert summary["first_top_step_per_episode"] == [1, None] and summary["top_cells_by_step"] == [0.0, 0.5, 1.0, 1.0, 1.0]
    assert exploration.measure_value(summary, "top_cells_20") == 1.0  # the last step of a 5-step curve
    assert exploration.measure_value(summary, "reach_fraction") == 0.5


@pytest.mark.slow
def test_exploration_runs_tiny_and_aggregates(tmp_path, run_example):
    args = ["--gradient-steps", "20", "--transitions", "200", "--explore-steps", "5", "--episodes", "2"]
    for seed in ("0", "1"):
        run_example("exploration", *args, "--seed", seed, "--threads", "1", "--output-dir", str(tmp_path))
    results = json.loads((tmp_path / "runs" / "crar_seed0.json").read_text())
    assert results["gradient_steps"] == 20 and results["dataset"]["top_cells"] == 0
    assert results["dataset"]["env_steps"] == 200 + results["dataset"]["rejected"]
    assert results["meta"]["argv"][-1] == str(tmp_path) and "--seed" in results["meta"]["argv"] and results["meta"]["commit"]
    assert set(results["policies"]) == {"novelty", "novelty_model_only", "novelty_epsilon", "random"}
    for summary in results["policies"].values():
        assert len(summary["top_cells_per_episode"]) == 2 and 0.0 <= summary["reach_fraction"] <= 1.0
        assert len(summary["top_cells_by_step"]) == 6 and summary["top_cells_by_step"][0] == 0.0
    assert (tmp_path / "abstract_states_seed0.png").stat().st_size > 0
    run_example("exploration", "--aggregate", str(tmp_path))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["policies"]["random"]["top_cells_mean"]["n"] == 2
    assert any(row["policy"] == "novelty" and row["baseline"] == "random" for row in summary["comparisons"])
    assert (tmp_path / "top_cells.png").stat().st_size > 0 and "| novelty |" in (tmp_path / "summary.md").read_text()


@pytest.mark.slow
def test_exploration_online_runs_tiny_and_compares_runs_of_two_caps(tmp_path, run_example):
    args = ["--gradient-steps", "10", "--transitions", "200", "--threads", "1", "--novelty", "random_ties=True"]
    for cap, folder in ((120, "long"), (60, "short")):
        run_example("exploration_online", *args, "--max-steps", str(cap), "--output-dir", str(tmp_path / folder))
    long, short = (json.loads((tmp_path / f / "runs" / "online_seed0.json").read_text()) for f in ("long", "short"))
    assert long["max_steps"] == 120 and short["meta"]["argv"][-1] == str(tmp_path / "short") and short["meta"]["commit"]
    assert set(long["arms"]) == set(exploration_online.ARMS)
    # every setting of the option is recorded, the defaults too
    assert long["novelty_settings"] == {
        **dataclasses.asdict(NoveltyExploration()),
        "episode_fraction": 1.0,
        "random_ties": True,
    }
    for arm in exploration_online.ARMS:
        # a run's first steps do not depend on its cap (what comparing runs of two caps relies on)
        assert long["arms"][arm]["cells_visited_by_step"][:1] == short["arms"][arm]["cells_visited_by_step"]
        assert 1 <= short["arms"][arm]["cells_visited"] <= long["arms"][arm]["cells_visited"] <= 31
        steps = long["arms"][arm]["steps_to_all_cells"]
        assert exploration_online.censor(steps, 60) == (steps if steps is not None and steps <= 60 else None)
    (tmp_path / "long" / "runs" / "online_seed1.json").write_text(json.dumps({**short, "seed": 1}))
    summary = exploration_online.aggregate_runs(tmp_path / "long", reps=REPS)
    assert summary["max_steps"] == 60 and summary["max_steps_of_runs"] == [120, 60] and summary["seeds"] == [0, 1]
    assert summary["arms"]["random"]["steps_to_all_cells_capped"]["n"] == 2
    with pytest.raises(SystemExit, match="at most the runs' smallest --max-steps"):
        exploration_online.aggregate_runs(tmp_path / "long", reps=REPS, max_steps=100)


@pytest.mark.slow
def test_exploration_stopped_and_resumed_computes_the_same_numbers(tmp_path, run_example):
    args = ["--gradient-steps", "6", "--transitions", "200", "--explore-steps", "5", "--episodes", "2", "--threads", "1"]
    run_example("exploration", *args, "--output-dir", str(tmp_path / "whole"))
    cut = [*args, "--output-dir", str(tmp_path / "cut"), "--checkpoint-every", "3", "--stop-after", "0"]
    first = run_example("exploration", *cut)
    assert "stopped at gradient step 3 of 6" in first.stdout and not (tmp_path / "cut" / "runs").exists()
    assert (tmp_path / "cut" / "checkpoints" / "crar_seed0" / "model.zip").exists()
    second = run_example("exploration", *cut)
    assert "resuming from gradient step 3 of 6" in second.stdout
    assert not (tmp_path / "cut" / "checkpoints").exists()  # removed once the results are written
    whole = json.loads((tmp_path / "whole" / "runs" / "crar_seed0.json").read_text())
    resumed = json.loads((tmp_path / "cut" / "runs" / "crar_seed0.json").read_text())
    assert [(s["from_step"], s["to_step"]) for s in resumed["meta"]["segments"]] == [(0, 3), (3, 6)]
    assert [(s["from_step"], s["to_step"]) for s in whole["meta"]["segments"]] == [(0, 6)]
    for key in ("meta", "train_wall_seconds", "figure"):
        whole.pop(key), resumed.pop(key)
    assert resumed == whole


@pytest.mark.slow
def test_exploration_refuses_a_checkpoint_of_other_settings(tmp_path, run_example):
    args = ["--transitions", "200", "--explore-steps", "2", "--episodes", "1", "--threads", "1", "--output-dir", str(tmp_path)]
    run_example("exploration", *args, "--gradient-steps", "4", "--checkpoint-every", "2", "--stop-after", "0")
    with pytest.raises(AssertionError, match="saved with other settings \\(gradient_steps\\)"):
        run_example("exploration", *args, "--gradient-steps", "5", "--checkpoint-every", "2", "--stop-after", "0")


# -- key maze ----------------------------------------------------------------------------------------------------------
def test_key_maze_policies_and_key_distances(tmp_path):
    assert key_maze.policies_of("ddqn") == [("ddqn", 0, False)]
    assert key_maze.policies_of("crar")[-1] == ("model_based_D3", 3, True)
    assert [depth for _, depth, _ in key_maze.policies_of("crar")] == [0, 1, 3, 6, 3]
    walls = np.ones((8, 8), dtype=bool)
    walls[1:7, 1:7] = False
    walls[1:6, 3] = True  # a wall from the top row down to row 5, passable at row 6
    distance = key_maze_diagnostics.key_distances(walls, [(1, 1)])
    assert distance[1, 1] == 0 and distance[1, 2] == 1 and distance[2, 2] == 2
    assert distance[1, 4] == 5 + 3 + 5  # around the wall: down to row 6, across, and up again
    assert distance[0, 0] == 10_000  # a wall is never reached
    for name in ("crar_seed0.zip", "agents/ddqn_seed1.zip", "notes.zip"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).touch()
    assert key_maze_diagnostics.saved_agents(tmp_path) == [tmp_path / "agents" / "ddqn_seed1.zip", tmp_path / "crar_seed0.zip"]


@pytest.mark.slow
def test_key_maze_writes_one_result_file_per_agent_and_seed(tmp_path, run_example):
    run_example(
        "key_maze",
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
        assert result["meta"]["argv"][1:3] == ["-m", "examples.key_maze"]  # the command as typed
        assert 0.0 <= result["diagnostics"]["held_out_mazes"]["good_action_rate_D0"] <= 1.0
    assert 0.0 <= crar["diagnostics"]["held_out_mazes"]["good_action_rate_D6"] <= 1.0
    for name in ("crar_seed0.zip", "ddqn_seed0.zip"):
        assert (tmp_path / "agents" / name).stat().st_size > 0


@pytest.mark.slow
def test_key_maze_random_walk_is_scored_and_aggregated(tmp_path, run_example):
    """``--random-walk`` scores a uniformly random policy under both protocols, and the aggregation reports it."""
    args = ("--random-walk", "--seed", "0", "1", "--final-mazes", "3", "--eval-steps", "20", "--threads", "1")
    run_example("key_maze", *args, "--output-dir", str(tmp_path))
    walk = json.loads((tmp_path / "random_walk.json").read_text())
    assert walk["seeds"] == [0, 1] and walk["final_mazes"] == 3 and "--random-walk" in walk["meta"]["argv"]
    for protocol in ("final_score", "paper_score"):
        assert len(walk[protocol]) == 2 and all(-5.0 <= value <= 3.0 for value in walk[protocol])
    # the same seed gives the same scores; the aggregation reads the file beside the runs
    run_example("key_maze", *args, "--output-dir", str(tmp_path / "again"))
    assert json.loads((tmp_path / "again" / "random_walk.json").read_text())["final_score"] == walk["final_score"]
    estimates = key_maze_summary.random_walk_estimates(tmp_path, reps=20)
    assert estimates["seeds"] == [0, 1] and estimates["final_score"]["values"] == walk["final_score"]
    assert key_maze_summary.random_walk_estimates(tmp_path / "nothing") is None


@pytest.mark.slow
def test_key_maze_diagnostics_reads_the_saved_agents(tmp_path, run_example):
    """Untrained agents, as ``key_maze.py --save-agents`` writes them (``agents/``) or beside the results."""
    kwargs = dict(buffer_size=10, seed=0, policy_kwargs=dict(latent_channels=3))
    (tmp_path / "agents").mkdir()
    CRAR("CnnPolicy", "CRAR/KeyMaze-v0", **kwargs).save(tmp_path / "agents" / "crar_seed0.zip")
    CRAR("CnnPolicy", "CRAR/KeyMaze-v0", **kwargs).save(tmp_path / "ddqn_seed1.zip")
    run_example("key_maze_diagnostics", "--results-dir", str(tmp_path), "--mazes", "1", "--threads", "1")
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


def test_key_maze_summary_with_a_missing_seed(tmp_path, capsys):
    folder = write_runs(tmp_path / "key_maze", missing=("ddqn", 3))
    (folder / "runs" / "crar_seed7.json").write_text("{ partial")  # a run being written: skipped
    key_maze_summary.main([str(folder), "--reps", str(REPS)])
    printed = capsys.readouterr()
    assert "| policy | seeds |" in printed.out and "crar_seed7.json" in printed.err
    summary = json.loads((folder / "summary.json").read_text())
    ddqn = summary["policies"]["ddqn"]
    assert ddqn["seeds"] == [0, 1, 2, 4] and ddqn["final_score"]["n"] == 4
    assert summary["policies"]["crar_D3"]["final_score"]["n"] == 5
    separated = comparison(summary, "crar_D3", "ddqn", "final_score")
    assert separated["n"] == [5, 4] and separated["separate"]
    assert not comparison(summary, "crar_D1", "crar_D0", "final_score")["separate"]
    markdown = (folder / "summary.md").read_text()
    assert "| ddqn | 4 (0, 1, 2, 4) |" in markdown and "crar_D3 vs ddqn (final score, 5 vs 4 seeds)" in markdown
    assert (folder / "scores.png").stat().st_size > 0


def test_key_maze_summary_reads_the_random_walk_of_another_folder(tmp_path):
    folder = write_runs(tmp_path / "key_maze_long", seeds=[0, 1])
    walk_file = tmp_path / "key_maze" / "random_walk.json"
    walk_file.parent.mkdir()
    walk = {"seeds": [0, 1, 2], "final_score": [-3.1, -3.2, -3.3], "paper_score": [-3.0, -3.4, -3.2]}
    walk_file.write_text(json.dumps({**walk, "meta": {"argv": ["python", "-m", "examples.key_maze", "--random-walk"]}}))
    assert key_maze_summary.aggregate(folder, reps=REPS)["random_walk"] is None  # none in the folder itself
    key_maze_summary.main([str(folder), "--reps", str(REPS), "--random-walk", str(walk_file)])
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["random_walk"]["file"] == str(walk_file) and summary["random_walk"]["seeds"] == [0, 1, 2]
    assert summary["random_walk"]["final_score"]["mean"] == pytest.approx(-3.2)
    assert "A uniformly random policy (`python -m examples.key_maze --random-walk`" in (folder / "summary.md").read_text()


# -- catcher -----------------------------------------------------------------------------------------------------------
def test_catcher_factors_losses_and_measures(tmp_path):
    factors = catcher.catcher_factors(np.array([[0, 0, 3], [5, 9, 9]]))
    np.testing.assert_array_equal(factors, [[0, 0, 3, 3], [5, 1, 9, 0]])  # ball row, side, paddle, distance
    progress = tmp_path / "progress.csv"
    progress.write_text("time/total_timesteps,train/loss,train/mf_loss,rollout/x\n1,4,1,7\n2,3,,7\n3,1,2,7\n")
    losses = catcher.read_losses(progress)
    assert sorted(losses) == ["loss", "mf_loss"] and losses["mf_loss"].tolist() == [[1.0, 1.0], [3.0, 2.0]]
    assert catcher.loss_ends(losses, window=2) == {"loss": {"first": 3.5, "last": 2.0}, "mf_loss": {"first": 1.5, "last": 1.5}}
    run = {
        "catch_rate_d0": 0.5,
        "catch_rate_d1": 0.75,
        "linear_r2": {"ball_row": 0.9},  # a run made before the other factors
        "neighbour_r2": {"ball_row": 0.8, "paddle_col": 0.1},
        "losses": {
            "loss": {"first": 2.0, "last": 1.0},
            "mf_loss": {"first": 1.0, "last": 2.0},
            "d2_loss": {"first": 0.0, "last": 0.0},
        },
    }
    assert catcher.run_measures(run) == {
        "catch_rate_d0": 0.5,
        "catch_rate_d1": 0.75,
        "r2_ball_row": 0.9,
        "nn_r2_ball_row": 0.8,
        "nn_r2_paddle_col": 0.1,
        "losses_fallen": 0.5,  # mf rose; d2 stayed at zero, which counts as fallen
        "total_loss_ratio": 0.5,
    }


@pytest.mark.slow
def test_catcher_writes_catch_rates_and_figures(tmp_path, run_example):
    output = tmp_path / "catcher.json"
    run_example(
        "catcher",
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


@pytest.mark.slow
def test_catcher_aggregates_the_seeds_present(tmp_path, run_example):
    for seed in (0, 1):
        run_example(
            "catcher",
            *("--timesteps", "120", "--eval-freq", "60", "--eval-episodes", "2", "--threads", "1", "--seed", str(seed)),
            *("--output", str(tmp_path / "runs" / f"crar_seed{seed}.json"), "--tensorboard-log", str(tmp_path / "tb")),
        )
    printed = run_example("catcher", "--aggregate", str(tmp_path)).stdout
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
    run_example("catcher", "--aggregate", str(tmp_path))
    measures = json.loads((tmp_path / "summary.json").read_text())["measures"]
    assert "nn_r2_paddle_col" in measures and "nn_r2_paddle_distance" not in measures and "r2_paddle_distance" not in measures


# -- transfer ----------------------------------------------------------------------------------------------------------
def test_transfer_run_summary():
    phase1 = [{"gradient_steps": 0, "score": 0.1}, {"gradient_steps": 10, "score": 0.6}]
    arms = {"with": [{"gradient_steps": 10, "score": 0.5}, {"gradient_steps": 20, "score": 0.7}]}
    assert transfer.rows_steps(arms["with"]) == [10, 20]
    summary = transfer.run_summary(phase1, arms)
    assert summary == pytest.approx({"before_switch": 0.6, "with_after_switch": 0.5, "with_end": 0.7, "with_mean": 0.6})


@pytest.mark.slow
def test_transfer_example_smoke(tmp_path, run_example):
    args = ["--env", "CRAR/Catcher-v0", "--transitions", "300", "--gradient-steps", "20", "--after-steps", "10"]
    args += ["--eval-freq", "10", "--eval-episodes", "2", "--fit-epochs", "3", "--threads", "1", "--output-dir", str(tmp_path)]
    run_example("transfer", *args, timeout=120)
    run_file = tmp_path / "runs" / "transfer_seed0.json"
    results = json.loads(run_file.read_text())
    keys = {
        "experiment",
        "command",
        "argv",
        "env",
        "seed",
        "transitions",
        "gradient_steps",
        "after_steps",
        "commit",
        "machine",
    }
    assert keys | {"fit", "phase1", "arms", "summary"} <= set(results)
    assert results["env"] == "CRAR/Catcher-v0" and results["experiment"] == "transfer" and results["seed"] == 0
    assert {"train_mse_before", "train_mse_after", "val_mse_before", "val_mse_after"} <= set(results["fit"])
    assert [row["gradient_steps"] for row in results["phase1"]] == [0, 10, 20]
    for arm in ("without", "with"):
        rows = results["arms"][arm]
        assert [row["gradient_steps"] for row in rows] == [20, 30]
        assert all(0.0 <= row["score"] <= 1.0 for row in rows)
        assert results["summary"][f"{arm}_after_switch"] == rows[0]["score"]
        assert results["summary"][f"{arm}_end"] == rows[-1]["score"]
        assert results["summary"][f"{arm}_mean"] == pytest.approx(np.mean([row["score"] for row in rows]))
    assert results["summary"]["before_switch"] == results["phase1"][-1]["score"]
    assert (tmp_path / "scores_seed0.png").stat().st_size > 0

    # the aggregation over seeds reads the run files: a second seed, its scores set by hand
    second = dict(results, seed=1)
    second["arms"] = {
        arm: [dict(row, score=value) for row in results["arms"][arm]] for arm, value in (("without", 0.2), ("with", 0.9))
    }
    second["summary"] = dict(results["summary"], with_after_switch=0.9, with_end=0.9, with_mean=0.9)
    second["summary"].update(without_after_switch=0.2, without_end=0.2, without_mean=0.2)
    (tmp_path / "runs" / "transfer_seed1.json").write_text(json.dumps(second))
    completed = run_example("transfer", "--aggregate", str(tmp_path), timeout=120)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["env"] == "CRAR/Catcher-v0"
    with_end = summary["arms"]["with"]["end"]
    assert with_end["values"] == [results["summary"]["with_end"], 0.9]
    assert with_end["mean"] == pytest.approx(np.mean(with_end["values"]))
    assert with_end["mean_ci"][0] <= with_end["mean"] <= with_end["mean_ci"][1]
    assert {row["measure"] for row in summary["comparisons"]} == {"after_switch", "end", "mean"}
    assert summary["curves"]["with"]["gradient_steps"] == [20, 30] and len(summary["curves"]["with"]["ci"]) == 2
    assert "| with |" in completed.stdout and (tmp_path / "scores.png").stat().st_size > 0


# -- minigrid ----------------------------------------------------------------------------------------------------------
#: A MiniGrid run of a few hundred steps: Empty-5x5, seed 0, learning from step 100.
TINY_MINIGRID = ("--env", "MiniGrid-Empty-5x5-v0", "--seed", "0", "--timesteps", "200", "--learning-starts", "100")


@pytest.mark.slow
def test_minigrid_writes_one_file_per_algo_env_and_seed(tmp_path, run_example):
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    args = [*TINY_MINIGRID]
    args += ["--buffer-size", "200", "--eval-freq", "100", "--eval-episodes", "1", "--final-episodes", "2"]
    args += ["--latent-dim", "5", "--encoder-net-arch", "16"]
    run_example("minigrid", "--threads", "1", *args, "--algo", "crar", "crar_novelty", "dqn", "--output-dir", str(tmp_path))
    folder = tmp_path / "runs" / "MiniGrid-Empty-5x5-v0"
    novelty = json.loads((folder / "crar_novelty_seed0.json").read_text())
    # every setting of the option is recorded, the defaults too
    from examples.minigrid import NOVELTY

    assert novelty["settings"]["novelty"] == {**dataclasses.asdict(NoveltyExploration()), **NOVELTY}
    assert set(novelty["final_epsilon"]) == {"epsilon", "crar_novelty"} and novelty["final_epsilon"]["epsilon"] == 0.05
    (folder / "crar_novelty_seed0.json").unlink()  # the aggregation below compares CRAR with DQN
    for algo in ("crar", "dqn"):
        result = json.loads((folder / f"{algo}_seed0.json").read_text())
        assert 0.0 <= result["final_epsilon"][algo] <= 1.0
        assert result["experiment"] == "minigrid" and result["kind"] == algo and result["seed"] == 0
        assert {"argv", "commit", "machine"} <= set(result["meta"]) and "--timesteps" in result["meta"]["argv"]
        assert set(result["final"]) == {algo} and 0.0 <= result["final"][algo] <= 1.0
        assert [row["timesteps"] for row in result["history"]] == [100, 200]
        assert result["history"][-1]["gradient_steps"] > 0
        assert 0 <= result["training"]["episodes_reaching_goal"] <= result["training"]["episodes"]
        assert result["settings"]["observation_shape"] == [3, 40, 40] and result["settings"]["gamma"] == 0.9
        assert result["settings"]["dqn_target_update_interval"] == 1000  # 250 gradient steps at train_freq 4
        # --latent-dim and --encoder-net-arch over the zoo's 8 features and the appendix's dense layers
        assert (
            "'latent_dim': 5" in result["settings"]["policy_kwargs"]
            and "'net_arch': [16]" in result["settings"]["policy_kwargs"]
        )
    # --aggregate reads them: one interval per algorithm, CRAR against DQN, the curves and the figure
    pytest.importorskip("rliable")
    second = dict(result, seed=1, final={"dqn": 0.5})  # a second DQN seed, its scores set by hand
    second["history"] = [dict(row, dqn=0.5) for row in result["history"]]
    (folder / "dqn_seed1.json").write_text(json.dumps(second))
    completed = run_example("minigrid", "--aggregate", str(folder), "--output-dir", str(tmp_path / "summary"))
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    assert set(summary["algos"]) == {"crar", "dqn"} and summary["env_id"] == "MiniGrid-Empty-5x5-v0"
    assert summary["algos"]["crar"]["final_return"]["n"] == 1 and summary["algos"]["dqn"]["seeds"] == [0, 1]
    dqn = summary["algos"]["dqn"]["final_return"]
    assert dqn["values"] == [result["final"]["dqn"], 0.5] and dqn["mean_ci"][0] <= dqn["mean"] <= dqn["mean_ci"][1]
    assert summary["algos"]["dqn"]["curve"]["timesteps"] == [100, 200]
    training = result["training"]
    assert summary["algos"]["dqn"]["training_goal"][0] == f"{training['episodes_reaching_goal']}/{training['episodes']}"
    share = summary["algos"]["dqn"]["training_goal_share"]
    assert share["values"] == [training["episodes_reaching_goal"] / training["episodes"]] * 2 and share["n"] == 2
    (comparison,) = summary["comparisons"]
    assert comparison["baseline"] == "dqn" and not comparison["separate"] and "not testable" in comparison["sentence"]
    assert "| dqn | 2 (0, 1) |" in completed.stdout and (tmp_path / "summary" / "returns.png").stat().st_size > 0
    assert summary["algos"]["crar"]["final_return_epsilon"]["values"] == [
        json.loads((folder / "crar_seed0.json").read_text())["final_epsilon"]["crar"]
    ]


@pytest.mark.slow
def test_minigrid_runs_the_zoos_ppo_as_a_yardstick(tmp_path, run_example):
    """``--algo ppo_zoo``: the installed rl_zoo3's own PPO entry (flat observations, 8 environments, VecNormalize)."""
    pytest.importorskip("minigrid")
    pytest.importorskip("rl_zoo3")
    args = ["--env", "MiniGrid-DoorKey-5x5-v0", "--algo", "ppo_zoo", "--seed", "0", "--timesteps", "1024"]
    args += ["--eval-freq", "500", "--eval-episodes", "1", "--final-episodes", "1"]
    run_example("minigrid", "--threads", "1", *args, "--output-dir", str(tmp_path))
    result = json.loads((tmp_path / "runs" / "MiniGrid-DoorKey-5x5-v0" / "ppo_zoo_seed0.json").read_text())
    settings = result["settings"]
    assert result["kind"] == "ppo_zoo" and 0.0 <= result["final"]["ppo_zoo"] <= 1.0
    assert settings["env_wrapper"] == "minigrid.wrappers.FlatObsWrapper" and settings["n_envs"] == 8
    assert settings["normalize"] is True and settings["policy"] == "MlpPolicy" and settings["n_timesteps"] == 1024
    # 8 environments add 8 steps at once: one evaluation at the first step past each multiple of --eval-freq
    assert [row["timesteps"] for row in result["history"]] == [504, 1000]
    assert 0 <= result["training"]["episodes_reaching_goal"] <= result["training"]["episodes"]


def test_minigrid_zoo_ppo_refuses_the_flags_it_does_not_take(tmp_path):
    pytest.importorskip("minigrid")
    args = ["--env", "MiniGrid-DoorKey-5x5-v0", "--algo", "ppo_zoo", "--tile-size", "4", "--timesteps", "8"]
    completed = subprocess.run(  # a temporary --output-dir: were the refusal lost, no committed run file is overwritten
        [sys.executable, "-m", "examples.minigrid", *args, "--output-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 2 and "--tile-size: not a setting of --algo ppo_zoo" in completed.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["--latent-dim", "0"], "--latent-dim: features of the abstract state, an integer >= 1, got 0"),
        (["--latent-dim", "4", "--algo", "crar", "dqn_sb3"], "--latent-dim: a setting of crar, crar_novelty and dqn only"),
        (["--encoder-net-arch", "64", "0"], "--encoder-net-arch: hidden layer sizes, integers >= 1, got [64, 0]"),
        (
            ["--encoder-net-arch", "64", "--algo", "ppo_zoo"],
            "--encoder-net-arch: a setting of crar, crar_novelty and dqn only",
        ),
        (["--encoder-activation", "relu", "--algo", "dqn_sb3"], "--encoder-activation: a setting of crar, crar_novelty"),
        (["--encoder-activation", "gelu"], "--encoder-activation: invalid choice: 'gelu'"),
        (["--input-range", "1", "0"], "--input-range: LOW HIGH, finite numbers with LOW < HIGH, got [1.0, 0.0]"),
        (["--input-range", "0", "1", "--algo", "ppo_zoo"], "--input-range: a setting of crar, crar_novelty and dqn only"),
        (["--dqn-q-head", "linear", "--algo", "crar", "dqn"], "--dqn-q-head: a setting of dqn only, not of crar"),
        (["--dqn-optimizer", "sb3", "--algo", "dqn", "dqn_sb3"], "--dqn-optimizer: a setting of dqn only, not of dqn_sb3"),
        (["--success-fraction", "1.5"], "--success-fraction: a share of the batch, in [0, 1], got 1.5"),
        (["--success-fraction", "nan"], "--success-fraction: a share of the batch, in [0, 1], got nan"),
        (["--success-fraction", "0.25", "--algo", "ppo_zoo"], "--success-fraction: a setting of the replay buffers of crar"),
        (["--final-depths", "0", "-1"], "--final-depths: planning depths, integers >= 0, got [0, -1]"),
        (
            ["--final-depths", "0", "--algo", "crar", "dqn"],
            "--final-depths: a setting of crar and crar_novelty only, not of dqn",
        ),
    ],
)
def test_minigrid_refuses_an_encoder_it_cannot_build(tmp_path, monkeypatch, capsys, args, message):
    """The example's own main() in the test's process (a subprocess per case spent seconds importing); the refusal
    of a command line is shown end to end, in a subprocess, by the test above."""
    pytest.importorskip("minigrid")
    from examples import minigrid

    def not_reached(*args, **kwargs):
        raise AssertionError("the command line was not refused before the run")

    # were the refusal lost, nothing trains in this process nor changes its torch threads
    monkeypatch.setattr(minigrid, "set_threads", not_reached)
    monkeypatch.setattr(minigrid, "run", not_reached)
    monkeypatch.setattr(sys, "argv", ["minigrid.py", *args, "--timesteps", "8", "--output-dir", str(tmp_path)])
    with pytest.raises(SystemExit) as exited:
        minigrid.main()
    assert exited.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.slow
def test_minigrid_dqn_variants_are_recorded(tmp_path, run_example):
    """DQN on the shared encoder with SB3's DQN's choices (linear Q head, Adam clipped at 10, ReLU, images in [0, 1]):
    the run trains and its record says which."""
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    args = [*TINY_MINIGRID]
    args += ["--buffer-size", "200", "--eval-freq", "0", "--final-episodes", "2", "--algo", "dqn"]
    args += ["--dqn-q-head", "linear", "--dqn-optimizer", "sb3", "--encoder-activation", "relu", "--input-range", "0", "1"]
    run_example("minigrid", "--threads", "1", *args, "--output-dir", str(tmp_path))
    settings = json.loads((tmp_path / "runs" / "MiniGrid-Empty-5x5-v0" / "dqn_seed0.json").read_text())["settings"]
    assert settings["dqn_q_head"] == "linear" and settings["dqn_optimizer"] == "sb3"
    assert "'activation_fn': <class 'torch.nn.modules.activation.ReLU'>" in settings["policy_kwargs"]
    assert "'input_range': (0.0, 1.0)" in settings["policy_kwargs"]


@pytest.mark.slow
def test_minigrid_records_the_success_buffer_and_the_final_score_at_other_depths(tmp_path, run_example):
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    args = [*TINY_MINIGRID]
    args += ["--buffer-size", "200", "--eval-freq", "0", "--final-episodes", "2", "--algo", "crar"]
    args += ["--success-fraction", "0.5", "--final-depths", "0", "2"]
    completed = run_example("minigrid", "--threads", "1", *args, "--output-dir", str(tmp_path))
    run = json.loads((tmp_path / "runs" / "MiniGrid-Empty-5x5-v0" / "crar_seed0.json").read_text())
    assert run["settings"]["success_fraction"] == 0.5 and run["settings"]["planning_depth"] == 1
    assert set(run["final_by_depth"]) == {"0", "2"} and all(0 <= v <= 1 for v in run["final_by_depth"].values())
    assert "planning depth 0:" in completed.stdout
