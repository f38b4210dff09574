"""
The paper's exploration experiment (section "Discussion", and the paper's appendix on the simple maze): the simple
maze with its top part never visited in the data, then novelty-seeking planning in the 2-D abstract space.

1. Data: 5000 transitions of a uniformly random policy starting at the doorway, episodes of 500 steps, except that
   every transition into the top part (rows ``--top-rows`` of the 8 x 8 grid, by default rows 1 and 2, the two
   upper rows of free cells of both rooms: 10 of the 31 cells) is discarded and a new episode starts.
2. Training: CRAR offline on that data, with the simple maze's settings (``sb3_crar.paper.EXPLORATION``: CnnPolicy, a
   2-D abstract state, learning rate 5e-4 decayed by 10 % every 2000 gradient steps as in the paper's appendix,
   batch 32).
3. Exploration: ``--episodes`` episodes of ``--explore-steps`` steps from the doorway with

   - ``novelty``: at every step, the first action of the action sequence of length ``--depth`` whose predicted
     final abstract state is farthest (L2) from every known abstract state (:func:`sb3_crar.exploration.novelty_plan`);
     the known states are the encodings of the dataset's observations plus those of the states reached so far in
     the episode, and the transitions really made in the episode replace the model's predictions in the search
     (:class:`sb3_crar.exploration.EpisodeMemory`). Planner and maze are deterministic, so its episodes are all the
     same;
   - ``novelty_model_only``: the same planner on the model's predictions alone (no observed transitions). Its
     failure: a move the wall blocks, predicted to lead somewhere novel, is repeated forever;
   - ``novelty_epsilon``: ``novelty`` with a uniformly random action with probability ``--epsilon``;
   - ``random``: uniformly random actions.

   For each: the number of distinct top-part cells reached (mean over episodes), the fraction of episodes that
   reach the top part, and the distinct top cells reached after each step (mean over episodes).

One result file per seed, ``<output-dir>/runs/crar_seed<k>.json`` (with the full command line, the commit and the
machine), and its figure ``abstract_states_seed<k>.png`` (every cell's abstract state, the top-part cells marked as
unseen, with the paths of the first ``novelty`` and ``novelty_model_only`` episodes). ``--aggregate`` reads every
seed present and writes ``summary.json``, ``summary.md`` and ``top_cells.png`` (distinct top cells against steps,
the mean over seeds with its 95 % stratified-bootstrap band, rliable, :mod:`examples.stats`)::

    python -m examples.exploration --seed 0 --threads 1    # 100k gradient steps, the paper's length (one seed)
    python -m examples.exploration --quick                 # 3000 gradient steps
    python -m examples.exploration --aggregate results/exploration

A run longer than a working session can be cut into segments (:mod:`examples.checkpoints`): with
``--checkpoint-every 5000 --stop-after 100`` it stops at the first checkpoint after 100 minutes of training, and the
same command run again resumes there; the resumed run computes the same numbers as an uninterrupted one.
"""

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from crar_envs import SimpleMazeEnv
from crar_envs.grid import AGENT

from examples.agents import make_model
from examples.checkpoints import (
    add_checkpoint_arguments,
    check_checkpoint_arguments,
    remove_checkpoint,
    train_offline,
    whole_run,
)
from examples.cli import add_common_arguments, start_run
from examples.records import experiment_runs, run_metadata, write_json, write_summary
from examples.simple_maze import true_transitions
from examples.stats import compare_means, interval_estimates, mean_band, measures_table
from sb3_crar import CRAR
from sb3_crar.exploration import EpisodeMemory, novelty, novelty_plan
from sb3_crar.metrics import encode_observations, predicted_next_states, transition_accuracy
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import EXPLORATION
from sb3_crar.plotting import abstract_state_figure, save_figure
from sb3_crar.policies import CRARPolicy

#: The ``--quick`` run.
QUICK = dict(gradient_steps=3000)
OUTPUT_DIR = "results/exploration"

Cell = tuple[int, int]


