"""
What the benchmark's sections share: the run's sizes (:class:`Budget`), the machine description, timing and FLOP
helpers, and the Markdown table writer.
"""

import os
import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import torch as th
from torch.utils.flop_counter import FlopCounterMode

from examples.records import machine

SEED = 0
BATCH_SIZE = 32
GIB = 1024**3
T = TypeVar("T")


@dataclass
class Budget:
    """
    Sizes of the run.

    :param buffer_fill: random transitions put into each replay buffer before timing ``train()``
    :param step_warmup: gradient steps run before timing (at least one ``train(gradient_steps=step_k)`` call)
    :param step_k: gradient steps per timed ``train()`` call
    :param step_rounds: timed calls per configuration (round-robin over configurations)
    :param separate_envs: environments on which ``loss_mode="separate"`` (several times slower) is timed too
    :param plan_repeats: minimum timed calls per planning configuration (batched planner and ``policy.predict``)
    :param plan_min_time_s: cheap planning configurations are repeated until this many seconds are spent
    :param measure_predict: also time ``policy.predict`` (numpy in, numpy out)
    :param recursive_repeats: timed calls per planning configuration (recursive planner)
    :param recursive_max_obs: the recursive planner handles one observation at a time, so its latency per action is
        measured on at most this many of the observations
    :param env_steps: environment steps per timed run (random actions)
    :param env_rounds: timed runs per environment
    :param learn_starts: ``learning_starts`` of the ``learn()`` throughput run
    :param learn_steps: environment steps timed after ``learning_starts`` (one gradient step each)
    :param buffer_transitions: transitions of the buffer whose resident memory is measured
    :param explore_buffers: the replay buffer sizes at which the cost of a step of ``exploration="novelty"`` is timed
    :param explore_steps: environment steps timed per configuration (no gradient step)
    """

    buffer_fill: int
    step_warmup: int
    step_k: int
    step_rounds: int
    separate_envs: tuple[str, ...]
    plan_repeats: int
    plan_min_time_s: float
    measure_predict: bool
    recursive_repeats: int
    recursive_max_obs: int
    env_steps: int
    env_rounds: int
    learn_starts: int
    learn_steps: int
    buffer_transitions: int
    explore_buffers: tuple[int, ...]
    explore_steps: int


def _read_first(path: str, key: str) -> str | None:
    """
    The value of the first ``key: value`` line of a ``/proc`` file.

    :param path: file to read
    :param key: the key (before the colon)
    :return: the value, or None if the file or key is missing
    """
    try:
        with open(path) as handle:
            for line in handle:
                name, _, value = line.partition(":")
                if name.strip() == key:
                    return value.strip()
    except OSError:
        return None
    return None


def machine_description() -> dict[str, Any]:
    """
    Describe the machine: CPU model, core count, memory, OS, Python, library versions (what every result file of the
    examples records, :func:`examples.records.machine`) and the load at start.

    :return: a JSON-serialisable description
    """
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        **machine(),
        "memory_total": _read_first("/proc/meminfo", "MemTotal"),
        "load_average_at_start": None if load is None else [round(v, 2) for v in load],
    }


def resident_bytes() -> int:
    """
    Current resident set size of this process (``VmRSS`` of ``/proc/self/status``; the peak from
    ``resource.getrusage`` where ``/proc`` is missing).

    :return: bytes
    """
    value = _read_first("/proc/self/status", "VmRSS")
    if value is not None:
        return int(value.split()[0]) * 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024


def synchronize() -> None:
    """
    Wait for the work queued on the GPU (CUDA runs its kernels asynchronously), so that a timing covers it; nothing
    where CUDA is not in use (a run on the CPU).
    """
    if th.cuda.is_initialized():
        th.cuda.synchronize()


def timed(fn: Callable[[], T]) -> tuple[float, T]:
    """
    Wall time of one call (with a model on a GPU: until its queued work is done, see :func:`synchronize`).

    :param fn: the function to call
    :return: seconds, and what the function returned
    """
    synchronize()
    start = time.perf_counter()
    out = fn()
    synchronize()
    return time.perf_counter() - start, out


def repeat(fn: Callable[[], Any], n: int, min_time_s: float = 0.0) -> list[float]:
    """
    Wall times of at least ``n`` calls, and more until ``min_time_s`` seconds have been spent (cheap calls get more
    samples).

    :param fn: the function to call
    :param n: minimum number of calls
    :param min_time_s: minimum total time
    :return: seconds of each call
    """
    samples: list[float] = []
    while len(samples) < n or sum(samples) < min_time_s:
        samples.append(timed(fn)[0])
    return samples


def count_flops(fn: Callable[[], T]) -> tuple[int, T]:
    """
    Floating-point operations of one call, by ``torch.utils.flop_counter`` (matrix products and convolutions,
    forward and backward): a count that machine load does not disturb.

    :param fn: the function to call
    :return: the FLOP count, and what the function returned
    """
    with FlopCounterMode(display=False) as counter:
        out = fn()
    return int(counter.get_total_flops()), out


def median_ms(samples: list[float], per: int = 1) -> float:
    """
    Median of timings, in milliseconds per unit.

    :param samples: timings in seconds
    :param per: number of units (gradient steps, actions, ...) each timing covers
    :return: milliseconds per unit
    """
    return 1000.0 * statistics.median(samples) / per


def fmt(value: float | None, digits: int = 2) -> str:
    """
    A number for a table cell.

    :param value: the number (None: not measured)
    :param digits: digits after the decimal point
    :return: the cell, ``-`` for None
    """
    return "-" if value is None else f"{value:.{digits}f}"


def table(columns: Sequence[tuple[str, str]], rows: Sequence[Sequence[str]]) -> list[str]:
    """
    A Markdown table.

    :param columns: ``(title, align)`` per column, ``align`` ``"l"`` (left) or ``"r"`` (right)
    :param rows: the cells of each row, already formatted
    :return: the table's lines
    """
    lines = ["| " + " | ".join(title for title, _ in columns) + " |"]
    lines.append("|" + "".join("---:|" if align == "r" else "---|" for _, align in columns))
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines
