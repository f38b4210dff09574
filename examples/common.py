"""
What the example scripts share: the common command-line flags, the metadata every result file records (the full
command line, the commit at launch, the machine, the library versions) and result writing.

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

#: Seed of the first reset of the held-out key mazes (never a training seed: those are the run's seed + env index).
KEY_MAZE_TEST_SEED = 10_000


def add_common_arguments(parser: argparse.ArgumentParser, output_dir: str) -> None:
    """
    Add ``--threads`` and ``--output-dir`` to a script's parser.

    :param parser: the script's parser
    :param output_dir: the script's default output folder
    """
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1; 0: torch's default)")
    parser.add_argument("--output-dir", type=Path, default=Path(output_dir), help=f"results folder (default {output_dir})")


def set_threads(threads: int) -> None:
    """
    Use ``threads`` torch threads (0: leave torch's default).

    :param threads: number of threads
    """
    if threads > 0:
        th.set_num_threads(threads)


def git_commit() -> str:
    """
    The commit of the working tree, with ``+dirty`` when it has uncommitted changes to tracked files.

    :return: the short hash (``"unknown"`` outside a git checkout)
    """
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True).stdout
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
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


def write_json(path: Path, data: dict[str, Any]) -> None:
    """
    Write ``data`` as indented JSON, creating the folder.

    :param path: the file
    :param data: JSON-serialisable data
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
