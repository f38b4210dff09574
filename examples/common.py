"""
What the example scripts share: the common command-line flags (``--threads``, ``--output-dir``, ``--quick``), the
metadata every result file records (the full command line, the commit at launch, the machine, the library
versions), result writing, the agent built from the paper's settings (:mod:`sb3_crar.paper`), the test seed and the
simple maze's true transitions.

The scripts import it as ``common`` (their own folder is on ``sys.path`` when they run).
"""

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import stable_baselines3
import torch as th
from crar_envs import SimpleMazeEnv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.type_aliases import GymEnv

from sb3_crar import CRAR
from sb3_crar.paper import Experiment

#: Seed of the first reset of the test episodes (the held-out key mazes; the catcher's evaluation episodes), never a
#: training seed (those are the run's seed + env index).
TEST_SEED = 10_000
#: The same seed, under the name ``examples/key_maze.py`` imports.
KEY_MAZE_TEST_SEED = TEST_SEED


def add_common_arguments(
    parser: argparse.ArgumentParser, output_dir: str | None = None, threads: int = 1, quick: str | None = None
) -> None:
    """
    Add ``--threads``, and ``--output-dir`` and ``--quick`` where the script has them, to a script's parser.

    :param parser: the script's parser
    :param output_dir: the script's default output folder (None: no ``--output-dir``); with ``--quick`` (see
        :func:`apply_quick`) the default becomes ``<output_dir>_quick``
    :param threads: the default of ``--threads`` (0: torch's default)
    :param quick: the help of ``--quick``, what the quick run is (None: no ``--quick``)
    """
    parser.add_argument("--threads", type=int, default=threads, help=f"torch threads (default {threads}; 0: torch's default)")
    if output_dir is not None:
        suffix = f"; {output_dir}_quick with --quick" if quick is not None else ""
        parser.add_argument(
            "--output-dir", type=Path, default=Path(output_dir), help=f"results folder (default {output_dir}{suffix})"
        )
    if quick is not None:
        parser.add_argument("--quick", action="store_true", help=quick)


def apply_quick(args: argparse.Namespace, settings: dict[str, Any], output_dir: str | None = None) -> None:
    """
    With ``--quick``: set each of ``settings`` on ``args`` and, when ``--output-dir`` is still ``output_dir`` (its
    default), use ``<output_dir>_quick`` instead; without it, nothing.

    :param args: the parsed arguments
    :param settings: the quick run's values, by argument name (``"gradient_steps"`` for ``--gradient-steps``)
    :param output_dir: the script's default output folder, as given to :func:`add_common_arguments`
    """
    if not args.quick:
        return
    for name, value in settings.items():
        setattr(args, name, value)
    if output_dir is not None and args.output_dir == Path(output_dir):
        args.output_dir = Path(f"{output_dir}_quick")


def set_threads(threads: int) -> None:
    """
    Use ``threads`` torch threads (0: leave torch's default).

    :param threads: number of threads
    """
    if threads > 0:
        th.set_num_threads(threads)


def git_commit() -> str:
    """
    The commit of the working tree, with ``+dirty`` when it has uncommitted changes to tracked files outside
    ``results/`` (result files that a run of several seeds rewrites one by one do not change the code).

    :return: the short hash (``"unknown"`` outside a git checkout)
    """
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True).stdout
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results"],
            cwd=root,
            capture_output=True,
            text=True,
        )
    except OSError:
        return "unknown"
    return (commit.strip() or "unknown") + ("+dirty" if dirty.stdout.strip() else "")


def machine() -> dict[str, Any]:
    """
    The machine and library versions.

    :return: a JSON-serialisable description
    """
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "numpy": np.__version__,
        "torch_threads": th.get_num_threads(),
    }


def run_metadata() -> dict[str, Any]:
    """
    What a result file records about its run, taken at launch: the full command line, the commit, the machine.

    :return: ``{"argv", "commit", "machine", "started"}``
    """
    return {
        "argv": [Path(sys.executable).name, *sys.argv],
        "commit": git_commit(),
        "machine": machine(),
        "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def make_model(experiment: Experiment, seed: int, buffer_size: int, env: GymEnv | str | None = None, **overrides: Any) -> CRAR:
    """
    CRAR (``CnnPolicy``) with the paper's settings of ``experiment``.

    :param experiment: the experiment (:mod:`sb3_crar.paper`)
    :param seed: seed of the agent and of its environment
    :param buffer_size: replay buffer size
    :param env: the agent's environment (default: one ``experiment.env_id`` with ``experiment.env_kwargs``, seeded
        with ``seed``)
    :param overrides: further CRAR arguments, or changes to the paper's (see :meth:`Experiment.crar_kwargs`)
    :return: the agent, its buffer empty
    """
    if env is None:
        env = make_vec_env(experiment.env_id, n_envs=1, seed=seed, env_kwargs=experiment.env_kwargs)
    return CRAR("CnnPolicy", env, buffer_size=buffer_size, seed=seed, **experiment.crar_kwargs(**overrides))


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


def write_json(path: Path, data: dict[str, Any]) -> None:
    """
    Write ``data`` as indented JSON, creating the folder.

    :param path: the file
    :param data: JSON-serialisable data
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
