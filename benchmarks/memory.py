"""
Replay buffer memory for 2·10^5 key-maze transitions: logical size (``nbytes``) and resident size after filling it,
with and without ``optimize_memory_usage``; and whether CRAR accepts ``optimize_memory_usage=True``.
"""

import gc
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from benchmarks.helpers import GIB, SEED, Budget, resident_bytes, table
from sb3_crar import CRAR

FULL_BUFFER_TRANSITIONS = 200_000


def buffer_arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    """
    The numpy arrays of a replay buffer.

    :param buffer: the buffer
    :return: name -> array
    """
    return {name: value for name, value in vars(buffer).items() if isinstance(value, np.ndarray)}


def buffer_memory(n_transitions: int, optimize_memory_usage: bool) -> dict[str, Any]:
    """
    Logical (``nbytes``) and resident size of a key-maze replay buffer of ``n_transitions`` transitions, the resident
    size measured after filling every array with random data in chunks.

    :param n_transitions: buffer size
    :param optimize_memory_usage: SB3's memory-efficient variant (next observations not stored)
    :return: the measurements, in bytes
    """
    obs_space = spaces.Box(0, 255, (1, 48, 48), np.uint8)
    chunk = 5000
    rng = np.random.default_rng(SEED)
    # random data made before the baseline, so that no temporary array inflates the resident size
    scratch: dict[np.dtype, np.ndarray] = {
        np.dtype(np.uint8): rng.integers(0, 256, size=(chunk, 1, *obs_space.shape), dtype=np.uint8),
        np.dtype(np.int64): rng.integers(0, 4, size=(chunk, 1, 1), dtype=np.int64),
        np.dtype(np.float32): rng.random((chunk, 1), dtype=np.float32),
    }
    gc.collect()
    before = resident_bytes()
    buffer = ReplayBuffer(
        n_transitions,
        obs_space,
        spaces.Discrete(4),
        device="cpu",
        n_envs=1,
        optimize_memory_usage=optimize_memory_usage,
        handle_timeout_termination=not optimize_memory_usage,
    )
    arrays = buffer_arrays(buffer)
    allocated = resident_bytes()
    for array in arrays.values():
        source = scratch[array.dtype].reshape(chunk, *array.shape[1:])
        for start in range(0, array.shape[0], chunk):
            part = array[start : start + chunk]
            part[...] = source[: part.shape[0]]
    filled = resident_bytes()
    result = {
        "transitions": n_transitions,
        "optimize_memory_usage": optimize_memory_usage,
        "arrays_nbytes": {name: int(array.nbytes) for name, array in arrays.items()},
        "nbytes": int(sum(array.nbytes for array in arrays.values())),
        "resident_after_construction": allocated - before,
        "resident_after_fill": filled - before,
    }
    del buffer, arrays, scratch
    gc.collect()
    return result


def crar_accepts_optimize_memory_usage(device: str = "cpu") -> dict[str, Any]:
    """
    Try CRAR with ``optimize_memory_usage=True`` (and ``handle_timeout_termination=False``) and a tiny ``learn()``.

    :param device: the model's device
    :return: ``{"accepted": bool, "error": str | None, "device": str}``
    """
    try:
        model = CRAR(
            "CnnPolicy",
            "CRAR/KeyMaze-v0",
            buffer_size=50,
            learning_starts=20,
            batch_size=4,
            optimize_memory_usage=True,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
            policy_kwargs=dict(latent_channels=3),
            seed=SEED,
            device=device,
        )
        model.learn(22)
        ok = bool(getattr(model.replay_buffer, "optimize_memory_usage", False)) and model._n_updates > 0
        reason = None if ok else "buffer not in optimize_memory_usage mode or no update"
        return {"accepted": ok, "error": reason, "device": str(model.device)}
    except (ValueError, NotImplementedError) as error:  # a refusal of the setting (any other error is a bug)
        return {"accepted": False, "error": f"{type(error).__name__}: {error}", "device": device}


def bench_memory(budget: Budget, device: str = "cpu") -> dict[str, Any]:
    """
    Replay buffer memory for 2·10^5 key-maze transitions (measured on ``budget.buffer_transitions`` and scaled
    linearly when smaller), with and without ``optimize_memory_usage``.

    :param budget: sizes of the run
    :param device: the device of the CRAR model that tries ``optimize_memory_usage`` (the buffers are NumPy arrays)
    :return: the section of the results
    """
    scale = FULL_BUFFER_TRANSITIONS / budget.buffer_transitions
    rows = []
    for optimize in [False, True]:
        measured = buffer_memory(budget.buffer_transitions, optimize)
        rows.append(
            {
                **measured,
                "extrapolated": scale != 1.0,
                "nbytes_200k": int(measured["nbytes"] * scale),
                "resident_200k": int(measured["resident_after_fill"] * scale),
            }
        )
    return {
        "target_transitions": FULL_BUFFER_TRANSITIONS,
        "measured_transitions": budget.buffer_transitions,
        "note": (
            "measured at the full size"
            if scale == 1.0
            else f"measured on {budget.buffer_transitions} transitions and scaled x{scale:g} to {FULL_BUFFER_TRANSITIONS}"
        ),
        "rows": rows,
        "crar_optimize_memory_usage": crar_accepts_optimize_memory_usage(device),
    }


def markdown_memory(section: dict[str, Any]) -> list[str]:
    """
    The memory section of the report.

    :param section: what :func:`bench_memory` returned
    :return: Markdown lines
    """
    lines = [
        f"## 4. Replay buffer for {section['target_transitions']} key-maze transitions (obs 1x48x48 uint8)",
        "",
        f"SB3 `ReplayBuffer`, {section['note']}. Resident: RSS increase after filling every array with random data.",
        "",
    ]
    columns = [("optimize_memory_usage", "l"), ("nbytes (GiB)", "r"), ("resident after construction (MiB, measured)", "r")]
    columns += [("resident after fill (GiB)", "r")]
    rows = [
        [
            str(r["optimize_memory_usage"]),
            f"{r['nbytes_200k'] / GIB:.3f}",
            f"{r['resident_after_construction'] / 2**20:.1f}",
            f"{r['resident_200k'] / GIB:.3f}",
        ]
        for r in section["rows"]
    ]
    accepts = section["crar_optimize_memory_usage"]
    return [
        *lines,
        *table(columns, rows),
        "",
        "CRAR with `optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)`: "
        + ("accepted (tiny learn ran)." if accepts["accepted"] else f"NOT accepted: {accepts['error']}"),
    ]
