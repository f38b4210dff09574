"""
The cost of an environment step with ``exploration="novelty"`` (beyond the paper), against the same step with the
usual policy, at two replay buffer sizes: the novelty planner's memory is bounded by its settings, so its cost should
not grow with the buffer.

On the key maze (48x48 images, 4 actions, CnnPolicy with a 3-D abstract state), the buffer filled with random
transitions first, then ``learn()`` with no gradient step (``gradient_steps=0``), so that only acting is timed:

- ``epsilon``: the usual policy at every step (planning depth 1, ``exploration_rate`` 0, so every step plans);
- ``novelty``: every episode explores (``episode_fraction=1``), with the default settings otherwise (depth 3, i.e.
  64 predicted states a step, against 1000 states of the buffer plus the episode's; a refresh of the planner's copy and
  sample every 1000 environment steps, inside the timed steps when there are that many).

Each row is one model, warmed up by 100 steps (which build the explorer and do its first refresh), then timed in
:data:`ROUNDS` rounds of the budget's steps; the four models (two modes at two sizes) take their rounds in turn, so
that a change of the machine's speed during the benchmark falls on all of them, and a row reports the median round.
"""

import statistics
import time
from typing import Any

from benchmarks.helpers import SEED, Budget, table

ENV_ID = "CRAR/KeyMaze-v0"
WARMUP_STEPS = 100
#: Timed rounds per model (the row is their median).
ROUNDS = 3
MODES = ("epsilon", "novelty")


def acting_cost(buffer_sizes: tuple[int, ...], steps: int, device: str = "cpu") -> list[dict[str, Any]]:
    """
    Time ``steps`` environment steps of acting, with and without novelty exploration, on a full buffer of each size,
    in :data:`ROUNDS` interleaved rounds.

    :param buffer_sizes: the replay buffer sizes (each filled with random transitions before timing)
    :param steps: environment steps timed per round and model
    :param device: the models' device
    :return: one row per size and mode: ``{"mode", "buffer", "device", "us_per_step", "rounds_us_per_step"}``, the
        first the median of the rounds
    """
    from sb3_crar import CRAR

    models: dict[tuple[str, int], CRAR] = {}
    for buffer_size in buffer_sizes:
        common: dict[str, Any] = dict(
            buffer_size=buffer_size,
            gradient_steps=0,
            planning_depth=1,
            exploration_initial_eps=0.0,
            exploration_final_eps=0.0,
            seed=SEED,
            device=device,
        )
        filled = CRAR("CnnPolicy", ENV_ID, learning_starts=buffer_size, **common)
        filled.learn(buffer_size)  # random actions until learning_starts: a full buffer of random transitions
        for mode in MODES:
            settings: dict[str, Any] = (
                {"exploration": "novelty", "exploration_kwargs": {"episode_fraction": 1.0}} if mode == "novelty" else {}
            )
            model = CRAR("CnnPolicy", ENV_ID, learning_starts=0, **common, **settings)
            model.replay_buffer = filled.replay_buffer
            model.learn(WARMUP_STEPS)
            models[mode, buffer_size] = model
    rounds: dict[tuple[str, int], list[float]] = {key: [] for key in models}
    for _ in range(ROUNDS):
        for key, model in models.items():
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rounds[key].append(1e6 * (time.perf_counter() - start) / steps)
    return [
        {
            "mode": mode,
            "buffer": size,
            "device": str(models[mode, size].device),
            "us_per_step": statistics.median(rounds[mode, size]),
            "rounds_us_per_step": rounds[mode, size],
        }
        for mode, size in models
    ]


def bench_exploration(budget: Budget, device: str = "cpu") -> dict[str, Any]:
    """
    :param budget: ``explore_buffers`` and ``explore_steps``
    :param device: the models' device
    :return: the section of the results
    """
    rows = acting_cost(budget.explore_buffers, budget.explore_steps, device)
    cost = {(row["mode"], row["buffer"]): row["us_per_step"] for row in rows}
    small, large = min(budget.explore_buffers), max(budget.explore_buffers)
    return {
        "env": ENV_ID,
        "timed_steps": budget.explore_steps,
        "rounds": ROUNDS,
        "rows": rows,
        # per step, novelty over the usual policy at each size, and the novelty step at the largest buffer over the
        # smallest (1: the cost does not grow with the buffer)
        "novelty_over_epsilon": {str(size): cost["novelty", size] / cost["epsilon", size] for size in budget.explore_buffers},
        "novelty_large_over_small": cost["novelty", large] / cost["novelty", small],
    }


def markdown_exploration(section: dict[str, Any]) -> list[str]:
    """
    The exploration section of the report.

    :param section: what :func:`bench_exploration` returned
    :return: Markdown lines
    """
    sizes = sorted({row["buffer"] for row in section["rows"]})
    cost = {(row["mode"], row["buffer"]): row["us_per_step"] for row in section["rows"]}
    lines = [
        '## 5. Acting with `exploration="novelty"`',
        "",
        f"{section['env']}, the median of {section.get('rounds', 1)} interleaved rounds of {section['timed_steps']} "
        "environment steps of acting per row (no gradient step), on a replay "
        "buffer full of random transitions; `epsilon`: planning depth 1 at every step; `novelty`: every episode "
        "explores (depth 3, 1000 known states of the buffer, a refresh every 1000 steps):",
        "",
    ]
    columns = [("buffer", "r"), ("usual policy, µs / step", "r"), ("novelty, µs / step", "r"), ("novelty / usual", "r")]
    body = [
        [
            str(size),
            f"{cost['epsilon', size]:.0f}",
            f"{cost['novelty', size]:.0f}",
            f"{section['novelty_over_epsilon'][str(size)]:.2f}",
        ]
        for size in sizes
    ]
    lines += table(columns, body)
    lines += [
        "",
        f"Novelty step at a buffer of {sizes[-1]} over one of {sizes[0]}: {section['novelty_large_over_small']:.2f} "
        "(1: bounded by the settings, not by the buffer).",
    ]
    return lines
