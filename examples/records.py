"""
What every result file of the example scripts records about its run (the command line as typed, the commit at
launch, the machine and the library versions), the writing of result files, and the reading of an experiment's run
files (``<folder>/runs/<kind>_seed<k>.json``) back for its statistics over seeds.
"""

import datetime
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import stable_baselines3
import torch as th

#: The name of a run file: ``<kind>_seed<k>.json``.
RUN_FILE = re.compile(r"(?P<kind>.+)_seed(?P<seed>\d+)\.json")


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


def command_line() -> list[str]:
    """
    The command line of this process as it was typed: ``python -m examples.catcher --quick`` for a module run with
    ``-m`` (whose ``sys.argv[0]`` is the module's file, not what was typed), the interpreter then ``sys.argv``
    otherwise.

    :return: the interpreter's name and its arguments
    """
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    start = ["-m", spec.name.removesuffix(".__main__")] if spec is not None else sys.argv[:1]
    return [Path(sys.executable).name, *start, *sys.argv[1:]]


def run_metadata() -> dict[str, Any]:
    """
    What a result file records about its run, taken at launch: the full command line, the commit, the machine.

    :return: ``{"argv", "commit", "machine", "started"}``
    """
    return {
        "argv": command_line(),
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


def write_summary(folder: Path, summary: dict[str, Any], markdown: str) -> None:
    """
    Write an aggregation's ``summary.json`` and ``summary.md``, creating the folder.

    :param folder: where the two files go
    :param summary: JSON-serialisable data
    :param markdown: the summary's text
    """
    write_json(folder / "summary.json", summary)
    (folder / "summary.md").write_text(markdown)


def load_runs(folder: str | Path) -> list[dict[str, Any]]:
    """
    Read every run file ``<kind>_seed<k>.json`` of an experiment, sorted by kind then seed.

    A file that is not valid JSON (a run being written) is skipped with a warning on stderr.

    :param folder: the experiment's folder (holding ``runs/``) or the ``runs/`` folder itself
    :return: the runs' dictionaries, each with ``kind`` and ``seed`` (taken from the file name when missing) and
        ``file`` (the file name) added
    """
    folder = Path(folder)
    runs_dir = folder / "runs" if (folder / "runs").is_dir() else folder
    runs = []
    for path in sorted(runs_dir.glob("*_seed*.json")):
        match = RUN_FILE.fullmatch(path.name)
        if match is None:
            continue
        try:
            run = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            print(f"warning: skipping {path}: {error}", file=sys.stderr)
            continue
        run.setdefault("kind", match["kind"])
        run.setdefault("seed", int(match["seed"]))
        run["file"] = path.name
        runs.append(run)
    return sorted(runs, key=lambda run: (str(run["kind"]), int(run["seed"])))


def experiment_runs(folder: str | Path, experiment: str) -> list[dict[str, Any]]:
    """
    The run files of one experiment in a folder (:func:`load_runs`, keeping those whose ``experiment`` matches).

    :param folder: the experiment's folder (holding ``runs/``) or the ``runs/`` folder itself
    :param experiment: the ``experiment`` field of the run files to keep
    :return: the runs, sorted by kind then seed
    :raises SystemExit: when there is none
    """
    runs = [run for run in load_runs(folder) if run.get("experiment") == experiment]
    if not runs:
        raise SystemExit(f"no {experiment} run files in {folder}")
    return runs
