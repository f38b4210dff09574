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

Each row is one model timed after a warm-up of 100 steps (which builds the explorer and does its first refresh).
"""

import time
from typing import Any

from benchmarks.helpers import SEED, Budget, table

ENV_ID = "CRAR/KeyMaze-v0"
WARMUP_STEPS = 100


def acting_cost(buffer_size: int, steps: int, device: str = "cpu") -> list[dict[str, Any]]:
    """
    Time ``steps`` environment steps of acting, with and without novelty exploration, on a full buffer.

    :param buffer_size: the replay buffer's size (filled with random transitions before timing)
    :param steps: environment steps timed per mode
    :param device: the models' device
    :return: one row per mode: ``{"mode", "buffer", "device", "us_per_step"}``
    """
    from sb3_crar import CRAR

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
    rows = []
    for mode in ("epsilon", "novelty"):
        settings: dict[str, Any] = (
            {"exploration": "novelty", "exploration_kwargs": {"episode_fraction": 1.0}} if mode == "novelty" else {}
        )
        model = CRAR("CnnPolicy", ENV_ID, learning_starts=0, **common, **settings)
        model.replay_buffer = filled.replay_buffer
        model.learn(WARMUP_STEPS)
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        elapsed = time.perf_counter() - start
        rows.append({"mode": mode, "buffer": buffer_size, "device": str(model.device), "us_per_step": 1e6 * elapsed / steps})
    return rows


def bench_exploration(budget: Budget, device: str = "cpu") -> dict[str, Any]:
    """
    :param budget: ``explore_buffers`` and ``explore_steps``
    :param device: the models' device
    :return: the section of the results
    """
    rows = [row for size in budget.explore_buffers for row in acting_cost(size, budget.explore_steps, device)]
    cost = {(row["mode"], row["buffer"]): row["us_per_step"] for row in rows}
    small, large = min(budget.explore_buffers), max(budget.explore_buffers)
    return {
        "env": ENV_ID,
        "timed_steps": budget.explore_steps,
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
        f"{section['env']}, {section['timed_steps']} environment steps of acting per row (no gradient step), on a replay "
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
