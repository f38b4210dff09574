"""
The novelty search's distances at wide abstract states: one search of :func:`sb3_crar.exploration.novelty_plan`
(MiniGrid's 7 actions, depth 3: levels of 7, 49 and 343 predicted states) against ``2 × memory_size`` = 2000 known
states and with 1000 observed transitions, per feature count, with the exact pairwise differences alone (what every
width used before) and with the fast ranking of :func:`~sb3_crar.exploration.squared_distances` first, at every
width: the search uses the second from :data:`~sb3_crar.exploration.FAST_DISTANCE_FEATURES` features on, the first
below.

Both run in this process on the same inputs, the two ways alternating round by round (so that a change of the
machine's load reaches both), 1 torch thread; a row reports the median round, and whether the two ways chose the
same actions and gave the same novelties bit for bit. The transition model adds a fixed random step per action (the distances'
cost does not depend on what predicts the states). Writes ``benchmarks/results/distances.{json,md}``::

    python -m benchmarks.distances
"""

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any
from unittest import mock

import torch as th

from benchmarks.helpers import SEED, machine_description, table
from examples.records import run_metadata

ROOT = Path(__file__).resolve().parents[1]
#: DoorKey's search: MiniGrid's 7 actions, the option's default depth 3, memory_size 1000.
N_ACTIONS, DEPTH, KNOWN, OBSERVED = 7, 3, 2000, 1000
FEATURES = (8, 16, 32, 64, 128, 512)


class ShiftModel:
    """x' = x + δ_a: a fixed random step per action, the novelty planner's model at a cost negligible beside the
    distances'."""

    def __init__(self, features: int, generator: th.Generator):
        self.n_actions = N_ACTIONS
        self.steps = th.randn(N_ACTIONS, features, generator=generator)

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return x + self.steps[actions]


def search_cost(features: int, rounds: int, searches: int) -> dict[str, Any]:
    """
    Time one novelty search at ``features`` features, exact and fast alternating.

    :param features: the abstract state's width
    :param rounds: alternating rounds per way
    :param searches: searches timed per round
    :return: the median milliseconds per search of each way, every round's, and whether the two ways agree
    """
    from sb3_crar import exploration

    generator = th.Generator().manual_seed(SEED + features)
    model = ShiftModel(features, generator)
    known = th.randn(KNOWN, features, generator=generator)
    # the episode's real moves: from known states, so that the search meets some of them
    observed = exploration.ObservedTransitions(
        known[:OBSERVED], th.randint(0, N_ACTIONS, (OBSERVED,), generator=generator), th.randn(OBSERVED, features)
    )
    root = known[:1].clone()
    ways = {"exact": 10**9, "fast": 1}  # the width from which each way ranks by the fast distances first

    def search(way: str) -> tuple[th.Tensor, th.Tensor]:
        with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", ways[way]):
            return exploration.novelty_plan(model, root, known, DEPTH, observed=observed)

    results = {way: search(way) for way in ways}  # also the warm-up
    times: dict[str, list[float]] = {way: [] for way in ways}
    for _ in range(rounds):
        for way in ways:
            start = time.perf_counter()
            for _ in range(searches):
                search(way)
            times[way].append(1e3 * (time.perf_counter() - start) / searches)
    (action_e, scores_e), (action_f, scores_f) = results["exact"], results["fast"]
    median = {way: statistics.median(values) for way, values in times.items()}
    return {
        "features": features,
        "ms_per_search": median,
        "rounds_ms_per_search": times,
        "exact_over_fast": median["exact"] / median["fast"],
        "same_actions": bool(th.equal(action_e, action_f)),
        "same_novelties": bool(th.equal(scores_e, scores_f)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per way and width")
    parser.add_argument("--searches", type=int, default=5, help="searches timed per round")
    parser.add_argument("--output-dir", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    th.set_num_threads(1)
    meta = run_metadata() | {"machine": machine_description()}
    start = time.perf_counter()
    rows = [search_cost(features, args.rounds, args.searches) for features in FEATURES]
    meta["wall_seconds"] = time.perf_counter() - start
    from sb3_crar.exploration import FAST_DISTANCE_FEATURES

    result = {"meta": meta, "fast_distance_features": FAST_DISTANCE_FEATURES, "rows": rows}
    args.output_dir.mkdir(parents=True, exist_ok=True)
    (args.output_dir / "distances.json").write_text(json.dumps(result, indent=2) + "\n")
    machine = meta["machine"]
    lines = [
        "# The novelty search's distances: exact pairwise differences against the fast ranking first",
        "",
        f"- Command: `{' '.join(meta['argv'])}`, commit `{meta['commit']}`, {meta['started']}",
        f"- Machine: {machine['cpu']}, {machine['torch_threads']} torch thread, load average at start "
        f"{machine['load_average_at_start']}",
        f"- One search of `novelty_plan`: {N_ACTIONS} actions, depth {DEPTH}, {KNOWN} known states, {OBSERVED} observed "
        f"transitions; median of {args.rounds} alternating rounds of {args.searches} searches. `novelty_plan` ranks by "
        f"the fast distances first from {FAST_DISTANCE_FEATURES} features on (`FAST_DISTANCE_FEATURES`).",
        "",
    ]
    columns = [
        ("features", "r"),
        ("exact, ms / search", "r"),
        ("fast ranking first, ms / search", "r"),
        ("exact / fast", "r"),
        ("same actions and novelties", "l"),
        ("the search uses", "l"),
    ]
    cells = [
        [
            str(row["features"]),
            f"{row['ms_per_search']['exact']:.1f}",
            f"{row['ms_per_search']['fast']:.1f}",
            f"{row['exact_over_fast']:.2f}",
            "yes" if row["same_actions"] and row["same_novelties"] else "no",
            "fast" if row["features"] >= FAST_DISTANCE_FEATURES else "exact",
        ]
        for row in rows
    ]
    lines += table(columns, cells)
    (args.output_dir / "distances.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
