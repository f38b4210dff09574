"""
Beyond the paper: its exploration setting (``examples.exploration``) continued online, with
``CRAR(exploration="novelty")`` against epsilon-greedy actions and a random walk.

1. Data: as ``examples.exploration``: 5000 random transitions from the doorway of the simple maze, none into the
   top part (grid rows ``--top-rows``, 10 of the 31 free cells).
2. Offline training on that data, ``--gradient-steps`` gradient steps with the simple maze's settings
   (``sb3_crar.paper.EXPLORATION``).
3. Online, one arm at a time from that agent and its buffer (the same start for every arm): episodes from the
   doorway (500 steps at most), one gradient step per environment step, until every free cell of the maze has been
   visited online or after ``--max-steps`` steps:

   - ``novelty``: ``exploration="novelty"`` with every episode exploring (``episode_fraction=1``; the maze has no
     reward, so there is nothing to exploit) and the default settings otherwise (depth 3, 1000 known states of the
     buffer, a refresh every 1000 steps, 0.1 random actions), changed by ``--novelty KEY=VALUE``;
   - ``epsilon``: the agent's greedy actions with a uniformly random one with probability ``--epsilon``;
   - ``random``: uniformly random actions (epsilon 1), the agent learning as in the other arms.

   For each: the environment steps until every top-part cell and until every cell has been visited (None: not
   within ``--max-steps``), and the distinct cells visited by each step.

One result file per seed, ``<output-dir>/runs/online_seed<k>.json``; ``--aggregate`` writes ``summary.json`` and
``summary.md`` (per arm, the steps to visit every cell: mean over seeds with a 95 % stratified-bootstrap interval,
rliable, with runs that never did counted at the cap; runs of different ``--max-steps`` are compared at the
smallest, see :func:`aggregate_runs`)::

    python -m examples.exploration_online --seed 0 --threads 1
    python -m examples.exploration_online --quick                  # 500 gradient steps, 600 online steps at most
    python -m examples.exploration_online --aggregate results/exploration_online
"""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

from crar_envs import SimpleMazeEnv
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from examples.agents import make_model
from examples.cli import add_common_arguments, parse_settings, start_run
from examples.exploration import collect_restricted
from examples.records import experiment_runs, run_metadata, write_json, write_summary
from examples.stats import interval_estimates, interval_text
from sb3_crar import CRAR
from sb3_crar.exploration import NoveltyExploration
from sb3_crar.paper import EXPLORATION

OUTPUT_DIR = "results/exploration_online"
QUICK = dict(gradient_steps=500, max_steps=600)
#: The online arms, in the order of the tables.
ARMS = ("novelty", "epsilon", "random")
#: Distinct cells visited, recorded every this many online steps.
CURVE_EVERY = 50


class Coverage(BaseCallback):
    """
    The cells visited online (``info["agent_pos"]`` after each step, and the start of each episode); stops the run
    once every free cell has been visited.

    :param cells: every free cell of the maze
    :param top_rows: the grid rows of the top part
    """

    def __init__(self, cells: set[tuple[int, int]], top_rows: set[int]):
        super().__init__()
        self.cells, self.top = cells, {cell for cell in cells if cell[0] in top_rows}
        self.visited: set[tuple[int, int]] = {SimpleMazeEnv.DOORWAY}
        self.steps = 0
        self.all_top_at: int | None = None
        self.all_at: int | None = None
        self.curve: list[int] = []

    def _on_step(self) -> bool:
        self.steps += 1
        self.visited.update(tuple(info["agent_pos"]) for info in self.locals["infos"])  # type: ignore[misc]
        if self.all_top_at is None and self.top <= self.visited:
            self.all_top_at = self.steps
        if self.steps % CURVE_EVERY == 0:
            self.curve.append(len(self.visited))
        if self.cells <= self.visited:
            self.all_at = self.steps
            return False
        return True


