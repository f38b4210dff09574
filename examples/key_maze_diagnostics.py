"""
What the key-maze agents saved by :mod:`examples.key_maze` have learned, state by state, on training and on held-out
mazes: a finer measure than the score when every policy still scores about a random walk's.

For every state of a maze (the agent on each reachable free cell, all keys present) the true distance of every
cell to its nearest key is known (breadth-first search), so each action is "good" when it brings the agent closer
to a key (or takes one). Reported per agent and per set of mazes:

- ``good_action_rate_<policy>``: how often the action of a policy is good: greedy (argmax Q, D = 0), planned
  with D = 1, 3, 6 and the pure model-based planner (D = 3, random branches, no Q; seeded), against
  ``random_good_rate``, the rate of a uniformly random action;
- ``reward_on_key`` / ``reward_elsewhere``: the mean predicted reward ρ(e(s), a) of the transitions that take a
  key (true reward +1) and of all others (true reward -0.1); ``key_detection_rate``: the fraction of key-taking
  transitions with ρ > 0.45 (halfway), ``false_key_rate``: the same fraction among the others (CRAR only: DDQN
  has no trained model, so its planned action is not measured either).

Training mazes are the first mazes the training environment drew (the agent's seed, from its file name, as in
:mod:`examples.key_maze`); held-out mazes are the first test mazes of :mod:`examples.key_maze` (seed
:data:`examples.agents.TEST_SEED`). The agents are the files ``<kind>_seed<k>.zip`` of ``--results-dir`` and of its
``agents/`` folder (where ``python -m examples.key_maze --save-agents`` writes them); the measures go to
``<results-dir>/diagnostics.json``.

    python -m examples.key_maze_diagnostics --results-dir results/key_maze
"""

import argparse
import json
from collections import deque
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from crar_envs.grid import move

from examples.agents import TEST_SEED
from examples.cli import add_common_arguments, set_threads
from examples.records import run_metadata, write_json
from sb3_crar import CRAR
from sb3_crar.planning import plan, resolve_branching


def key_distances(walls: np.ndarray, keys: list[tuple[int, int]]) -> np.ndarray:
    """
    Number of moves from every cell to its nearest key (multi-source breadth-first search; unreachable: a large value).

    :param walls: boolean (8, 8) array, ``True`` on walls
    :param keys: (row, col) of the keys
    :return: int array of the shape of ``walls``
    """
    distance = np.full(walls.shape, 10_000, dtype=int)
    queue = deque(keys)
    for key in keys:
        distance[key] = 0
    while queue:
        cell = queue.popleft()
        for action in range(4):
            neighbour = move(walls, cell, action)  # moves are symmetric: neighbour -> cell is one move too
            if distance[neighbour] > distance[cell] + 1:
                distance[neighbour] = distance[cell] + 1
                queue.append(neighbour)
    return distance


def maze_states(env: gym.Env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Every state of the current maze, whether each action is good, and whether each action takes a key.

    :param env: the unwrapped KeyMazeEnv, after a reset
    :return: observations ``(N, 1, 48, 48)``, good ``(N, 4)`` and takes_key ``(N, 4)`` boolean arrays
    """
    maze = env.unwrapped
    observations, states = maze.enumerate_states()  # type: ignore[attr-defined]
    walls, keys = maze.walls, list(maze.keys)  # type: ignore[attr-defined]
    distance = key_distances(walls, keys)
    good = np.zeros((len(states), 4), dtype=bool)
    takes_key = np.zeros((len(states), 4), dtype=bool)
    for i, (row, col) in enumerate(states.tolist()):
        for action in range(4):
            nxt = move(walls, (row, col), action)
            good[i, action] = distance[nxt] < distance[row, col]
            takes_key[i, action] = nxt in keys
    return observations, good, takes_key


def diagnose(model: CRAR, seed: int, n_mazes: int, with_model: bool) -> dict[str, float]:
    """
    The measures of the module docstring on the first ``n_mazes`` mazes drawn with ``seed``.

    :param model: a trained agent
    :param seed: seed of the first reset of the maze sequence
    :param n_mazes: number of mazes
    :param with_model: also measure the planner and the reward model (not for the DDQN baseline)
    :return: the measures, averaged over every state of every maze
    """
    env = gym.make("CRAR/KeyMaze-v0")
    env.reset(seed=seed)
    policies = {"D1": (1, False), "D3": (3, False), "D6": (6, False), "model_based_D3": (3, True)}
    greedy_good, random_good = [], []
    planned_good: dict[str, list[np.ndarray]] = {name: [] for name in policies}
    generator = th.Generator().manual_seed(seed)
    reward_key, reward_other = [], []
    for _ in range(n_mazes):
        observations, good, takes_key = maze_states(env)
        with th.no_grad():
            x = model.policy.encode(th.as_tensor(observations, device=model.device))
            greedy = model.policy.q_values(x).argmax(dim=1).cpu().numpy()
            planned = {
                name: plan(model.policy, x, resolve_branching(None, depth, 4), model_based, generator)[0].cpu().numpy()
                for name, (depth, model_based) in policies.items()
            }
            rewards = th.stack([model.policy.reward(x, th.full((len(x),), a, device=model.device)) for a in range(4)], 1)
        rows = np.arange(len(observations))
        greedy_good.append(good[rows, greedy])
        random_good.append(good.mean(axis=1))
        if with_model:
            for name, actions in planned.items():
                planned_good[name].append(good[rows, actions])
            predicted = rewards.cpu().numpy()
            reward_key.append(predicted[takes_key])
            reward_other.append(predicted[~takes_key])
        env.reset()
    result = {
        "states": int(sum(len(g) for g in greedy_good)),
        "good_action_rate_D0": float(np.concatenate(greedy_good).mean()),
        "random_good_rate": float(np.concatenate(random_good).mean()),
    }
    if with_model:
        on_key, elsewhere = np.concatenate(reward_key), np.concatenate(reward_other)
        result |= {
            **{f"good_action_rate_{name}": float(np.concatenate(rates).mean()) for name, rates in planned_good.items()},
            "reward_on_key": float(on_key.mean()),
            "reward_elsewhere": float(elsewhere.mean()),
            "key_detection_rate": float((on_key > 0.45).mean()),
            "false_key_rate": float((elsewhere > 0.45).mean()),
        }
    return result


def saved_agents(folder: Path) -> list[Path]:
    """
    The saved agents of an experiment's folder: ``<kind>_seed<k>.zip`` in it and in its ``agents/`` folder.

    :param folder: the experiment's results folder
    :return: the files, sorted
    """
    return sorted([*folder.glob("*_seed*.zip"), *(folder / "agents").glob("*_seed*.zip")])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--results-dir", default="results/key_maze", help="folder with the agents <kind>_seed<k>.zip (or in its agents/)"
    )
    parser.add_argument("--mazes", type=int, default=20, help="mazes per set")
    add_common_arguments(parser)
    args = parser.parse_args()
    set_threads(args.threads)
    folder = Path(args.results_dir)
    report: dict = {**run_metadata(), "mazes": args.mazes}
    for path in saved_agents(folder):
        kind, seed = path.stem.split("_seed")
        model = CRAR.load(path, device="cpu")
        report[path.stem] = {
            "training_mazes": diagnose(model, int(seed), args.mazes, with_model=kind == "crar"),
            "held_out_mazes": diagnose(model, TEST_SEED, args.mazes, with_model=kind == "crar"),
        }
        print(path.stem, json.dumps(report[path.stem], indent=1), flush=True)
    write_json(folder / "diagnostics.json", report)


if __name__ == "__main__":
    main()
