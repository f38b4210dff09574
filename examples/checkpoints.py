"""
Offline training that can stop and resume: runs longer than a working session.

A run with ``--checkpoint-every N`` saves a checkpoint every ``N`` gradient steps: the agent (``CRAR.save``: its
networks, optimizer states and counters) and the states of the random generators (numpy's, Python's and torch's:
the replay buffer samples its batches from numpy's). With ``--stop-after MINUTES`` as well, the run stops at the
first checkpoint after that much training and ends without results. The same command run again resumes from the
checkpoint: it collects the same data again (the collection is seeded), loads the agent, restores the generators and
trains the remaining steps, so a resumed run computes the same numbers as an uninterrupted one (on the same machine
and library versions). Its result file records every segment (command line, commit, machine, start, steps, training
time), and at its top the whole run's (:func:`whole_run`).

The checkpoint lives in ``<output-dir>/checkpoints/<run>/`` and is removed when the run has written its results.
"""

import argparse
import random
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_crar import CRAR

MODEL_FILE = "model.zip"
STATE_FILE = "state.pt"


def add_checkpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--checkpoint-every`` and ``--stop-after`` to a script's parser.

    :param parser: the script's parser
    """
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=0,
        metavar="N",
        help="save a resumable checkpoint every N gradient steps (default 0: none); the same command run again resumes",
    )
    parser.add_argument(
        "--stop-after",
        type=float,
        default=None,
        metavar="MINUTES",
        help="stop at the first checkpoint after MINUTES of training, without results (needs --checkpoint-every)",
    )


def check_checkpoint_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """
    Refuse ``--checkpoint-every`` below 0 and ``--stop-after`` below 0 or without ``--checkpoint-every``.

    :param parser: the script's parser (its ``error`` reports the problem)
    :param args: the parsed arguments
    """
    if args.checkpoint_every < 0:
        parser.error(f"--checkpoint-every: must be >= 0 (0: no checkpoint), got {args.checkpoint_every}")
    if args.stop_after is not None and (args.stop_after < 0 or args.checkpoint_every == 0):
        parser.error(f"--stop-after: needs --checkpoint-every N > 0 and MINUTES >= 0, got {args.stop_after}")


def _rng_states() -> dict[str, Any]:
    states = {"numpy": np.random.get_state(), "python": random.getstate(), "torch": th.get_rng_state()}
    if th.cuda.is_available():
        states["cuda"] = th.cuda.get_rng_state_all()
    return states


def _set_rng_states(states: dict[str, Any]) -> None:
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])
    th.set_rng_state(states["torch"])
    if "cuda" in states and th.cuda.is_available():
        th.cuda.set_rng_state_all(states["cuda"])


class _Checkpoints(BaseCallback):
    """Save a checkpoint every ``every`` gradient steps; stop at the first one after ``stop_after`` seconds."""

    def __init__(self, directory: Path, every: int, stop_after: float | None, state: dict[str, Any]):
        super().__init__()
        self.directory = directory
        self.every = every
        self.stop_after = stop_after
        self.state = state
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every != 0:
            return True
        elapsed = time.perf_counter() - self.start
        segment = {**self.state["current"], "to_step": self.num_timesteps, "train_seconds": round(elapsed, 1)}
        self.directory.mkdir(parents=True, exist_ok=True)
        self.model.save(self.directory / MODEL_FILE)
        th.save(
            {**self.state, "segments": [*self.state["segments"], segment], "rng": _rng_states()}, self.directory / STATE_FILE
        )
        return self.stop_after is None or elapsed < self.stop_after


def train_offline(
    model: CRAR,
    gradient_steps: int,
    directory: Path,
    every: int,
    stop_after_minutes: float | None,
    settings: dict[str, Any],
    meta: dict[str, Any],
) -> tuple[CRAR, list[dict[str, Any]] | None]:
    """
    ``model.learn_offline(gradient_steps)``, resumed from the checkpoint in ``directory`` if there is one, with a
    checkpoint every ``every`` gradient steps (0: none, one plain ``learn_offline`` call).

    :param model: the agent, its replay buffer filled (a resumed run takes this buffer and the checkpoint's agent)
    :param gradient_steps: gradient steps of the whole run
    :param directory: the run's checkpoint folder
    :param every: gradient steps between checkpoints (0: none)
    :param stop_after_minutes: stop at the first checkpoint after this much training (None: never)
    :param settings: what the run's results depend on; a checkpoint saved with other settings is refused
    :param meta: this invocation's metadata (``examples.records.run_metadata()``), recorded in its segment
    :return: the trained agent and the segments of the run (None when it stopped before the end: rerun to resume)
    """
    segments: list[dict[str, Any]] = []
    done = 0
    state_file = directory / STATE_FILE
    if every > 0 and state_file.exists():
        saved = th.load(state_file, weights_only=False)
        if saved["settings"] != settings:
            differing = sorted(k for k in {*saved["settings"], *settings} if saved["settings"].get(k) != settings.get(k))
            raise ValueError(
                f"checkpoint {directory}: saved with other settings ({', '.join(differing)}); "
                "rerun with the same arguments or remove the folder"
            )
        buffer = model.replay_buffer
        model = CRAR.load(directory / MODEL_FILE, env=model.get_env(), device=model.device)
        model.replay_buffer = buffer
        _set_rng_states(saved["rng"])
        segments = saved["segments"]
        done = model.num_timesteps
        print(f"resuming from gradient step {done} of {gradient_steps} ({directory})", flush=True)
    current = {key: meta[key] for key in ("argv", "commit", "machine", "started")} | {"from_step": done}
    start = time.perf_counter()
    if done < gradient_steps:
        callback = None
        if every > 0:
            stop_after = None if stop_after_minutes is None else 60.0 * stop_after_minutes
            callback = _Checkpoints(
                directory, every, stop_after, {"settings": settings, "segments": segments, "current": current}
            )
        model.learn_offline(gradient_steps - done, callback=callback, reset_num_timesteps=done == 0)
    if model.num_timesteps < gradient_steps:
        print(
            f"stopped at gradient step {model.num_timesteps} of {gradient_steps}: run the same command to resume", flush=True
        )
        return model, None
    segment = {**current, "to_step": model.num_timesteps, "train_seconds": round(time.perf_counter() - start, 1)}
    return model, [*segments, segment]


def whole_run(meta: dict[str, Any], segments: list[dict[str, Any]], wall_seconds: float) -> dict[str, Any]:
    """
    The metadata of a whole run from that of its last invocation and its segments: the first segment's start, the
    commit of each segment (``commits``; ``commit`` the first's), and the wall time summed over the invocations (each
    earlier one counted by its training time, the last one whole).

    :param meta: the last invocation's metadata (``examples.records.run_metadata()``)
    :param segments: the run's segments, from :func:`train_offline`
    :param wall_seconds: the last invocation's wall time
    :return: the run's metadata, with ``segments``
    """
    earlier = sum(segment["train_seconds"] for segment in segments[:-1])
    return {
        **meta,
        "commit": segments[0]["commit"],
        "commits": [segment["commit"] for segment in segments],
        "started": segments[0]["started"],
        "wall_seconds": round(earlier + wall_seconds, 1),
        "segments": segments,
    }


def remove_checkpoint(directory: Path) -> None:
    """
    Remove a finished run's checkpoint folder (and ``checkpoints/`` when it is left empty).

    :param directory: the run's checkpoint folder
    """
    shutil.rmtree(directory, ignore_errors=True)
    if directory.parent.name == "checkpoints" and directory.parent.is_dir() and not any(directory.parent.iterdir()):
        directory.parent.rmdir()