def agent_cells(observations: np.ndarray) -> list[Cell]:
    """
    The agent's cell in each simple-maze observation.

    :param observations: ``uint8`` images ``(N, 1, 48, 48)``
    :return: (row, col) of the agent in each image
    """
    cells = observations[:, 0, :: SimpleMazeEnv.CELL_PX, :: SimpleMazeEnv.CELL_PX]
    return [tuple(int(v) for v in np.argwhere(grid == AGENT)[0]) for grid in cells]  # type: ignore[misc]


def run_episode(maze: SimpleMazeEnv, choose: Callable[[np.ndarray], int], steps: int) -> tuple[list[Cell], list[np.ndarray]]:
    """
    One episode from the doorway.

    :param maze: the (unwrapped) maze
    :param choose: the policy, from the current observation to an action; called once per step
    :param steps: number of steps
    :return: the cells visited (the start included) and their observations
    """
    obs, info = maze.reset()
    cells, observations = [tuple(info["agent_pos"])], [obs]
    for _ in range(steps):
        obs, _, _, _, info = maze.step(choose(obs))
        cells.append(tuple(info["agent_pos"]))
        observations.append(obs)
    return cells, observations  # type: ignore[return-value]


def collect_restricted(model: CRAR, transitions: int, top_rows: set[int]) -> dict[str, int]:
    """
    Fill the agent's replay buffer with the experiment's data: random transitions from the doorway, none into the top
    part (a transition into it is discarded and a new episode starts).

    :param model: the agent, its buffer empty
    :param transitions: transitions to keep
    :param top_rows: the grid rows of the top part
    :return: the environment steps taken and the transitions rejected
    """
    counts = {"steps": 0, "rejected": 0}

    def accept(info: dict[str, Any]) -> bool:
        counts["steps"] += 1
        ok = info["agent_pos"][0] not in top_rows
        counts["rejected"] += not ok
        return ok

    collect_random_transitions(model, transitions, accept=accept)
    return counts


def novelty_chooser(
    policy: CRARPolicy,
    known: th.Tensor,
    depth: int,
    along_path: bool,
    epsilon: float,
    rng: np.random.Generator,
    use_observed: bool = True,
    log: list[dict[str, Any]] | None = None,
) -> Callable[[np.ndarray], int]:
    """
    The novelty planner as a policy for one episode: the known set grows with every state it reaches, and (with
    ``use_observed``) every transition it makes replaces the model's prediction from then on.

    :param policy: the trained CRAR policy
    :param known: encodings of the dataset's observations, ``(K, 2)``
    :param depth: length of the planned action sequences
    :param along_path: score a sequence by its most novel predicted state instead of its last one
    :param epsilon: probability of a uniformly random action instead of the planned one
    :param rng: generator of the random actions
    :param use_observed: search with the observed transitions (False: the model's predictions alone)
    :param log: if given, every decision is appended to it: the action and whether it was planned, and the best
        novelty of each first action
    :return: the policy
    """
    memory = EpisodeMemory(known)
    last: list[tuple[th.Tensor, int]] = []

    def choose(obs: np.ndarray) -> int:
        with th.no_grad():
            x = policy.encode(th.as_tensor(obs[None], device=policy.device))
        memory.reached(x)
        if last:
            memory.transition(*last.pop(), x)
        if epsilon > 0 and rng.random() < epsilon:
            action = int(rng.integers(policy.n_actions))
            if log is not None:
                log.append({"action": action, "planned": False})
        else:
            observed = memory.observed if use_observed else None
            actions, scores = novelty_plan(policy, x, memory.known, depth, along_path=along_path, observed=observed)
            action = int(actions[0])
            if log is not None:
                log.append({"action": action, "planned": True, "scores": [round(v, 4) for v in scores[0].tolist()]})
        last.append((x, action))
        return action

    return choose


def summarize(episodes: list[list[Cell]], top_rows: set[int]) -> dict[str, Any]:
    """
    :param episodes: the cells visited in each episode
    :param top_rows: the rows of the top part
    :return: top-part cells reached per episode and their mean, the fraction of episodes reaching the top part, the
        first step at which each episode reached it (``None``: never), distinct cells per episode, and the distinct
        top cells reached by each step (mean over episodes; index 0 is the start)
    """
    top_cells = [len({c for c in cells if c[0] in top_rows}) for cells in episodes]
    by_step = [np.cumsum([c[0] in top_rows and c not in cells[:t] for t, c in enumerate(cells)]) for cells in episodes]
    first_top = [next((t for t, c in enumerate(cells) if c[0] in top_rows), None) for cells in episodes]
    return {
        "top_cells_mean": float(np.mean(top_cells)),
        "reach_fraction": float(np.mean([n > 0 for n in top_cells])),
        "top_cells_per_episode": top_cells,
        "first_top_step_per_episode": first_top,
        "distinct_cells_mean": float(np.mean([len(set(cells)) for cells in episodes])),
        "top_cells_by_step": [round(float(v), 4) for v in np.mean(by_step, axis=0)],
    }


