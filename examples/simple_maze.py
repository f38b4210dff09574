"""
The paper's simple-maze experiment: 5000 random transitions, no reward, a 2-D abstract state.

Collects 10 episodes of 500 random steps starting at the doorway, then trains offline (no environment step) for
each variant and measures how well the 2-D abstract states keep the maze's layout:

- ``crar``: every loss (the reward, discount and Q losses are trivial here: r = 0 everywhere);
- ``interpretability``: plus L_interpr with v(a0) = [1, 0] (action 0 moves the first feature up), α_interpr = α/2;
- ``no_Ld``: without the representation loss L_d (L_d1, L'_d1, L_d2 weights 0): the paper reports a collapse;
- ``autoencoder``: without L_d but with an auto-encoder (reconstruction) loss in its place (a decoder from the
  abstract state back to the image): the paper's appendix reports that this does not keep the states apart either.

For each variant: trustworthiness of the abstract states against the true grid coordinates, the accuracy of the
predicted transitions (nearest encoded state = the true next state), the spread (collapse measure), the direction
cosine (how well the up action's predicted changes follow L_interpr's v(up) = [1, 0], Fig. 4b), and a figure.
Results in ``results/simple_maze[_quick]/``.

    python -m examples.simple_maze            # 100k gradient steps per variant, the paper's length
    python -m examples.simple_maze --quick    # 3000 gradient steps per variant
    python -m examples.simple_maze --variants no_Ld --checkpoint-every 5000 --stop-after 100   # stop, then resume

A run of one variant can be cut into segments (:mod:`examples.checkpoints`): with ``--checkpoint-every N`` and
``--stop-after MINUTES`` it stops at the first checkpoint after that much training, and the same command run again
resumes there, computing the same numbers as an uninterrupted run.

``--aggregate`` reads the ``results.json`` of several runs (one folder per seed, or per variant) and writes, per
variant and measure, the mean and IQM over seeds with their 95 % stratified-bootstrap intervals (rliable,
:mod:`examples.stats`) to ``<output-dir>/summary.json`` and ``summary.md``::

    python -m examples.simple_maze --aggregate results/simple_maze_quick results/simple_maze_quick_seed1 \
        results/simple_maze_quick_seed2 --output-dir results/simple_maze_quick_summary
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from crar_envs import SimpleMazeEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from examples.agents import make_model
from examples.checkpoints import (
    add_checkpoint_arguments,
    check_checkpoint_arguments,
    remove_checkpoint,
    train_offline,
    whole_run,
)
from examples.cli import add_common_arguments, start_run
from examples.records import run_metadata, write_json, write_summary
from examples.stats import interval_estimates, measured_by_all
from sb3_crar import CRAR
from sb3_crar.metrics import (
    direction_cosine,
    encode_observations,
    predicted_next_states,
    spread,
    transition_accuracy,
    trustworthiness,
)
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import SIMPLE_MAZE
from sb3_crar.plotting import save_abstract_state_figure

NO_LD = {"random_pairs": 0.0, "successive_pairs": 0.0, "ball": 0.0}
#: L_interpr's action and direction (Fig. 4b): action 0 (up) moves the first feature of the abstract state up.
INTERPRETABLE_ACTION, INTERPRETABLE_DIRECTION = 0, [1.0, 0.0]
VARIANTS: dict[str, dict] = {
    "crar": {},
    "interpretability": {
        "interpretability_directions": {INTERPRETABLE_ACTION: INTERPRETABLE_DIRECTION},
        "loss_weights": {"interpretability": 0.5},
    },
    "no_Ld": {"loss_weights": NO_LD},
    "autoencoder": {"loss_weights": {**NO_LD, "reconstruction": 1.0}},
}
#: The ``--quick`` run.
QUICK = dict(gradient_steps=3000)
OUTPUT_DIR = "results/simple_maze"


def true_transitions(maze: SimpleMazeEnv) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """
    Every reachable state of the simple maze and, for each action, the index of its true next state.

    The maze is left in the last state tried: reset it before playing.

    :param maze: the unwrapped maze
    :return: observations ``(N, 1, 48, 48)``, true coordinates ``(N, 2)``, next-state indices ``(N, n_actions)``,
        region labels
    """
    observations, states = maze.enumerate_states()
    index = {tuple(s): i for i, s in enumerate(states.tolist())}
    n_actions = int(maze.action_space.n)
    next_index = np.zeros((len(states), n_actions), dtype=int)
    for i, state in enumerate(states.tolist()):
        for action in range(n_actions):
            maze.set_state(tuple(state))
            _, _, _, _, info = maze.step(action)
            next_index[i, action] = index[tuple(info["agent_pos"])]
    labels = [maze.region(r, c) for r, c in states.tolist()]
    return observations, states, next_index, labels


def evaluate(model: CRAR, observations: np.ndarray, states: np.ndarray, next_index: np.ndarray) -> dict[str, float]:
    """
    How well the abstract states keep the maze's layout.

    :param model: the trained agent
    :param observations: every reachable state's observation
    :param states: their true coordinates
    :param next_index: the index of each state's true next state, per action (see :func:`true_transitions`)
    :return: trustworthiness, transition accuracy, spread, and the direction cosine: the mean cosine between the
        predicted change τ(x, up) and L_interpr's v(up) = [1, 0] over the states that the up action really moves
        (for every variant: without L_interpr it shows where the up action happens to point)
    """
    x = encode_observations(model.policy, observations)
    n_actions = next_index.shape[1]
    predicted = np.stack([predicted_next_states(model.policy, observations, a) for a in range(n_actions)])
    moves = next_index[:, INTERPRETABLE_ACTION] != np.arange(len(x))
    changes = predicted[INTERPRETABLE_ACTION][moves] - x[moves]
    return {
        "trustworthiness": trustworthiness(x, states),
        "transition_accuracy": transition_accuracy(predicted.reshape(-1, x.shape[1]), x, next_index.T.reshape(-1)),
        "spread": spread(x),
        "direction_cosine": direction_cosine(changes, INTERPRETABLE_DIRECTION),
    }


MEASURES = ("trustworthiness", "transition_accuracy", "spread", "direction_cosine")


def aggregate_runs(folders: list[Path], output_dir: Path, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Statistics over seeds of several simple-maze runs: per variant and measure, the mean and IQM with their 95 %
    stratified-bootstrap intervals (rliable). Runs of one length only; a variant uses the runs that have it, so runs
    of one seed with different variants (one folder each, as the long runs are) make one table.

    :param folders: one folder per run, each with a ``results.json``
    :param output_dir: where ``summary.json`` and ``summary.md`` go
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the summary
    """
    runs = [json.loads((folder / "results.json").read_text()) for folder in folders]
    lengths = {(run["gradient_steps"], run.get("stop_gradient_next", False)) for run in runs}
    if len(lengths) != 1:
        raise SystemExit(f"--aggregate: the runs differ in (gradient_steps, stop_gradient_next): {sorted(lengths)}")
    pairs = [(name, int(run["seed"])) for run in runs for name in run["variants"]]
    if len(set(pairs)) != len(pairs):
        raise SystemExit(f"--aggregate: a (variant, seed) appears twice: {sorted(pairs)}")
    seeds = sorted({int(run["seed"]) for run in runs})
    summary: dict[str, Any] = {
        "seeds": seeds,
        "gradient_steps": runs[0]["gradient_steps"],
        "runs": [
            {"folder": str(f), "argv": run.get("argv"), "commit": run.get("commit")}
            for f, run in zip(folders, runs, strict=True)
        ],
        "variants": {},
    }
    for name in VARIANTS:
        present = [run for run in runs if name in run["variants"]]
        if present:
            measured = measured_by_all(list(MEASURES), [run["variants"][name] for run in present])
            summary["variants"][name] = {
                "seeds": [int(run["seed"]) for run in present],
                **{m: interval_estimates([run["variants"][name][m] for run in present], reps, seed) for m in measured},
            }
    lines = [
        f"Simple maze, seeds {seeds}, {summary['gradient_steps']} gradient steps per variant: mean [95 % CI] and IQM "
        "over seeds (rliable, stratified bootstrap).",
        "",
        "| variant | seeds | " + " | ".join(MEASURES) + " |",
        "|---|---|" + "---|" * len(MEASURES),
    ]
    for name, entry in summary["variants"].items():
        cells = []
        for m in MEASURES:
            if m not in entry:
                cells.append("–")
                continue
            e = entry[m]
            digits = 4 if m == "spread" else 3
            low, high = e["mean_ci"]
            cells.append(f"{e['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}] (IQM {e['iqm']:.{digits}f})")
        lines.append(f"| {name} | {len(entry['seeds'])} | " + " | ".join(cells) + " |")
    summary["markdown"] = "\n".join(lines) + "\n"
    write_summary(output_dir, summary, summary["markdown"])
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aggregate", type=Path, nargs="+", default=None, help="only aggregate these runs' folders")
    parser.add_argument("--gradient-steps", type=int, default=SIMPLE_MAZE.run["gradient_steps"])
    parser.add_argument("--transitions", type=int, default=SIMPLE_MAZE.run["transitions"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument(
        "--stop-gradient-next", action="store_true", help="e(s') without gradient in L_tau and L'_d1 (beyond the paper)"
    )
    add_common_arguments(parser, OUTPUT_DIR, threads=0, quick=f"{QUICK['gradient_steps']} gradient steps per variant")
    add_checkpoint_arguments(parser)
    args = parser.parse_args()
    check_checkpoint_arguments(parser, args)
    if args.checkpoint_every and len(args.variants) > 1:
        parser.error(f"--checkpoint-every: one variant a run (--variants NAME), got {args.variants}")
    if args.aggregate is not None:
        if args.output_dir == Path(OUTPUT_DIR):
            parser.error("--aggregate needs --output-dir (where the summary goes)")
        print(aggregate_runs(args.aggregate, args.output_dir)["markdown"])
        return
    out = start_run(args, QUICK, OUTPUT_DIR)

    meta = run_metadata()
    run_start = time.perf_counter()
    results: dict[str, Any] = {
        **meta,
        "seed": args.seed,
        "stop_gradient_next": args.stop_gradient_next,
        "transitions": args.transitions,
        "gradient_steps": args.gradient_steps,
        "variants": {},
    }
    dataset = out / "dataset.pkl"
    for name in args.variants:
        extra = VARIANTS[name]
        model = make_model(SIMPLE_MAZE, args.seed, args.transitions, stop_gradient_next=args.stop_gradient_next, **extra)
        env = model.get_env()
        if dataset.exists():
            model.load_replay_buffer(dataset)
        else:
            collect_random_transitions(model, args.transitions)
            model.save_replay_buffer(dataset)
        assert isinstance(env, DummyVecEnv)
        maze = env.envs[0].unwrapped
        assert isinstance(maze, SimpleMazeEnv)
        observations, states, next_index, labels = true_transitions(maze)
        checkpoint = out / "checkpoints" / name
        settings = {"seed": args.seed, "transitions": args.transitions, "gradient_steps": args.gradient_steps}
        settings |= {"variant": name, "stop_gradient_next": args.stop_gradient_next}
        model, segments = train_offline(
            model, args.gradient_steps, checkpoint, args.checkpoint_every, args.stop_after, settings, meta
        )
        if segments is None:
            return
        seconds = sum(segment["train_seconds"] for segment in segments)
        metrics = evaluate(model, observations, states, next_index)
        figure = save_abstract_state_figure(
            out / f"{name}.png", model.policy, observations, labels, title=f"simple maze, {name}, {args.gradient_steps} steps"
        )
        results["variants"][name] = {
            **metrics,
            "train_wall_seconds": round(seconds, 1),
            "figure": str(figure),
            "segments": segments,
        }
        print(name, {k: round(v, 3) for k, v in metrics.items()}, f"{seconds:.0f} s", flush=True)
    dataset.unlink()
    if len(args.variants) == 1:  # a run that may have been cut into segments: its start, commits and wall time
        segments = results["variants"][args.variants[0]]["segments"]
        results |= whole_run(meta, segments, time.perf_counter() - run_start)
        del results["segments"]  # they stay under the variant
    else:
        results["wall_seconds"] = round(time.perf_counter() - run_start, 1)
    write_json(out / "results.json", results)
    for name in args.variants:
        remove_checkpoint(out / "checkpoints" / name)


if __name__ == "__main__":
    main()