def novelty_settings(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: the command-line settings
    :return: the ``exploration_kwargs`` of the ``novelty`` arm: every episode exploring, changed by ``--novelty``;
        every setting of the option, the defaults included, so that a record does not depend on them
    """
    return dataclasses.asdict(NoveltyExploration.from_kwargs({"episode_fraction": 1.0, **args.novelty}))


def run_arm(arm: str, pretrained: Path, buffer: Path, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """
    One arm of the online phase, from the pretrained agent and its buffer.

    :param arm: one of :data:`ARMS`
    :param pretrained: the saved agent
    :param buffer: its saved replay buffer
    :param seed: the run's seed
    :param args: the command-line settings
    :return: the arm's result
    """
    epsilon = {"novelty": args.epsilon, "epsilon": args.epsilon, "random": 1.0}[arm]
    novelty: dict[str, Any] = (
        {"exploration": "novelty", "exploration_kwargs": novelty_settings(args)} if arm == "novelty" else {}
    )
    env = make_vec_env(SimpleMazeEnv, n_envs=1, seed=seed)
    model = CRAR.load(
        pretrained,
        env=env,
        learning_starts=0,
        exploration_initial_eps=epsilon,
        exploration_final_eps=epsilon,
        **novelty,
    )
    model.load_replay_buffer(buffer)
    model.set_random_seed(seed)
    maze = SimpleMazeEnv()
    coverage = Coverage({tuple(cell) for cell in maze.free_cells}, set(args.top_rows))  # type: ignore[misc]
    start = time.perf_counter()
    model.learn(args.max_steps, callback=coverage)
    return {
        "epsilon": epsilon,
        "steps_to_all_top_cells": coverage.all_top_at,
        "steps_to_all_cells": coverage.all_at,
        "cells_visited": len(coverage.visited),
        "cells": len(coverage.cells),
        "curve_every": CURVE_EVERY,
        "cells_visited_by_step": coverage.curve,
        "wall_seconds": round(time.perf_counter() - start, 1),
    }


def censor(steps: int | None, cap: int) -> int | None:
    """
    :param steps: the environment steps a run took (None: not within its own ``--max-steps``)
    :param cap: the common cap, at most the run's ``--max-steps``
    :return: ``steps`` if within ``cap``, else None
    """
    return steps if steps is not None and steps <= cap else None


def aggregate_runs(folder: Path, reps: int = 2000, seed: int = 0, max_steps: int | None = None) -> dict[str, Any]:
    """
    Runs of different ``--max-steps`` are compared at the smallest: a run with a larger cap counts as not having
    visited every cell if it took more steps than that. This is what a run with the smaller cap would have given:
    the arms' exploration rates and learning rate are constant, and the other setting the cap changes, the replay
    buffer's size (``--transitions`` plus the cap), only adds room the smaller run never fills, so a run's first
    steps do not depend on its cap.

    :param folder: the experiment's folder (its ``runs/``)
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :param max_steps: the common cap (None: the smallest ``--max-steps`` of the runs; no larger than it)
    :return: the summary (also written to ``folder``)
    """
    runs = experiment_runs(folder, "exploration_online")
    smallest = min(run["max_steps"] for run in runs)
    cap = smallest if max_steps is None else max_steps
    if not 0 < cap <= smallest:
        raise SystemExit(f"max_steps: at most the runs' smallest --max-steps ({smallest}), got {cap}")
    summary: dict[str, Any] = {
        "max_steps": cap,
        "max_steps_of_runs": [run["max_steps"] for run in runs],
        "gradient_steps": sorted({run["gradient_steps"] for run in runs}),
        "seeds": [run["seed"] for run in runs],
        "runs": [{"file": run["file"], "argv": run["meta"]["argv"], "commit": run["meta"]["commit"]} for run in runs],
        "arms": {},
    }
    for arm in (arm for arm in ARMS if all(arm in run["arms"] for run in runs)):
        steps = [censor(run["arms"][arm]["steps_to_all_cells"], cap) for run in runs]
        top = [censor(run["arms"][arm]["steps_to_all_top_cells"], cap) for run in runs]
        summary["arms"][arm] = {
            "steps_to_all_cells": steps,
            "steps_to_all_top_cells": top,
            "all_cells_within_max_steps": sum(s is not None for s in steps),
            "steps_to_all_cells_capped": interval_estimates([cap if s is None else s for s in steps], reps, seed),
        }
    lines = [
        f"Online exploration of the simple maze after offline training on data without its top part: environment "
        f"steps until every free cell has been visited (at most {cap}), over {len(runs)} seeds; mean and IQM with 95 % "
        "stratified-bootstrap intervals, a run that did not visit every cell counted at the cap.",
        "",
        "| arm | every cell visited | steps: mean | IQM | per seed | steps to every top-part cell, per seed |",
        "|---|---|---|---|---|---|",
    ]
    for arm, entry in summary["arms"].items():
        est = entry["steps_to_all_cells_capped"]
        shown = ", ".join("-" if s is None else str(s) for s in entry["steps_to_all_cells"])
        shown_top = ", ".join("-" if s is None else str(s) for s in entry["steps_to_all_top_cells"])
        lines.append(
            f"| {arm} | {entry['all_cells_within_max_steps']} of {len(runs)} | {interval_text(est, 'mean', 0)} | "
            f"{interval_text(est, 'iqm', 0)} | {shown} | {shown_top} |"
        )
    summary["markdown"] = "\n".join(lines) + "\n"
    write_summary(folder, summary, summary["markdown"])
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aggregate", type=Path, default=None, help="only aggregate the run files in this folder")
    parser.add_argument("--gradient-steps", type=int, default=5000, help="offline gradient steps before going online")
    parser.add_argument("--transitions", type=int, default=EXPLORATION.run["transitions"])
    parser.add_argument("--max-steps", type=int, default=20_000, help="online environment steps at most, per arm")
    parser.add_argument("--epsilon", type=float, default=0.1, help="random-action probability of the epsilon arm")
    parser.add_argument("--top-rows", type=int, nargs="+", default=[1, 2], help="grid rows of the unexplored top part")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    parser.add_argument(
        "--novelty",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="the novelty arm's exploration_kwargs changed from episode_fraction=1 and the defaults (e.g. epsilon=0.3)",
    )
    add_common_arguments(parser, OUTPUT_DIR, threads=0, quick=f"{QUICK}")
    args = parser.parse_args()
    args.novelty = parse_settings(parser, "--novelty", args.novelty)
    if args.aggregate is not None:
        print(aggregate_runs(args.aggregate)["markdown"])
        return
    out = start_run(args, QUICK, OUTPUT_DIR)
    meta = run_metadata()
    run_start = time.perf_counter()

    # 1-2. the data without the top part, and offline training on it
    model = make_model(EXPLORATION, args.seed, args.transitions + args.max_steps)
    counts = collect_restricted(model, args.transitions, set(args.top_rows))
    start = time.perf_counter()
    model.learn_offline(args.gradient_steps)
    offline_seconds = time.perf_counter() - start
    arms: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "pretrained")
        model.save_replay_buffer(Path(tmp) / "buffer")
        for arm in args.arms:
            arms[arm] = run_arm(arm, Path(tmp) / "pretrained.zip", Path(tmp) / "buffer.pkl", args.seed, args)
            print(arm, {k: v for k, v in arms[arm].items() if k != "cells_visited_by_step"}, flush=True)
    meta["wall_seconds"] = round(time.perf_counter() - run_start, 1)
    result = {
        "experiment": "exploration_online",
        "kind": "online",
        "seed": args.seed,
        "meta": meta,
        "transitions": args.transitions,
        "data_steps": counts,
        "gradient_steps": args.gradient_steps,
        "offline_seconds": round(offline_seconds, 1),
        "max_steps": args.max_steps,
        "top_rows": sorted(args.top_rows),
        "novelty_settings": novelty_settings(args),
        "arms": arms,
    }
    write_json(out / "runs" / f"online_seed{args.seed}.json", result)


if __name__ == "__main__":
    main()