#: The exploration policies, in the order of the tables and figures.
POLICIES = ("novelty", "novelty_model_only", "novelty_epsilon", "random")
#: The measures over seeds: one number per run and policy (``top_cells_20``: the distinct top cells reached in the
#: first 20 steps, read from ``top_cells_by_step``; the others are the run file's own).
MEASURES = {
    "top_cells_mean": "distinct top cells reached",
    "top_cells_20": "distinct top cells in 20 steps",
    "reach_fraction": "episodes reaching the top part",
}
#: The step at which ``top_cells_20`` is read.
EARLY_STEPS = 20


def measure_value(policy: dict[str, Any], measure: str) -> float:
    """
    :param policy: one policy's summary in a run file
    :param measure: a key of :data:`MEASURES`
    :return: its value
    """
    if measure == "top_cells_20":
        curve = policy["top_cells_by_step"]
        return float(curve[min(EARLY_STEPS, len(curve) - 1)])
    return float(policy[measure])


def aggregate_runs(folder: Path, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Statistics over the seeds present in ``<folder>/runs/``: per policy and measure, the mean and IQM with their
    95 % stratified-bootstrap intervals (rliable); novelty against random (probability of improvement, whether the
    mean intervals separate); per step, the mean distinct top cells with its interval (:func:`examples.stats.mean_band`).

    :param folder: the experiment's folder
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the summary (also written to ``summary.json`` and ``summary.md``; the figure to ``top_cells.png``)
    """
    runs = experiment_runs(folder, "exploration")
    seeds = [int(run["seed"]) for run in runs]
    policies = [name for name in POLICIES if all(name in run["policies"] for run in runs)]
    summary: dict[str, Any] = {
        "seeds": seeds,
        "gradient_steps": sorted({int(run["gradient_steps"]) for run in runs}),
        "runs": [{"file": run["file"], "argv": run["meta"]["argv"], "commit": run["meta"]["commit"]} for run in runs],
        "policies": {},
        "comparisons": [],
    }
    for name in policies:
        entry: dict[str, Any] = {}
        for measure in MEASURES:
            entry[measure] = interval_estimates([measure_value(run["policies"][name], measure) for run in runs], reps, seed)
        curves = np.array([run["policies"][name]["top_cells_by_step"] for run in runs])
        entry["top_cells_by_step"] = mean_band(curves, reps, seed)
        summary["policies"][name] = entry
    for name in ("novelty", "novelty_model_only", "novelty_epsilon"):
        if name not in policies or "random" not in policies:
            continue
        for measure, title in MEASURES.items():
            a, b = summary["policies"][name][measure], summary["policies"]["random"][measure]
            summary["comparisons"].append({"measure": measure, **compare_means(name, a, "random", b, title, reps, seed)})
    write_summary(folder, summary, summary_markdown(summary))
    plot_top_cells(summary, folder / "top_cells.png")
    return summary


def summary_markdown(summary: dict[str, Any]) -> str:
    """
    :param summary: from :func:`aggregate_runs`
    :return: a Markdown table (mean and IQM with 95 % intervals per policy and measure) and the comparisons
    """
    lines = [
        f"Exploration, seeds {summary['seeds']}, {summary['gradient_steps']} gradient steps: mean and IQM over seeds "
        "with 95 % stratified-bootstrap intervals.",
        "",
        *measures_table(summary["policies"], MEASURES, "policy"),
    ]
    lines += ["", *[f"- {row['sentence']}" for row in summary["comparisons"]], ""]
    return "\n".join(lines)


def plot_top_cells(summary: dict[str, Any], path: Path) -> Path:
    """
    Distinct top-part cells reached against steps: per policy, the mean over seeds with its 95 % band.

    :param summary: from :func:`aggregate_runs`
    :param path: the PNG
    :return: the path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, entry in summary["policies"].items():
        mean = np.array(entry["top_cells_by_step"]["mean"])
        ci = np.array(entry["top_cells_by_step"]["ci"])
        steps = np.arange(len(mean))
        (line,) = ax.plot(steps, mean, label=name)
        ax.fill_between(steps, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("step of the exploration episode")
    ax.set_ylabel("distinct top-part cells reached")
    ax.set_title(f"exploration, {len(summary['seeds'])} seeds, {summary['gradient_steps']} gradient steps (mean, 95% CI)")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aggregate", type=Path, default=None, help="only aggregate the run files in this folder")
    parser.add_argument("--gradient-steps", type=int, default=EXPLORATION.run["gradient_steps"])
    parser.add_argument("--transitions", type=int, default=EXPLORATION.run["transitions"])
    parser.add_argument("--seed", type=int, default=0)
    add_common_arguments(parser, OUTPUT_DIR, threads=0, quick=f"{QUICK['gradient_steps']} gradient steps")
    parser.add_argument("--top-rows", type=int, nargs="+", default=[1, 2], help="grid rows of the unexplored top part")
    parser.add_argument("--explore-steps", type=int, default=100, help="steps per exploration episode")
    parser.add_argument("--episodes", type=int, default=10, help="exploration episodes per policy")
    parser.add_argument("--depth", type=int, default=3, help="length of the novelty planner's action sequences")
    parser.add_argument("--along-path", action="store_true", help="score a sequence by its most novel predicted state")
    parser.add_argument("--epsilon", type=float, default=0.1, help="random-action probability of novelty_epsilon")
    add_checkpoint_arguments(parser)
    args = parser.parse_args()
    check_checkpoint_arguments(parser, args)
    if args.aggregate is not None:
        print(summary_markdown(aggregate_runs(args.aggregate)))
        return
    out = start_run(args, QUICK, OUTPUT_DIR)
    meta = run_metadata()
    top_rows = set(args.top_rows)
    run_start = time.perf_counter()

    # 1. Data: random transitions, none into the top part.
    model = make_model(EXPLORATION, args.seed, args.transitions)
    counts = collect_restricted(model, args.transitions, top_rows)
    buffer = model.replay_buffer
    assert buffer is not None
    size = buffer.size()
    data_obs = np.unique(np.concatenate([buffer.observations[:size, 0], buffer.next_observations[:size, 0]]), axis=0)
    data_cells = agent_cells(data_obs)

    # 2. Training, offline (resumed from a checkpoint when there is one: see examples/checkpoints.py).
    checkpoint = out / "checkpoints" / f"crar_seed{args.seed}"
    settings = {"seed": args.seed, "transitions": args.transitions, "gradient_steps": args.gradient_steps}
    settings["top_rows"] = sorted(top_rows)
    model, segments = train_offline(
        model, args.gradient_steps, checkpoint, args.checkpoint_every, args.stop_after, settings, meta
    )
    if segments is None:
        return
    train_seconds = sum(segment["train_seconds"] for segment in segments)
    policy = model.policy
    assert isinstance(policy, CRARPolicy)
    policy.set_training_mode(False)

    # 3. Exploration from the doorway.
    known = th.as_tensor(encode_observations(policy, data_obs), device=policy.device)
    maze = gym.make("CRAR/SimpleMaze-v0", max_episode_steps=None).unwrapped
    assert isinstance(maze, SimpleMazeEnv)
    n_actions = int(maze.action_space.n)
    Log = list[dict[str, Any]] | None
    choosers: dict[str, Callable[[np.random.Generator, Log], Callable[[np.ndarray], int]]] = {
        "novelty": lambda rng, log: novelty_chooser(policy, known, args.depth, args.along_path, 0.0, rng, log=log),
        "novelty_model_only": lambda rng, log: novelty_chooser(
            policy, known, args.depth, args.along_path, 0.0, rng, use_observed=False, log=log
        ),
        "novelty_epsilon": lambda rng, log: novelty_chooser(policy, known, args.depth, args.along_path, args.epsilon, rng),
        "random": lambda rng, log: lambda obs: int(rng.integers(n_actions)),
    }
    policies: dict[str, Any] = {}
    first_paths: dict[str, tuple[list[np.ndarray], list[Cell], list[dict[str, Any]]]] = {}
    for name, make_chooser in choosers.items():
        rng = np.random.default_rng(args.seed)  # one generator per policy: each policy's episodes are reproducible
        episodes = []
        for episode in range(args.episodes):
            decisions: list[dict[str, Any]] = []
            logged = name in ("novelty", "novelty_model_only") and episode == 0
            cells, observations = run_episode(maze, make_chooser(rng, decisions if logged else None), args.explore_steps)
            episodes.append(cells)
            if logged:
                first_paths[name] = (observations, cells, decisions)
        policies[name] = summarize(episodes, top_rows)
        print(name, {k: v for k, v in policies[name].items() if k.endswith("mean") or k == "reach_fraction"}, flush=True)

    # The model's predicted transitions against the true ones, on the seen cells and at the doorway.
    all_obs, states, next_index, _ = true_transitions(maze)
    unseen = np.array([row in top_rows for row in states[:, 0]])
    x_all = th.as_tensor(encode_observations(policy, all_obs), device=policy.device)
    predicted = np.stack([predicted_next_states(policy, all_obs, a) for a in range(n_actions)], axis=1)  # (N, A, 2)
    x_np = x_all.cpu().numpy()
    door = states.tolist().index(list(SimpleMazeEnv.DOORWAY))
    model_check = {
        "transition_accuracy_seen": transition_accuracy(
            predicted[~unseen].reshape(-1, 2), x_np, next_index[~unseen].reshape(-1)
        ),
        "doorway_prediction_error_per_action": np.linalg.norm(predicted[door] - x_np[next_index[door]], axis=1).tolist(),
        "doorway_one_step_novelty_per_action": novelty(th.as_tensor(predicted[door]), known.cpu()).tolist(),
    }

    # The abstract states of every cell, the unseen ones marked, and the first novelty episode's path.
    labels = ["top (unseen)" if row in top_rows else f"{maze.region(row, col)} (seen)" for row, col in states.tolist()]
    fig = abstract_state_figure(
        policy,
        all_obs,
        labels,
        title=f"exploration: top rows {sorted(top_rows)} unseen, {args.gradient_steps} steps",
        show_values=False,
    )
    ax = fig.axes[0]
    for (name, (observations, _, _)), style in zip(first_paths.items(), ("k-", "r--"), strict=True):
        path = encode_observations(policy, np.stack(observations))
        ax.plot(path[:, 0], path[:, 1], style, linewidth=1.2, marker=".", markersize=4, label=f"{name}, episode 1")
    ax.legend(loc="best", fontsize=8)
    figure = save_figure(fig, out / f"abstract_states_seed{args.seed}.png")

    results: dict[str, Any] = {
        "experiment": "exploration",
        "kind": "crar",
        "seed": args.seed,
        "meta": whole_run(meta, segments, time.perf_counter() - run_start),
        "transitions": args.transitions,
        "gradient_steps": args.gradient_steps,
        "top_rows": sorted(top_rows),
        "explore_steps": args.explore_steps,
        "episodes": args.episodes,
        "depth": args.depth,
        "along_path": args.along_path,
        "epsilon": args.epsilon,
        "dataset": {
            "env_steps": counts["steps"],
            "rejected": counts["rejected"],
            "cells": len(set(data_cells)),
            "top_cells": sum(c[0] in top_rows for c in set(data_cells)),
        },
        "novelty_of_unseen_cells_mean": float(novelty(x_all[th.as_tensor(unseen)], known).mean()),
        "novelty_of_seen_cells_mean": float(novelty(x_all[th.as_tensor(~unseen)], known).mean()),
        "model_check": model_check,
        "policies": policies,
        "first_episode": {name: {"cells": cells[:21], "decisions": log[:10]} for name, (_, cells, log) in first_paths.items()},
        "train_wall_seconds": round(train_seconds, 1),
        "figure": str(figure),
    }
    write_json(out / "runs" / f"crar_seed{args.seed}.json", results)
    remove_checkpoint(checkpoint)


if __name__ == "__main__":
    main()
