"""
One source for every number (issue #31): the README's Results table and the summary tables of docs/results.md
against the committed result files under ``results/``.

For each README row (found by the prefix of its first cell) the mapping below lists where each number of its "ours"
cell comes from: a file, a path into its JSON and the format the README prints it in (digits, the "[low, high]"
interval, the minus sign). The test builds each number's text from the file, finds it in the cell and removes it;
after the numbers and the row's allowed phrases (labels and settings that are no result, e.g. "D = 1") are removed,
no digit may be left, so a number the mapping does not account for fails as a wrong one does. The seeds cell is the
count of seeds in the files (CRAR / baselines; "one seed" for single runs) and the length cell the run length in
steps and as a share of the paper's. The docs tables are mapped cell by cell, in the same way.
"""

from __future__ import annotations

import functools
import json
import math
import re
import subprocess
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS_DOC = ROOT / "docs" / "results.md"

#: The minus sign the README and the docs write (U+2212); some cells write ASCII "-", their entries say so.
MINUS = "−"
HYPHEN = "-"
CELL_SEPARATOR = re.compile(r"(?<!\\)\|")

#: The paper's training lengths (François-Lavet et al., 2019), in the steps the README's length column counts: the
#: catcher's 50k environment steps, the simple maze's and the exploration run's 100k gradient steps, the key maze's
#: 250 epochs of 2000 gradient steps.
PAPER_STEPS = {"catcher": 50_000, "simple_maze": 100_000, "key_maze": 250 * 2000, "exploration": 100_000}


# ----------------------------------------------------------------------------------------------------------------
# reading the result files and writing their numbers as the tables do


@functools.cache
def load(file: str) -> Any:
    """The JSON of ``file`` (a path from the repository's root), read once."""
    return json.loads((ROOT / file).read_text(encoding="utf-8"))


@functools.cache
def docs_text(name: str) -> str:
    """``docs/<name>`` with its whitespace runs made single spaces, as a sentence is searched for in it."""
    return " ".join((ROOT / "docs" / name).read_text(encoding="utf-8").split())


def goals_reached(entry: dict[str, Any]) -> list[int]:
    """An agent's goal-reaching training episodes per seed, from a MiniGrid summary's ``training_goal`` ("n/episodes")."""
    return [int(goal.split("/")[0]) for goal in entry["training_goal"]]


def lookup(file: str, path: str) -> Any:
    """
    The value at ``path`` in ``file``'s JSON: "a/b/0/c" walks keys, and list indices as integers; in a list, a step
    "key=value" picks the one element whose ``key`` is ``value`` (e.g. "rows/label=DQN Catcher-v0").
    """
    value = load(file)
    for key in path.split("/"):
        if isinstance(value, list) and "=" in key:
            name, wanted = key.split("=", 1)
            matches = [element for element in value if str(element.get(name)) == wanted]
            assert len(matches) == 1, f"{file}: {len(matches)} elements of {path!r} with {name} = {wanted!r}"
            value = matches[0]
        else:
            value = value[int(key)] if isinstance(value, list) else value[key]
    return value


def written(value: float, fmt: str, minus: str = MINUS) -> str:
    """
    ``value`` as the tables write it: ``fmt`` is a format spec (".3f", "d"), or "k" (steps in thousands: 12500 ->
    "12.5k") or "%" (a fraction as a percentage: 0.1 -> "10 %"); negative numbers with ``minus``.
    """
    if fmt == "k":
        text = f"{value / 1000:g}k"
    elif fmt == "%":
        text = f"{value * 100:g} %"
    else:
        text = format(value, fmt)
    return text.replace("-", minus)


class Source(ABC):
    """Where one number of a cell comes from; ``text()`` is that number as the cell must print it."""

    @abstractmethod
    def text(self) -> str:
        """:return: the number as the cell prints it"""

    @abstractmethod
    def where(self) -> str:
        """:return: the file and path it comes from, for error messages"""


@dataclass(frozen=True)
class Num(Source):
    """The number at ``path`` of ``file``, formatted with ``fmt``; with ``ci``, followed by " [low, high]" from that
    path; the whole put into ``template`` (its "{}"), which can hold the label the number goes with."""

    file: str
    path: str
    fmt: str = ".3f"
    ci: str | None = None
    minus: str = MINUS
    template: str = "{}"

    def text(self) -> str:
        text = written(lookup(self.file, self.path), self.fmt, self.minus)
        if self.ci is not None:
            low, high = lookup(self.file, self.ci)
            text += f" [{written(low, self.fmt, self.minus)}, {written(high, self.fmt, self.minus)}]"
        return self.template.format(text)

    def where(self) -> str:
        return f"{self.file}: {self.path}" + (f" and {self.ci}" if self.ci else "")


@dataclass(frozen=True)
class PerSeed(Source):
    """The per-seed list at ``path``, each value formatted with ``fmt``, joined with " / ", or "<value> in each"
    where all are equal and ``in_each`` is set."""

    file: str
    path: str
    fmt: str = ".3f"
    minus: str = MINUS
    in_each: bool = False

    def text(self) -> str:
        values = [written(value, self.fmt, self.minus) for value in lookup(self.file, self.path)]
        if self.in_each and len(set(values)) == 1:
            return f"{values[0]} in each"
        return " / ".join(values)

    def where(self) -> str:
        return f"{self.file}: {self.path} (per seed)"


@dataclass(frozen=True)
class Derived(Source):
    """A number the files hold only in parts (e.g. a count over the seeds' run files): ``compute`` writes it."""

    description: str
    compute: Callable[[], str] = field(compare=False)

    def text(self) -> str:
        return self.compute()

    def where(self) -> str:
        return self.description


def mean(file: str, base: str, fmt: str = ".3f", minus: str = MINUS, template: str = "{}") -> Num:
    """The mean over seeds at ``base`` with its 95 % interval (``base/mean``, ``base/mean_ci``)."""
    return Num(file, f"{base}/mean", fmt, f"{base}/mean_ci", minus, template)


def iqm(file: str, base: str, fmt: str = ".2f", minus: str = MINUS, template: str = "{}") -> Num:
    """The interquartile mean over seeds at ``base`` with its 95 % interval (``base/iqm``, ``base/iqm_ci``)."""
    return Num(file, f"{base}/iqm", fmt, f"{base}/iqm_ci", minus, template)


def seed_count(file: str, path: str) -> int:
    """How many seeds ``path`` of ``file`` lists: the length of a list of seeds, 1 for a single run's ``seed``."""
    seeds = lookup(file, path)
    return len(seeds) if isinstance(seeds, list) else 1


@dataclass(frozen=True)
class Seeds(Source):
    """The seed count of ``path`` (``listed``: with the seeds, "5 (0, 1, 2, 3, 4)")."""

    file: str
    path: str
    listed: bool = False

    def text(self) -> str:
        count = str(seed_count(self.file, self.path))
        if self.listed:
            count += " (" + ", ".join(str(seed) for seed in lookup(self.file, self.path)) + ")"
        return count

    def where(self) -> str:
        return f"{self.file}: {self.path} (seeds)"


# ----------------------------------------------------------------------------------------------------------------
# the result files

CATCHER = "results/catcher.json"
CATCHER_15K = "results/catcher_15k/summary.json"
MAZE_QUICK = "results/simple_maze_quick_summary/summary.json"
MAZE_INTERPRETABILITY = "results/simple_maze_quick_interpretability/summary.json"
MAZE_100K = "results/simple_maze_100k_summary/summary.json"
KEY_MAZE_50K = "results/key_maze_50k/summary.json"
TRANSFER = "results/transfer/summary.json"
EXPLORATION = "results/exploration/summary.json"
EXPLORATION_RUN = "results/exploration/runs/crar_seed0.json"
EXPLORATION_100K = "results/exploration_100k/summary.json"
EXPLORATION_100K_RUN = "results/exploration_100k/runs/crar_seed0.json"
EMPTY_5X5 = "results/minigrid/Empty-5x5/summary.json"
EMPTY_8X8 = "results/minigrid/Empty-8x8/summary.json"
DOORKEY_5X5 = "results/minigrid/DoorKey-5x5/summary.json"
#: The option with ``random_ties=True`` (its default since), on DoorKey-5x5.
DOORKEY_TIES = "results/minigrid_random_ties/DoorKey-5x5/summary.json"
STOPGRAD_CATCHER = "results/stop_gradient/catcher_15k_stopgrad.json"
DEFAULT_CATCHER = "results/stop_gradient/catcher_15k.json"
STOPGRAD_MAZE = "results/stop_gradient/simple_maze_quick_stopgrad/results.json"
DEFAULT_MAZE = "results/stop_gradient/simple_maze_quick/results.json"
MAZE_SEED0 = "results/simple_maze_quick/results.json"
KEY_MAZE_14K = "results/key_maze/summary.json"
BENCH = "benchmarks/results/bench.json"
ONLINE = "results/exploration_online/summary.json"
#: MiniGrid KeyCorridorS3R1 (issue 30's harder task), the same four agents as DoorKey-5x5, seeds as they land.
KEYCORRIDOR = "results/minigrid/KeyCorridorS3R1/summary.json"
ONLINE_TIES = "results/exploration_online_random_ties/summary.json"
#: The DoorKey-5x5 diagnosis (issue 30): DQN on the shared encoder with SB3's DQN's choices, one at a time and all
#: together, then SB3's DQN itself; (label, algo, summary) per row of the docs table, the folder as its flags.
DOORKEY_DIAGNOSIS = (
    ("CRAR's choices (the table above)", "dqn", DOORKEY_5X5),
    ("`--dqn-optimizer sb3`", "dqn", "results/minigrid_dqn_optimizer_sb3/DoorKey-5x5/summary.json"),
    ("`--dqn-q-head linear`, one seed", "dqn", "results/minigrid_dqn_q_head_linear/DoorKey-5x5/summary.json"),
    (
        "SB3's DQN's encoder choices alone (CRAR's Q head and optimizer), one seed",
        "dqn",
        "results/minigrid_dqn_sb3_encoder/DoorKey-5x5/summary.json",
    ),
    ("all of SB3's DQN's choices, 512 features", "dqn", "results/minigrid_dqn_all_sb3/DoorKey-5x5/summary.json"),
    ("SB3's DQN itself (`--algo dqn_sb3`)", "dqn_sb3", "results/minigrid_dqn_sb3/DoorKey-5x5/summary.json"),
)

#: The third check on DoorKey-5x5 (issue 30): CRAR with SB3's DQN's encoder choices, and the option with the
#: successful episodes replayed more often; (label, algo, summary) per row of the docs table.
CRAR_SB3_ENCODER = "results/minigrid_crar_sb3_encoder/DoorKey-5x5/summary.json"
#: SB3's own DQN on DoorKey-5x5 (its 10 seeds), the README's baseline for the option with SB3's encoder choices.
DQN_SB3 = "results/minigrid_dqn_sb3/DoorKey-5x5/summary.json"
SUCCESS_REPLAY = "results/minigrid_success_replay/DoorKey-5x5/summary.json"
CRAR_CHECKS = (
    ("epsilon-greedy, SB3's DQN's encoder choices, 512 features", "crar", CRAR_SB3_ENCODER),
    ("the option, SB3's DQN's encoder choices, 512 features", "crar_novelty", CRAR_SB3_ENCODER),
    ("the option, `--success-fraction 0.25`", "crar_novelty", SUCCESS_REPLAY),
    ("the option without it (the first table, `random_ties=True`)", "crar_novelty", DOORKEY_TIES),
)

# ----------------------------------------------------------------------------------------------------------------
# the numbers that the files hold only in parts


def catcher_runs() -> list[Any]:
    """The per-seed run files of the catcher's 5-seed set, in the summary's order."""
    return [load(f"results/catcher_15k/runs/{run['file']}") for run in load(CATCHER_15K)["runs"]]


def catch_rate_held() -> str:
    """ "<rate> in every seed from <step> steps on": the greedy catch rate that every seed ends on, and the first
    evaluation from which every seed scores it at every evaluation."""
    histories = [[entry["catch_rate_d0"] for entry in run["history"]] for run in catcher_runs()]
    steps = [entry["timestep"] for entry in catcher_runs()[0]["history"]]
    final = {history[-1] for history in histories}
    assert len(final) == 1, f"the seeds end on different catch rates: {final}"
    rate = final.pop()
    first = min(i for i in range(len(steps)) if all(value == rate for h in histories for value in h[i:]))
    return f"{written(rate, '.3f')} in every seed from {written(steps[first], 'k')} steps on"


def losses_fallen(template: str) -> str:
    """ "<k> of <n>" in ``template``: the loss terms (not the weighted total, ``loss``) whose mean over the last
    logged intervals is below that of the first, the same k in every seed of the catcher's 5-seed set."""
    counts = set()
    for run in catcher_runs():
        terms = {name: ends for name, ends in run["losses"].items() if name != "loss"}
        counts.add((sum(ends["last"] < ends["first"] for ends in terms.values()), len(terms)))
    assert len(counts) == 1, f"the seeds differ in the count of fallen loss terms: {counts}"
    fallen, terms_count = counts.pop()
    return template.format(f"{fallen} of {terms_count}")


def minigrid_solved() -> str:
    """ "solved in <a> and <b> seeds of <n>": the seeds of CRAR and of DQN on Empty-8x8 whose final return is above 0."""
    algos = load(EMPTY_8X8)["algos"]
    solved = [sum(value > 0 for value in algos[algo]["final_return"]["values"]) for algo in ("crar", "dqn")]
    seeds = {len(algos[algo]["final_return"]["values"]) for algo in ("crar", "dqn")}
    assert len(seeds) == 1, f"CRAR and DQN have different seed counts: {seeds}"
    return f"solved in {solved[0]} and {solved[1]} seeds of {seeds.pop()}"


def goal_reached_in(file: str, algos: tuple[str, ...]) -> str:
    """ "reaches the goal in <a> / <b> / ... of <n> / <m> / ... seeds": per algorithm of ``file``, the seeds whose final
    (deterministic) return is above 0."""
    finals = [load(file)["algos"][algo]["final_return"]["values"] for algo in algos]
    reached = " / ".join(str(sum(value > 0 for value in values)) for values in finals)
    return f"reaches the goal in {reached} of {' / '.join(str(len(values)) for values in finals)} seeds"


#: The agents of the DoorKey-5x5 comparison, CRAR with novelty exploration first.
DOORKEY_ALGOS = ("crar_novelty", "crar", "dqn", "ppo_zoo")
#: The agents with KeyCorridorS3R1 runs.
KEYCORRIDOR_ALGOS = DOORKEY_ALGOS


def doorkey_all_zero() -> str:
    """ "<mean> [<low>, <high>] for each of the four, with and without epsilon": where every agent's final return,
    deterministic and with epsilon 0.05, has the same mean and interval."""
    algos = load(DOORKEY_5X5)["algos"]
    texts = {
        mean(DOORKEY_5X5, f"algos/{algo}/{measure}").text()
        for algo in DOORKEY_ALGOS
        for measure in ("final_return", "final_return_epsilon")
    }
    assert len(texts) == 1 and set(algos) == set(DOORKEY_ALGOS), f"the DoorKey agents' final returns differ: {texts}"
    return f"{texts.pop()} for each of the four"


def keycorridor_all_zero() -> str:
    """ "0.000 in every run": where every KeyCorridorS3R1 run of every agent scored 0, deterministic and with
    epsilon 0.05 (the row's wording says so; a run above 0 fails here, to be written otherwise)."""
    algos = load(KEYCORRIDOR)["algos"]
    scores = [
        value for entry in algos.values() for key in ("final_return", "final_return_epsilon") for value in entry[key]["values"]
    ]
    assert set(algos) == set(KEYCORRIDOR_ALGOS) and scores and not any(scores), f"a KeyCorridorS3R1 run scored: {scores}"
    return f"{written(0.0, '.3f')} in every run"


def goal_counts(file: str, algo: str, template: str = "{}") -> Derived:
    """An agent's training episodes that reached the goal, per seed ("reached/episodes", joined with ", ")."""
    path = f"algos/{algo}/training_goal"
    return Derived(f"{file}: {path}", lambda: template.format(", ".join(lookup(file, path))))


def evaluations(values: list[float], steps: list[int], style: str) -> str:
    """One run's returns at the evaluations: "all 0", every value (``style`` "list": "0, 0.955"), or ``style``
    "from": "<return> from <step> on" where the return is 0 up to that evaluation and the same from there on."""
    if not any(values):
        return "all 0"
    if style == "list":
        return ", ".join(f"{round(value, 3):g}" for value in values)
    first = next(i for i, value in enumerate(values) if value)
    assert len(set(values[first:])) == 1, f"the returns change after the first success: {values}"
    return f"{written(values[first], '.3f')} from {written(steps[first], 'k')} on"


def minigrid_evaluations(summary: str, algos: tuple[str, ...], style: str) -> str:
    """The MiniGrid runs' returns at the evaluations, per seed (joined with " / "), from the run files of ``algos``;
    "all 0 in every seed" where no run ever scored."""
    env_id, listed = load(summary)["env_id"], load(summary)["algos"]
    histories = [
        (algo, load(f"results/minigrid/runs/{env_id}/{algo}_seed{seed}.json")["history"])
        for algo in algos
        for seed in listed[algo]["seeds"]
    ]
    runs = [[entry[algo] for entry in history] for algo, history in histories]
    if not any(value for run in runs for value in run):
        return "all 0 in every seed"
    steps = [[entry["timesteps"] for entry in history] for _, history in histories]
    return " / ".join(evaluations(run, run_steps, style) for run, run_steps in zip(runs, steps, strict=True))


# ----------------------------------------------------------------------------------------------------------------
# the README's Results table


@dataclass(frozen=True)
class Length:
    """The length cell: the run's steps (one count, or the phases' counts joined with " + ") and their share of the
    paper's ``paper`` steps (``None``: "not in the paper")."""

    steps: tuple[Num, ...]
    paper: int | None

    def text(self) -> str:
        counts = " + ".join(step.text() for step in self.steps)
        if self.paper is None:
            return f"{counts} steps (not in the paper)"
        shares = [round(100 * lookup(step.file, step.path) / self.paper, 1) for step in self.steps]
        return f"{counts} steps (" + " + ".join(f"{share:g} %" for share in shares) + ")"


@dataclass(frozen=True)
class Row:
    """A README row: the sources of its "ours" cell, the phrases with digits there that are no result, the files'
    seed lists (CRAR first, then the baselines), its length, and the statistic its intervals are of."""

    ours: tuple[Source, ...]
    seeds: tuple[tuple[str, str], ...]
    length: Length
    statistic: str  # "mean", "iqm", "one run" or "per seed" (no interval: each run's number)
    allowed: tuple[str, ...] = ()


def maze_quick(variant: str, measure: str, fmt: str = ".3f") -> Num:
    return mean(MAZE_QUICK, f"variants/{variant}/{measure}", fmt)


def maze_100k(variant: str, measure: str, fmt: str = ".3f") -> Num:
    return Num(MAZE_100K, f"variants/{variant}/{measure}/mean", fmt)


def key_maze(policy: str, measure: str, minus: str = MINUS, template: str = "{}") -> Num:
    return iqm(KEY_MAZE_50K, f"policies/{policy}/{measure}", minus=minus, template=template)


def exploration(file: str, policy: str, measure: str) -> Num:
    return mean(file, f"policies/{policy}/{measure}", ".2f")


def exploration_row(summary: str, run: str) -> tuple[Source, ...]:
    """Fig. 7's cell: top cells in 20 and in 100 steps, the planner against the random walk, and with 10 % random
    actions; the episode length and epsilon from a run file."""
    return (
        exploration(summary, "novelty", "top_cells_20"),
        exploration(summary, "random", "top_cells_20"),
        exploration(summary, "novelty", "top_cells_mean"),
        exploration(summary, "random", "top_cells_mean"),
        exploration(summary, "novelty_epsilon", "top_cells_mean"),
        Num(run, "explore_steps", "d", template="in {} steps"),
        Num(run, "epsilon", "%", template="with {} random actions"),
    )


def minigrid(file: str, algo: str, template: str = "{}") -> Num:
    return mean(file, f"algos/{algo}/final_return", template=template)


MAZE_QUICK_LENGTH = Length((Num(MAZE_QUICK, "gradient_steps", "d"),), PAPER_STEPS["simple_maze"])
MAZE_100K_LENGTH = Length((Num(MAZE_100K, "gradient_steps", "k"),), PAPER_STEPS["simple_maze"])
CATCHER_15K_LENGTH = Length((Num(CATCHER_15K, "timesteps", "k"),), PAPER_STEPS["catcher"])
KEY_MAZE_LENGTH = Length((Num(KEY_MAZE_50K, "settings/gradient_steps", "k"),), PAPER_STEPS["key_maze"])
KEY_MAZE_SEEDS = ((KEY_MAZE_50K, "policies/crar_D1/seeds"), (KEY_MAZE_50K, "policies/ddqn/seeds"))

#: README row label prefix -> the row's sources.
README_ROWS: dict[str, Row] = {
    "Catcher: the greedy policy catches the ball": Row(
        ours=(
            Num(CATCHER, "catch_rate_d0"),
            Num(CATCHER, "catch_rate_d1", template="D = 1: {}"),
            Num(CATCHER, "eval_episodes", "d", template="{} episodes"),
        ),
        seeds=((CATCHER, "seed"),),
        length=Length((Num(CATCHER, "timesteps", "k"),), PAPER_STEPS["catcher"]),
        statistic="one run",
    ),
    "Catcher, the same over seeds": Row(
        ours=(
            mean(CATCHER_15K, "measures/catch_rate_d0"),
            Num(CATCHER_15K, "measures/catch_rate_d1/mean", template="D = 1: {}"),
            Derived("results/catcher_15k/runs/*.json: history/*/catch_rate_d0", catch_rate_held),
        ),
        seeds=((CATCHER_15K, "seeds"),),
        length=CATCHER_15K_LENGTH,
        statistic="mean",
    ),
    "Fig. 5: all losses fall together": Row(
        ours=(
            Derived(
                "results/catcher_15k/runs/*.json: losses/*/first and last",
                functools.partial(losses_fallen, "{} terms fall in every seed"),
            ),
            mean(CATCHER_15K, "measures/total_loss_ratio"),
        ),
        seeds=((CATCHER_15K, "seeds"),),
        length=CATCHER_15K_LENGTH,
        statistic="mean",
    ),
    "Fig. 6: the 3-D abstract state": Row(
        ours=(
            mean(CATCHER_15K, "measures/nn_r2_ball_row", template="ball row {}"),
            mean(CATCHER_15K, "measures/nn_r2_ball_side", template="ball side {}"),
            mean(CATCHER_15K, "measures/nn_r2_paddle_col", template="paddle column {}"),
            mean(CATCHER_15K, "measures/nn_r2_paddle_distance", template="paddle distance to the ball's column {}"),
        ),
        seeds=((CATCHER_15K, "seeds"),),
        length=CATCHER_15K_LENGTH,
        statistic="mean",
        allowed=("5-nearest-neighbour",),
    ),
    "Fig. 4a: the 2-D abstract state": Row(
        ours=(maze_quick("crar", "trustworthiness"),),
        seeds=((MAZE_QUICK, "variants/crar/seeds"),),
        length=MAZE_QUICK_LENGTH,
        statistic="mean",
    ),
    "Fig. 4a, at the paper's length": Row(
        ours=(
            maze_100k("crar", "trustworthiness"),
            maze_100k("crar", "transition_accuracy"),
            maze_100k("crar", "spread"),
        ),
        seeds=((MAZE_100K, "variants/crar/seeds"),),
        length=MAZE_100K_LENGTH,
        statistic="one run",
    ),
    "Appendix ablation: without L_d": Row(
        ours=(maze_quick("no_Ld", "trustworthiness"), maze_quick("no_Ld", "spread", ".4f")),
        seeds=((MAZE_QUICK, "variants/no_Ld/seeds"),),
        length=MAZE_QUICK_LENGTH,
        statistic="mean",
    ),
    "… without L_d, at the paper's length": Row(
        ours=(
            maze_100k("no_Ld", "trustworthiness"),
            maze_100k("no_Ld", "transition_accuracy"),
            maze_100k("no_Ld", "spread", ".4f"),
        ),
        seeds=((MAZE_100K, "variants/no_Ld/seeds"),),
        length=MAZE_100K_LENGTH,
        statistic="one run",
    ),
    "Appendix ablation: an auto-encoder": Row(
        ours=(maze_quick("autoencoder", "trustworthiness"), maze_quick("autoencoder", "spread", ".4f")),
        seeds=((MAZE_QUICK, "variants/autoencoder/seeds"),),
        length=MAZE_QUICK_LENGTH,
        statistic="mean",
    ),
    "… the auto-encoder, at the paper's length": Row(
        ours=(
            maze_100k("autoencoder", "trustworthiness"),
            maze_100k("autoencoder", "transition_accuracy"),
            maze_100k("autoencoder", "spread", ".4f"),
        ),
        seeds=((MAZE_100K, "variants/autoencoder/seeds"),),
        length=MAZE_100K_LENGTH,
        statistic="one run",
    ),
    "Fig. 4b: with L_interpr": Row(
        ours=(
            mean(MAZE_INTERPRETABILITY, "variants/interpretability/direction_cosine"),
            mean(MAZE_INTERPRETABILITY, "variants/crar/direction_cosine", template="vs {} without L_interpr"),
        ),
        seeds=((MAZE_INTERPRETABILITY, "variants/interpretability/seeds"),),
        length=Length((Num(MAZE_INTERPRETABILITY, "gradient_steps", "d"),), PAPER_STEPS["simple_maze"]),
        statistic="mean",
        allowed=("v(up) = [1, 0]",),
    ),
    # the seed set of the direction-cosine row above (one set of runs for every L_interpr number of the README)
    "Fig. 4b: L_interpr keeps the layout": Row(
        ours=(mean(MAZE_INTERPRETABILITY, "variants/interpretability/trustworthiness"),),
        seeds=((MAZE_INTERPRETABILITY, "variants/interpretability/seeds"),),
        length=Length((Num(MAZE_INTERPRETABILITY, "gradient_steps", "d"),), PAPER_STEPS["simple_maze"]),
        statistic="mean",
    ),
    "Fig. 4b, at the paper's length": Row(
        ours=(
            maze_100k("interpretability", "direction_cosine"),
            maze_100k("interpretability", "trustworthiness"),
            maze_100k("interpretability", "transition_accuracy"),
            maze_100k("interpretability", "spread"),
        ),
        seeds=((MAZE_100K, "variants/interpretability/seeds"),),
        length=MAZE_100K_LENGTH,
        statistic="one run",
    ),
    "Fig. 8: held-out key mazes": Row(
        ours=(
            key_maze("crar_D1", "final_score"),
            key_maze("crar_D3", "final_score"),
            key_maze("crar_D6", "final_score"),
            key_maze("crar_D0", "final_score", template="vs {}"),
            key_maze("ddqn", "final_score", template="DDQN {}"),
            key_maze("model_based_D3", "final_score", template="model-based {}"),
            iqm(KEY_MAZE_50K, "random_walk/final_score", template="random policy {}"),
        ),
        seeds=KEY_MAZE_SEEDS,
        length=KEY_MAZE_LENGTH,
        statistic="iqm",
    ),
    "Fig. 8, the paper's protocol": Row(
        ours=(
            key_maze("crar_D1", "paper_score"),
            key_maze("crar_D3", "paper_score"),
            key_maze("crar_D6", "paper_score"),
            key_maze("crar_D0", "paper_score", template="vs {}"),
            key_maze("ddqn", "paper_score", template="DDQN {}"),
            key_maze("model_based_D3", "paper_score", template="model-based {}"),
        ),
        seeds=KEY_MAZE_SEEDS,
        length=KEY_MAZE_LENGTH,
        statistic="iqm",
    ),
    "Fig. 8, per state": Row(
        ours=(
            *(key_maze(f"crar_D{depth}", "good_action_rate", template=f"D = {depth} {{}}") for depth in (0, 1, 3, 6)),
            key_maze("model_based_D3", "good_action_rate", template="model-based {}"),
            key_maze("ddqn", "good_action_rate", template="DDQN {}"),
            Num(KEY_MAZE_50K, "random_good_rate", ".2f", template="a uniformly random action {} (the same in every run)"),
        ),
        seeds=KEY_MAZE_SEEDS,
        length=KEY_MAZE_LENGTH,
        statistic="iqm",
    ),
    "Fig. 9: on negative images": Row(
        ours=(
            iqm(TRANSFER, "arms/with/after_switch", template="right after the switch {}"),
            iqm(TRANSFER, "arms/without/after_switch", template="vs {} without"),
            Num(TRANSFER, "before_switch/iqm", ".2f", template="({} before the switch)"),
            Num(TRANSFER, "after_steps", "d", template="over the {} steps"),
            iqm(TRANSFER, "arms/with/mean"),
            iqm(TRANSFER, "arms/without/mean"),
        ),
        seeds=((TRANSFER, "seeds"),),
        length=Length((Num(TRANSFER, "gradient_steps", "k"), Num(TRANSFER, "after_steps", "k")), PAPER_STEPS["key_maze"]),
        statistic="iqm",
    ),
    "Fig. 7: novelty planning": Row(
        ours=exploration_row(EXPLORATION, EXPLORATION_RUN),
        seeds=((EXPLORATION, "seeds"),),
        length=Length((Num(EXPLORATION, "gradient_steps/0", "k"),), PAPER_STEPS["exploration"]),
        statistic="mean",
        allowed=("first 20 steps",),
    ),
    "Fig. 7, at the paper's length": Row(
        ours=exploration_row(EXPLORATION_100K, EXPLORATION_100K_RUN),
        seeds=((EXPLORATION_100K, "seeds"),),
        length=Length((Num(EXPLORATION_100K, "gradient_steps/0", "k"),), PAPER_STEPS["exploration"]),
        statistic="mean",
        allowed=("first 20 steps",),
    ),
    "Beyond the paper: MiniGrid Empty-5x5": Row(
        ours=(minigrid(EMPTY_5X5, "crar"), minigrid(EMPTY_5X5, "dqn", "vs {}")),
        seeds=((EMPTY_5X5, "algos/crar/seeds"), (EMPTY_5X5, "algos/dqn/seeds")),
        length=Length((Num(EMPTY_5X5, "timesteps", "k"),), None),
        statistic="mean",
    ),
    "Beyond the paper: MiniGrid Empty-8x8": Row(
        ours=(
            minigrid(EMPTY_8X8, "crar"),
            minigrid(EMPTY_8X8, "dqn", "vs {}"),
            Derived("results/minigrid/Empty-8x8/summary.json: algos/*/final_return/values", minigrid_solved),
        ),
        seeds=((EMPTY_8X8, "algos/crar/seeds"), (EMPTY_8X8, "algos/dqn/seeds")),
        length=Length((Num(EMPTY_8X8, "timesteps", "k"),), None),
        statistic="mean",
    ),
    "Beyond the paper: MiniGrid DoorKey-5x5": Row(
        ours=(
            Derived(f"{DOORKEY_5X5}: algos/*/final_return and final_return_epsilon", doorkey_all_zero),
            mean(DOORKEY_5X5, "algos/crar_novelty/training_goal_share"),
            mean(DOORKEY_TIES, "algos/crar_novelty/training_goal_share", template="with `random_ties=True` {}"),
            mean(DOORKEY_5X5, "algos/crar/training_goal_share", template="vs CRAR {}"),
            mean(DOORKEY_5X5, "algos/dqn/training_goal_share", template="DQN {}"),
            mean(DOORKEY_5X5, "algos/ppo_zoo/training_goal_share", template="PPO {}"),
        ),
        seeds=tuple((DOORKEY_5X5, f"algos/{algo}/seeds") for algo in DOORKEY_ALGOS),
        length=Length((Num(DOORKEY_5X5, "timesteps", "k"),), None),
        statistic="mean",
        # the zoo's published number (its benchmark table), no file of this project
        allowed=("the zoo publishes 0.96", "ε = 0.05"),
    ),
    "Beyond the paper: DoorKey-5x5 with SB3's DQN's encoder choices": Row(
        ours=(
            minigrid(CRAR_SB3_ENCODER, "crar_novelty"),
            mean(CRAR_SB3_ENCODER, "algos/crar_novelty/final_return_epsilon", template="with ε = 0.05 {}"),
            minigrid(CRAR_SB3_ENCODER, "crar", "vs epsilon-greedy CRAR {}"),
            minigrid(DQN_SB3, "dqn_sb3", "SB3's DQN {}"),
            Derived(
                f"{CRAR_SB3_ENCODER}: algos/crar_novelty/final_return/values",
                lambda: goal_reached_in(CRAR_SB3_ENCODER, ("crar_novelty",)),
            ),
            Derived(f"{DQN_SB3}: algos/dqn_sb3/final_return/values", lambda: goal_reached_in(DQN_SB3, ("dqn_sb3",))),
        ),
        seeds=(
            (CRAR_SB3_ENCODER, "algos/crar_novelty/seeds"),
            (CRAR_SB3_ENCODER, "algos/crar/seeds"),
            (DQN_SB3, "algos/dqn_sb3/seeds"),
        ),
        length=Length((Num(CRAR_SB3_ENCODER, "timesteps", "k"),), None),
        statistic="mean",
        allowed=("ε = 0.05", "SB3's DQN"),
    ),
    "Beyond the paper: MiniGrid KeyCorridorS3R1": Row(
        ours=(
            Derived(f"{KEYCORRIDOR}: algos/*/final_return/values and final_return_epsilon/values", keycorridor_all_zero),
            mean(KEYCORRIDOR, "algos/crar_novelty/training_goal_share", template="with novelty exploration {}"),
            mean(KEYCORRIDOR, "algos/crar/training_goal_share", template="vs CRAR {}"),
            mean(KEYCORRIDOR, "algos/dqn/training_goal_share", template="DQN {}"),
            mean(KEYCORRIDOR, "algos/ppo_zoo/training_goal_share", template="PPO {}"),
        ),
        seeds=tuple((KEYCORRIDOR, f"algos/{algo}/seeds") for algo in KEYCORRIDOR_ALGOS),
        length=Length((Num(KEYCORRIDOR, "timesteps", "k"),), None),
        statistic="mean",
        allowed=("KeyCorridorS3R1", "ε = 0.05"),
    ),
    "Beyond the paper: Fig. 7's setting online": Row(
        ours=(
            mean(ONLINE, "arms/novelty/steps_to_all_cells_capped", ".0f"),
            mean(ONLINE_TIES, "arms/novelty/steps_to_all_cells_capped", ".0f", template="with `random_ties=True` {}"),
            mean(ONLINE, "arms/epsilon/steps_to_all_cells_capped", ".0f", template="vs epsilon-greedy {}"),
            Num(ONLINE, "max_steps", "d", template="the {}-step cap"),
            Derived(
                f"{ONLINE}: arms/epsilon/steps_to_all_cells",
                lambda: f"in {lookup(ONLINE, 'arms/epsilon/steps_to_all_cells').count(None)} seeds",
            ),
            mean(ONLINE, "arms/random/steps_to_all_cells_capped", ".0f", template="random walk {}"),
        ),
        seeds=((ONLINE, "seeds"),),
        length=Length((Num(ONLINE, "gradient_steps/0", "d"), Num(ONLINE, "max_steps", "d")), None),
        statistic="mean",
        allowed=("Fig. 7's",),
    ),
    "Beyond the paper: `stop_gradient_next=True` vs the default, catcher": Row(
        ours=(
            Num(STOPGRAD_CATCHER, "timesteps", "k", template="after {} steps"),
            Num(STOPGRAD_CATCHER, "history/0/timestep", "k", template="(at {})"),
            Num(STOPGRAD_CATCHER, "catch_rate_d0"),
            Num(STOPGRAD_CATCHER, "history/0/catch_rate_d0", ".2f", template="({}) vs"),
            Num(DEFAULT_CATCHER, "catch_rate_d0"),
            Num(DEFAULT_CATCHER, "history/0/catch_rate_d0", ".2f", template="({})"),
        ),
        seeds=((STOPGRAD_CATCHER, "seed"), (DEFAULT_CATCHER, "seed")),
        length=Length((Num(STOPGRAD_CATCHER, "timesteps", "k"),), PAPER_STEPS["catcher"]),
        statistic="one run",
    ),
    "Beyond the paper: `stop_gradient_next=True` vs the default, simple maze": Row(
        ours=(
            Num(STOPGRAD_MAZE, "variants/crar/trustworthiness", template="{} vs"),
            Num(DEFAULT_MAZE, "variants/crar/trustworthiness"),
        ),
        seeds=((STOPGRAD_MAZE, "seed"), (DEFAULT_MAZE, "seed")),
        length=Length((Num(STOPGRAD_MAZE, "gradient_steps", "d"),), PAPER_STEPS["simple_maze"]),
        statistic="one run",
    ),
}


# ----------------------------------------------------------------------------------------------------------------
# parsing Markdown tables and accounting for a cell's numbers


def split_row(line: str) -> list[str]:
    """The cells of a Markdown table row, stripped."""
    return [cell.strip() for cell in CELL_SEPARATOR.split(line.strip())[1:-1]]


def tables(text: str) -> list[list[list[str]]]:
    """Every Markdown table of ``text``: its header row, then its body rows (the |---| line left out)."""
    found: list[list[list[str]]] = []
    current: list[list[str]] = []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            current.append(split_row(line))
        elif current:
            found.append([current[0], *current[2:]])
            current = []
    return found


def readme_table() -> list[list[str]]:
    """The header and body rows of the table of the README's "## Results" section."""
    text = README.read_text(encoding="utf-8")
    section = text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    found = tables(section)
    assert len(found) == 1, f"README.md's Results section should hold one table, found {len(found)}"
    return found[0]


def column(header: list[str], word: str) -> int:
    """The index of the one header cell that starts with ``word``."""
    indices = [i for i, cell in enumerate(header) if cell.lower().startswith(word)]
    assert len(indices) == 1, f"README.md Results table: no single column header starting with {word!r}: {header}"
    return indices[0]


def occurrence(text: str) -> re.Pattern[str]:
    """``text`` where it stands as a whole: no digit, point or minus sign just before it, no digit just after."""
    before = r"(?<![0-9.\-−])" if text[0].isdigit() else r"(?<![0-9.])"
    after = r"(?!\.?[0-9])" if text[-1].isdigit() else ""
    return re.compile(before + re.escape(text) + after)


def unaccounted(cell: str, sources: tuple[Source, ...], allowed: tuple[str, ...]) -> list[str]:
    """
    What is wrong with ``cell`` (bold marks left out): each source's text that it lacks (longest first, each found
    once and removed, so that a number cannot count for two sources), then the digits left after the found texts and
    the ``allowed`` phrases are removed.
    """
    rest = cell.replace("**", "")
    problems = []
    for source in sorted(sources, key=lambda s: -len(s.text())):
        expected = source.text()
        rest, found = occurrence(expected).subn(" ¦ ", rest, count=1)
        if not found:
            problems.append(f"{expected!r} (from {source.where()}) is not in the cell")
    for phrase in allowed:
        rest = rest.replace(phrase, " ¦ ")
    if re.search(r"[0-9]", rest):
        problems.append(f"numbers that no source accounts for are left: {rest!r}")
    return problems


def readme_rows() -> dict[str, list[str]]:
    """README row label prefix -> the row's cells, each prefix matching exactly one row."""
    body = readme_table()[1:]
    matched = {}
    for prefix in README_ROWS:
        rows = [row for row in body if row[0].startswith(prefix)]
        assert len(rows) == 1, f"README.md Results table: {len(rows)} rows start with {prefix!r}"
        matched[prefix] = rows[0]
    return matched


# ----------------------------------------------------------------------------------------------------------------
# the README's tests


def test_every_readme_row_is_mapped() -> None:
    """Each row of the README's Results table is covered by one entry of README_ROWS, and each entry by one row."""
    body = readme_table()[1:]
    for row in body:
        prefixes = [prefix for prefix in README_ROWS if row[0].startswith(prefix)]
        assert len(prefixes) == 1, f"README.md Results row {row[0]!r} matches {len(prefixes)} entries: {prefixes}"
    assert len(readme_rows()) == len(body)


@pytest.mark.parametrize("prefix", list(README_ROWS))
def test_readme_ours_cell(prefix: str) -> None:
    """Every number of the row's "ours" cell is its file's number, as formatted there, and no other number is left."""
    cell = readme_rows()[prefix][column(readme_table()[0], "ours")]
    spec = README_ROWS[prefix]
    problems = unaccounted(cell, spec.ours, spec.allowed)
    assert not problems, f"README.md Results row {prefix!r}:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize("prefix", list(README_ROWS))
def test_readme_seeds_cell(prefix: str) -> None:
    """The seeds cell is the files' seed counts: CRAR / baselines, "one seed" where every arm is a single run."""
    counts = [seed_count(file, path) for file, path in README_ROWS[prefix].seeds]
    expected = "one seed" if set(counts) == {1} else " / ".join(str(count) for count in counts)
    assert readme_rows()[prefix][column(readme_table()[0], "seeds")] == expected, README_ROWS[prefix].seeds


@pytest.mark.parametrize("prefix", list(README_ROWS))
def test_readme_length_cell(prefix: str) -> None:
    """The length cell is the files' step counts and their share of the paper's."""
    length = README_ROWS[prefix].length
    assert readme_rows()[prefix][column(readme_table()[0], "length")] == length.text(), [s.where() for s in length.steps]


#: What a "statistic" column of the README's table (if it has one) writes for each kind of row.
STATISTIC_CELL = {"mean": "mean [95 % CI]", "iqm": "IQM [95 % CI]", "one run": "one run", "per seed": "per seed"}


@pytest.mark.parametrize("prefix", list(README_ROWS))
def test_readme_row_statistic(prefix: str) -> None:
    """Every interval of a row is of the statistic the row is declared with (mean or IQM over seeds), which a
    "statistic" column, where the table has one, names; rows of single runs print no interval."""
    spec = README_ROWS[prefix]
    header = readme_table()[0]
    if any(cell.lower().startswith("statistic") for cell in header):  # a column that names each row's statistic
        assert readme_rows()[prefix][column(header, "statistic")] == STATISTIC_CELL[spec.statistic]
    intervals = [source.path.rsplit("/", 1)[-1] for source in spec.ours if isinstance(source, Num) and source.ci]
    if spec.statistic in ("one run", "per seed"):
        assert not intervals
        if spec.statistic == "one run":
            assert {seed_count(file, path) for file, path in spec.seeds} == {1}
    else:
        assert intervals and set(intervals) == {spec.statistic}, intervals


def test_readme_intro_names_the_statistics() -> None:
    """The paragraph above the table says which rows' intervals are of the IQM (the key maze and transfer) and of the
    mean (elsewhere), as README_ROWS declares them."""
    iqm_rows = {prefix for prefix, spec in README_ROWS.items() if spec.statistic == "iqm"}
    assert iqm_rows == {prefix for prefix in README_ROWS if prefix.startswith(("Fig. 8", "Fig. 9"))}
    text = " ".join(README.read_text(encoding="utf-8").split("\n## Results\n", 1)[1].split("\n|", 1)[0].split())
    assert "of the interquartile mean on the key maze and in transfer, of the mean elsewhere" in text


# ----------------------------------------------------------------------------------------------------------------
# docs/results.md's summary tables


@dataclass(frozen=True)
class Cell:
    """The sources of one docs cell and the phrases with digits there that are no result."""

    sources: tuple[Source, ...]
    allowed: tuple[str, ...] = ()


#: A body row of a docs table: its first cell, and its checked cells by column.
DocRow = tuple[str, dict[int, Cell]]


def cells(*columns: Source | tuple[Source, ...] | None) -> dict[int, Cell]:
    """The checked cells of a row from its second column on (``None``: a cell without numbers)."""
    checked = {}
    for index, sources in enumerate(columns, start=1):
        if sources is None:
            checked[index] = Cell(())
        else:
            checked[index] = Cell(sources if isinstance(sources, tuple) else (sources,))
    return checked


KEY_MAZE_POLICIES = ("crar_D0", "crar_D1", "crar_D3", "crar_D6", "model_based_D3", "ddqn")


def key_maze_table(file: str, minus: str, listed: bool) -> tuple[DocRow, ...]:
    """The docs' per-policy key-maze table: seeds, then the IQM of the three measures."""
    return tuple(
        (
            policy,
            cells(
                Seeds(file, f"policies/{policy}/seeds", listed),
                iqm(file, f"policies/{policy}/paper_score", minus=minus),
                iqm(file, f"policies/{policy}/final_score", minus=minus),
                iqm(file, f"policies/{policy}/good_action_rate", ".3f", minus=minus),
            ),
        )
        for policy in KEY_MAZE_POLICIES
    )


def catcher_measure(measure: str, in_each: bool = False) -> dict[int, Cell]:
    base = f"measures/{measure}"
    return cells(mean(CATCHER_15K, base), PerSeed(CATCHER_15K, f"{base}/values", in_each=in_each))


R2_ROWS = ("ball row", "ball side", "paddle column", "paddle distance to the ball's column")
R2_KEYS = ("ball_row", "ball_side", "paddle_col", "paddle_distance")


def r2_rows(prefix: str, label: str) -> tuple[DocRow, ...]:
    """The catcher table's four rows of one R² measure (``nn_r2_`` or ``r2_``)."""
    return tuple(
        (f"{label}: {name}" if i == 0 else f"… {name}", catcher_measure(prefix + key))
        for i, (name, key) in enumerate(zip(R2_ROWS, R2_KEYS, strict=True))
    )


MAZE_VARIANTS = (
    ("CRAR", "crar"),
    ("without L_d", "no_Ld"),
    ("auto-encoder loss in place of L_d", "autoencoder"),
    ("with L_interpr, v(a0) = [1, 0]", "interpretability"),
)
COLLAPSED = {"no_Ld": "{} (collapsed to a point)", "autoencoder": "{} (collapsed)"}


def maze_seed0_row(variant: str) -> dict[int, Cell]:
    """A row of the seed-0 quick table: trustworthiness, transition accuracy and spread (none for L_interpr)."""
    base = f"variants/{variant}"
    spread: Num | None = None
    if variant != "interpretability":
        spread = Num(
            MAZE_SEED0, f"{base}/spread", ".2f" if variant == "crar" else ".4f", template=COLLAPSED.get(variant, "{}")
        )
    return cells(
        Num(MAZE_SEED0, f"{base}/trustworthiness"),
        Num(MAZE_SEED0, f"{base}/transition_accuracy", ".2f"),
        spread,
    )


def maze_summary_row(variant: str) -> dict[int, Cell]:
    spread_fmt = ".4f" if variant in ("no_Ld", "autoencoder") else ".3f"
    return cells(
        maze_quick(variant, "trustworthiness"),
        maze_quick(variant, "transition_accuracy"),
        maze_quick(variant, "spread", spread_fmt),
    )


def interpretability_row(variant: str) -> dict[int, Cell]:
    base = f"variants/{variant}"
    return cells(
        mean(MAZE_INTERPRETABILITY, f"{base}/direction_cosine"),
        PerSeed(MAZE_INTERPRETABILITY, f"{base}/direction_cosine/values"),
        mean(MAZE_INTERPRETABILITY, f"{base}/trustworthiness"),
        mean(MAZE_INTERPRETABILITY, f"{base}/transition_accuracy"),
    )


ARM_MEASURES = ("after_switch", "end", "mean")


def transfer_row(statistic: str, index: int | None) -> dict[int, Cell]:
    """A row of the transfer table: one seed's values (``index``), or the mean or IQM over seeds with intervals."""

    def source(base: str) -> Num:
        if index is not None:
            return Num(TRANSFER, f"{base}/values/{index}", ".2f")
        return (mean if statistic == "mean" else iqm)(TRANSFER, base, ".2f")

    return cells(
        source("before_switch"),
        tuple(source(f"arms/without/{measure}") for measure in ARM_MEASURES),
        tuple(source(f"arms/with/{measure}") for measure in ARM_MEASURES),
    )


EXPLORATION_MEASURES = ("top_cells_mean", "top_cells_20", "reach_fraction")


def exploration_table_row(file: str, policy: str, per_seed: bool) -> dict[int, Cell]:
    columns: list[Source] = [exploration(file, policy, measure) for measure in EXPLORATION_MEASURES]
    if per_seed:
        columns.append(PerSeed(file, f"policies/{policy}/top_cells_mean/values", ".1f"))
    return cells(*columns)


def minigrid_row(file: str, style: str, *algos: str) -> dict[int, Cell]:
    """A MiniGrid row: the seeds and the final return of each of ``algos``, joined with " / ", and the returns at the
    evaluations (``style``: see :func:`evaluations`); the agent's cell is a label, SB3's name its only digit."""
    checked = cells(
        None,
        tuple(Seeds(file, f"algos/{algo}/seeds") for algo in algos),
        tuple(minigrid(file, algo) for algo in algos),
        Derived(
            f"results/minigrid/runs/*/{'|'.join(algos)}_seed*.json: history",
            functools.partial(minigrid_evaluations, file, algos, style),
        ),
    )
    checked[1] = Cell((), allowed=("SB3", "sb3"))  # the agent: a label
    return checked


def stop_gradient_row(experiment: str, *paths: str, fmt: str = ".3f") -> dict[int, Cell]:
    """A stop-gradient row of ``experiment`` ("catcher" or "maze"): the default arm's numbers at ``paths``, joined
    with " / ", then those of ``stop_gradient_next=True``."""
    default, stopgrad = (DEFAULT_CATCHER, STOPGRAD_CATCHER) if experiment == "catcher" else (DEFAULT_MAZE, STOPGRAD_MAZE)
    return cells(tuple(Num(default, path, fmt) for path in paths), tuple(Num(stopgrad, path, fmt) for path in paths))


def doorkey_row(algo: str, file: str = DOORKEY_5X5) -> dict[int, Cell]:
    """A row of the DoorKey-5x5 table of the novelty section: the final return, deterministic and with epsilon,
    the training episodes that reached the goal per seed ("reached/episodes") and their share."""
    base = f"algos/{algo}"
    return cells(
        mean(file, f"{base}/final_return"),
        mean(file, f"{base}/final_return_epsilon"),
        goal_counts(file, algo),
        mean(file, f"{base}/training_goal_share"),
    )


def per_seed_row(algo: str, file: str = KEYCORRIDOR) -> dict[int, Cell]:
    """A row of a per-seed MiniGrid table (KeyCorridorS3R1): the seeds,
    and per seed the final return (deterministic, with epsilon), the training episodes that reached the goal (and
    their share's mean with its interval) and the training time."""
    base = f"algos/{algo}"

    def values(path: str, fmt: str) -> Derived:
        return Derived(f"{file}: {base}/{path}", lambda: ", ".join(written(v, fmt) for v in lookup(file, f"{base}/{path}")))

    return cells(
        Seeds(file, f"{base}/seeds", listed=True),
        values("final_return/values", ".3f"),
        values("final_return_epsilon/values", ".3f"),
        goal_counts(file, algo),
        mean(file, f"{base}/training_goal_share"),
        values("train_seconds", ".0f"),
    )


def online_row(file: str, arm: str) -> dict[int, Cell]:
    """A row of the online exploration table: the seeds that visited every cell within the cap, the steps to every
    cell (mean over seeds with its interval, the cap where not) and per seed ("-" where not)."""
    steps = f"arms/{arm}/steps_to_all_cells"

    def visited() -> str:
        return f"{lookup(file, f'arms/{arm}/all_cells_within_max_steps')} of {len(lookup(file, 'seeds'))}"

    def per_seed() -> str:
        return " / ".join("-" if value is None else str(value) for value in lookup(file, steps))

    return cells(
        Derived(f"{file}: arms/{arm}/all_cells_within_max_steps", visited),
        mean(file, f"{steps}_capped", ".0f"),
        Derived(f"{file}: {steps} (per seed)", per_seed),
    )


BENCH_ENVS = ("Catcher-v0", "KeyMaze-v0")

#: docs/results.md table header (its exact first line) -> its body rows, in order.
DOCS_TABLES: dict[str, tuple[DocRow, ...]] = {
    "| policy | seeds | paper protocol, IQM [95 % CI] | return on 100 mazes, IQM [95 % CI] "
    "| good-action rate, IQM [95 % CI] |": key_maze_table(KEY_MAZE_14K, HYPHEN, listed=False),
    "| policy | seeds | paper score IQM [CI] | final score IQM [CI] | good-action rate IQM [CI] |": key_maze_table(
        KEY_MAZE_50K, MINUS, listed=True
    ),
    "| measure | value | per seed (0 / 1 / 2 / 3 / 4) |": (
        ("greedy (D = 0) catch rate, 200 episodes", catcher_measure("catch_rate_d0", in_each=True)),
        ("planning (D = 1) catch rate", catcher_measure("catch_rate_d1", in_each=True)),
        (
            "loss terms whose mean over the last 10 logged intervals is below that of the first 10",
            cells(
                Derived("results/catcher_15k/runs/*.json: losses", functools.partial(losses_fallen, "{} in each seed")),
                None,
            ),
        ),
        ("total loss, last / first", catcher_measure("total_loss_ratio")),
        *r2_rows("nn_r2_", "R² of 5-nearest-neighbour regression from the abstract state"),
        *r2_rows("r2_", "R² of an affine fit from the abstract state"),
    ),
    "| variant | trustworthiness | transition accuracy | spread |": tuple(
        (label, maze_seed0_row(variant)) for label, variant in MAZE_VARIANTS
    ),
    "| variant | trustworthiness, mean [95 % CI] | transition accuracy | spread |": tuple(
        (label, maze_summary_row(variant)) for label, variant in MAZE_VARIANTS
    ),
    "| variant | direction cosine, mean [95 % CI] | per seed (0 / 1 / 2 / 3 / 4) | trustworthiness "
    "| transition accuracy |": (
        ("CRAR", interpretability_row("crar")),
        ("with L_interpr", interpretability_row("interpretability")),
    ),
    "| | before the switch | `without`: right after / at the end / mean over the arm "
    "| `with`: right after / at the end / mean over the arm |": (
        *((f"seed {seed}", transfer_row("", seed)) for seed in range(5)),
        ("mean [95 % CI], 5 seeds", transfer_row("mean", None)),
        ("IQM [95 % CI], 5 seeds", transfer_row("iqm", None)),
    ),
    "| policy | distinct top cells in 100 steps | in the first 20 steps | episodes reaching the top part |": (
        ("`novelty` (observed transitions replace predictions)", exploration_table_row(EXPLORATION, "novelty", False)),
        ("`novelty_model_only` (the model alone)", exploration_table_row(EXPLORATION, "novelty_model_only", False)),
        (
            "`novelty_epsilon` (`novelty`, 10 % random actions)",
            exploration_table_row(EXPLORATION, "novelty_epsilon", False),
        ),
        ("`random`", exploration_table_row(EXPLORATION, "random", False)),
    ),
    "| policy | distinct top cells in 100 steps | in the first 20 steps | episodes reaching the top part "
    "| seeds 0 / 1 / 2, in 100 steps |": tuple(
        (f"`{policy}`", exploration_table_row(EXPLORATION_100K, policy, True))
        for policy in ("novelty", "novelty_model_only", "novelty_epsilon", "random")
    ),
    "| task, steps | agent | seeds | final return (100 episodes), mean [95 % CI] "
    "| returns at the evaluations (every 4k, 5k or 10k steps), per seed |": (
        ("Empty-5x5, 20k", minigrid_row(EMPTY_5X5, "list", "crar")),
        ("Empty-5x5, 20k", minigrid_row(EMPTY_5X5, "list", "dqn")),
        ("Empty-5x5, 20k", minigrid_row(EMPTY_5X5, "list", "dqn_sb3")),
        ("Empty-8x8, 50k", minigrid_row(EMPTY_8X8, "from", "crar")),
        ("Empty-8x8, 50k", minigrid_row(EMPTY_8X8, "from", "dqn")),
        ("DoorKey-5x5, 100k", minigrid_row(DOORKEY_5X5, "from", "crar", "dqn")),
        ("DoorKey-5x5, 100k", minigrid_row(DOORKEY_5X5, "from", "ppo_zoo")),
        ("DoorKey-5x5, 100k", minigrid_row(DOORKEY_5X5, "from", "crar_novelty")),
    ),
    "| agent | final return, mean [95 % CI] | with epsilon 0.05 | training episodes reaching the goal, per seed "
    "| their share, mean [95 % CI] |": tuple(
        (label, doorkey_row(algo, file))
        for label, algo, file in (
            ("CRAR, novelty exploration", "crar_novelty", DOORKEY_5X5),
            ("CRAR, novelty exploration, `random_ties=True`", "crar_novelty", DOORKEY_TIES),
            ("CRAR, epsilon-greedy", "crar", DOORKEY_5X5),
            ("DQN, same encoder", "dqn", DOORKEY_5X5),
            ("PPO, the zoo's entry", "ppo_zoo", DOORKEY_5X5),
        )
    ),
    "| DQN on DoorKey-5x5, with | seeds | final return, per seed | with epsilon 0.05, per seed "
    "| training episodes reaching the goal, per seed | their share, mean [95 % CI] | training time (s), per seed |": tuple(
        (label, per_seed_row(algo, file)) for label, algo, file in DOORKEY_DIAGNOSIS
    ),
    "| CRAR on DoorKey-5x5, with | seeds | final return, per seed | with epsilon 0.05, per seed "
    "| training episodes reaching the goal, per seed | their share, mean [95 % CI] | training time (s), per seed |": tuple(
        (label, per_seed_row(algo, file)) for label, algo, file in CRAR_CHECKS
    ),
    "| agent | seeds | final return, per seed | with epsilon 0.05, per seed | training episodes reaching the goal, "
    "per seed | their share, mean [95 % CI] | training time (s), per seed |": tuple(
        (label, per_seed_row(algo))
        for label, algo in (
            ("CRAR, novelty exploration", "crar_novelty"),
            ("CRAR, epsilon-greedy", "crar"),
            ("DQN, same encoder", "dqn"),
            ("PPO, the zoo's entry", "ppo_zoo"),
        )
    ),
    "| arm | seeds with every cell visited within 5000 steps | steps to every cell, mean [95 % CI] (5000 where not) "
    "| per seed (0 / 1 / 2) |": (
        ("the option, every episode exploring", online_row(ONLINE, "novelty")),
        ("epsilon-greedy, 0.1 random actions", online_row(ONLINE, "epsilon")),
        ("random walk", online_row(ONLINE, "random")),
        ("the option with `random_ties=True`", online_row(ONLINE_TIES, "novelty")),
    ),
    "| measure | gradient into e(s') (default) | `stop_gradient_next=True` |": (
        ("catcher, greedy catch rate after 15k steps (200 episodes)", stop_gradient_row("catcher", "catch_rate_d0")),
        (
            "catcher, greedy catch rate at 5k / 10k steps (50 episodes)",
            stop_gradient_row("catcher", "history/0/catch_rate_d0", "history/1/catch_rate_d0", fmt=".2f"),
        ),
        ("simple maze, trustworthiness after 3000 gradient steps", stop_gradient_row("maze", "variants/crar/trustworthiness")),
        ("simple maze, transition accuracy", stop_gradient_row("maze", "variants/crar/transition_accuracy")),
        (
            "gradient step / DQN's ([bench.md](../benchmarks/results/bench.md), catcher / key maze)",
            cells(
                tuple(
                    Num(BENCH, f"gradient_step/rows/label=CRAR {env} vector 3 sum/ratio_to_dqn", ".2f") for env in BENCH_ENVS
                ),
                tuple(
                    Num(BENCH, f"gradient_step/rows/label=CRAR {env} vector 3 sum stop_gradient_next=True/ratio_to_dqn", ".2f")
                    for env in BENCH_ENVS
                ),
            ),
        ),
    ),
}


def docs_table(header: str) -> list[list[str]]:
    """The body rows of the one docs/results.md table whose header line is ``header``."""
    wanted = split_row(header)
    found = [table for table in tables(RESULTS_DOC.read_text(encoding="utf-8")) if table[0] == wanted]
    assert len(found) == 1, f"docs/results.md: {len(found)} tables with the header {header!r}"
    return found[0][1:]


def table_id(header: str) -> str:
    return " | ".join(cell for cell in split_row(header)[:3] if cell)


@pytest.mark.parametrize("header", list(DOCS_TABLES), ids=table_id)
def test_docs_table(header: str) -> None:
    """Every cell but the first of each row of the docs table holds its files' numbers, and no other number."""
    body = docs_table(header)
    spec = DOCS_TABLES[header]
    assert [row[0] for row in body] == [label for label, _ in spec], "docs/results.md: the table's rows changed"
    problems = []
    for row, (label, checked) in zip(body, spec, strict=True):
        assert sorted(checked) == list(range(1, len(row))), f"{label!r}: the mapping covers columns {sorted(checked)}"
        for index, cell in checked.items():
            problems += [
                f"{label!r}, column {index}: {problem}" for problem in unaccounted(row[index], cell.sources, cell.allowed)
            ]
    assert not problems, f"docs/results.md table {header!r}:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize(
    ("file", "path"),
    [
        (CATCHER_15K, "seeds"),
        *((MAZE_INTERPRETABILITY, f"variants/{variant}/seeds") for variant in ("crar", "interpretability")),
        (TRANSFER, "seeds"),
        (EXPLORATION_100K, "seeds"),
    ],
)
def test_per_seed_columns_are_in_seed_order(file: str, path: str) -> None:
    """The per-seed values that the docs print under "seed 0 / 1 / ..." (or "seed k" rows) are in seed order."""
    seeds = lookup(file, path)
    assert seeds == list(range(len(seeds)))


def test_the_novelty_options_epsilon_is_justified_by_the_exploration_results() -> None:
    """docs/crar.md's numbers for the random actions of ``exploration="novelty"``: results/exploration/summary.json."""
    text = (ROOT / "docs" / "crar.md").read_text(encoding="utf-8")
    summary = load("results/exploration/summary.json")
    assert f"{len(summary['seeds'])} seeds, {summary['gradient_steps'][0] // 1000}k gradient steps" in text
    for policy in ("novelty", "random", "novelty_epsilon"):
        estimate = summary["policies"][policy]["top_cells_mean"]
        low, high = estimate["mean_ci"]
        assert f"{estimate['mean']:.2f} [{low:.2f}, {high:.2f}]" in text, policy


def test_the_catchers_15k_losses_in_the_docs_are_those_of_their_run() -> None:
    """docs/results.md's "first 10 logged intervals -> the last 10" of each loss: results/stop_gradient/catcher_15k.json."""
    import numpy as np

    text = docs_text("results.md")
    losses = load(DEFAULT_CATCHER)["losses"]
    symbols = {
        "loss": "total",
        "mf_loss": "L_mf",
        "transition_loss": "L_τ",
        "reward_loss": "L_ρ",
        "discount_loss": "L_g",
        "random_pairs_loss": "L_d1",
        "successive_pairs_loss": "L′_d1",
    }
    for key, symbol in symbols.items():
        first, last = (
            np.format_float_positional(losses[key][end], precision=2, unique=False, fractional=False)
            for end in ("first", "last")
        )
        assert f"{symbol} {first} → {last}" in text, (symbol, first, last)


def test_the_novelty_options_cost_in_the_docs_is_the_benchmarks() -> None:
    """docs/results.md's cost of ``exploration="novelty"``: benchmarks/results/exploration/bench.json."""
    text = docs_text("results.md")
    section = load("benchmarks/results/exploration/bench.json")["exploration"]
    small, large = sorted(int(size) for size in section["novelty_over_epsilon"])
    ratio = section["novelty_over_epsilon"]
    assert f"costs {ratio[str(small)]:.2f} times" in text and f"buffer of {small} transitions" in text
    assert f"and {ratio[str(large)]:.2f} times with {large}" in text
    assert f"the novelty step with the larger buffer costs {section['novelty_large_over_small']:.2f} times" in text


def test_the_doorkey_pilot_in_the_docs_is_its_run_file() -> None:
    text = docs_text("results.md")
    run = load("results/minigrid_novelty_pilot/runs/MiniGrid-DoorKey-5x5-v0/crar_novelty_seed0.json")
    assert run["meta"]["commit"] == "d7ab277" and "at `d7ab277`" in text
    final, noisy = run["final"]["crar_novelty"], run["final_epsilon"]["crar_novelty"]
    assert f"final return {final:.3f}, with epsilon 0.05 {noisy:.3f}" in text
    assert all(row["crar_novelty"] == 0 for row in run["history"]) and len(run["history"]) == 10
    training = run["training"]
    assert f"{training['episodes_reaching_goal']} of its {training['episodes']} training episodes" in text
    baseline = load("results/minigrid/runs/MiniGrid-DoorKey-5x5-v0/crar_seed0.json")["training"]
    reached = f"{baseline['episodes_reaching_goal']} of {baseline['episodes']}"
    assert f"against {reached} for epsilon-greedy CRAR's seed 0 in the section above" in text


def test_the_doorkey_baselines_in_the_docs_are_their_run_files() -> None:
    text = docs_text("results.md")
    folder = "results/minigrid/runs/MiniGrid-DoorKey-5x5-v0"
    runs = {algo: [load(f"{folder}/{algo}_seed{seed}.json") for seed in (0, 1, 2)] for algo in ("crar", "dqn", "ppo_zoo")}
    assert {run["meta"]["commit"] for algo_runs in runs.values() for run in algo_runs} == {"2dbd4e9"}

    def reached(algo: str) -> str:
        counts = [str(run["training"]["episodes_reaching_goal"]) for run in runs[algo]]
        return f"{counts[0]}, {counts[1]} and {counts[2]}"

    def seconds(algo: str) -> str:
        times = [run["speed"]["train_seconds"] for run in runs[algo]]
        return f"{min(times):.0f}–{max(times):.0f} s"

    assert f"(CRAR {seconds('crar')} of training, DQN {seconds('dqn')}; rerun from `2dbd4e9`" in text
    assert f"only {reached('crar')} of CRAR's and {reached('dqn')} of DQN's reached the goal" in text
    assert f"training episodes reached the goal {reached('ppo_zoo')} times in about 400 (rerun from `2dbd4e9`" in text
    assert all(run["final_epsilon"][algo] == 0 and run["final"][algo] == 0 for algo in runs for run in runs[algo])


def test_the_doorkey_novelty_runs_in_the_docs_are_their_run_files() -> None:
    text = docs_text("results.md")
    folder = "results/minigrid/runs/MiniGrid-DoorKey-5x5-v0"
    runs = [load(f"{folder}/crar_novelty_seed{seed}.json") for seed in (0, 1, 2)]
    assert [run["meta"]["commit"] for run in runs] == ["afdbf54", "afdbf54", "2dbd4e9"]
    assert "seeds 0 and 1 from `afdbf54` and seed 2 from `2dbd4e9`" in text
    for run in runs:
        assert run["settings"]["novelty"] == {
            "depth": 3,
            "episode_fraction": 0.5,
            "memory_size": 1000,
            "refresh_interval": 1000,
        }
        assert all(row["crar_novelty"] == 0 for row in run["history"])
    t = [run["training"] for run in runs]
    begun = ", ".join(str(entry["episodes_after_learning_starts"]) for entry in t[:2])
    explored = ", ".join(str(entry["novelty_episodes"]) for entry in t[:2])
    assert (
        f"Of the {begun} and {t[2]['episodes_after_learning_starts']} episodes begun after `learning_starts`, {explored} "
        f"and {t[2]['novelty_episodes']} explored" in text
    )
    seconds = [f"{run['speed']['train_seconds']:.0f}" for run in runs]
    assert f"Training took {seconds[0]}, {seconds[1]} and {seconds[2]} s" in text
    crar = [load(f"{folder}/crar_seed{seed}.json")["speed"]["train_seconds"] for seed in (0, 1, 2)]
    assert f"against {min(crar):.0f}–{max(crar):.0f} s for epsilon-greedy CRAR: not comparable" in text
    # every seed of the option above every seed of the others, in the share of goal-reaching training episodes
    algos = load(DOORKEY_5X5)["algos"]
    lowest = min(algos["crar_novelty"]["training_goal_share"]["values"])
    assert all(lowest > max(algos[other]["training_goal_share"]["values"]) for other in ("crar", "dqn", "ppo_zoo"))
    assert "Every seed of the option reached the goal in a larger share of its training episodes than every seed" in text


def test_the_doorkey_random_ties_runs_in_the_docs_are_their_run_files() -> None:
    text = docs_text("results.md")
    runs = [
        load(f"results/minigrid_random_ties/runs/MiniGrid-DoorKey-5x5-v0/crar_novelty_seed{seed}.json") for seed in (0, 1, 2)
    ]
    assert {run["meta"]["commit"] for run in runs} == {"45a94e1"} and "seeds 0, 1, 2 from `45a94e1`" in text
    assert all(run["settings"]["novelty"]["random_ties"] is True for run in runs)
    assert all(row["crar_novelty"] == 0 for run in runs for row in run["history"])
    seconds = [f"{run['speed']['train_seconds']:.0f}" for run in runs]
    assert f"Training took {seconds[0]}, {seconds[1]} and {seconds[2]} s, two runs side by side" in text
    ties, others = load(DOORKEY_TIES)["algos"], load(DOORKEY_5X5)["algos"]
    lowest = min(ties["crar_novelty"]["training_goal_share"]["values"])
    assert all(lowest > max(others[other]["training_goal_share"]["values"]) for other in ("crar", "dqn", "ppo_zoo"))
    assert "every seed of it is still above every seed of the three other agents" in text
    # "overlaps that of ties to the smallest action"
    a, b = ties["crar_novelty"]["training_goal_share"]["mean_ci"], others["crar_novelty"]["training_goal_share"]["mean_ci"]
    assert a[1] >= b[0] and b[1] >= a[0]


def test_the_online_runs_with_revisits_as_one_state_repeat_the_random_ties_runs() -> None:
    text = docs_text("results.md")
    for seed in (0, 1, 2):
        ties = load(f"results/exploration_online_random_ties/runs/online_seed{seed}.json")
        revisits = load(f"results/exploration_online_revisits/runs/online_seed{seed}.json")
        assert revisits["meta"]["commit"] == "f5067e5" and revisits["novelty_settings"]["random_ties"] is True
        untimed = [
            {key: value for key, value in run["arms"]["novelty"].items() if key != "wall_seconds"} for run in (ties, revisits)
        ]
        assert untimed[0] == untimed[1], seed
    steps = load("results/exploration_online_revisits/summary.json")["arms"]["novelty"]["steps_to_all_cells"]
    assert f"({steps[0]}, {steps[1]} and {steps[2]} steps to every cell" in text and "(from `f5067e5`" in text


def test_the_keycorridor_runs_in_the_docs_are_their_run_files() -> None:
    text = docs_text("results.md")
    summary = load(KEYCORRIDOR)
    runs = [load(f"results/minigrid/runs/{summary['env_id']}/{run['file']}") for run in summary["runs"]]
    assert {run["meta"]["commit"].split("+")[0] for run in runs} == {"d3fb38a"} and "all from `d3fb38a`" in text
    dirty = {(run["kind"], run["seed"]) for run in runs if run["meta"]["commit"].endswith("+dirty")}
    assert dirty == {("crar", 0), ("dqn", 0), ("ppo_zoo", 0), ("ppo_zoo", 1), ("ppo_zoo", 2)}
    assert "seed-0 runs of epsilon-greedy CRAR and DQN and the three of PPO with `+dirty`" in text
    assert "the others from a clean tree" in text
    assert all(int(float(run["settings"]["n_timesteps"])) == 200_000 for run in runs) and "the same 2×10⁵" in text
    algos = summary["algos"]
    assert algos["crar_novelty"]["seeds"] == [0, 1, 2] and "# seeds 0, 1, 2; and --algo crar, --algo dqn" in text
    share = {algo: algos[algo]["training_goal_share"] for algo in KEYCORRIDOR_ALGOS}
    option = mean(KEYCORRIDOR, "algos/crar_novelty/training_goal_share").text()
    assert f"training episodes reach the goal in a share of {option}, an interval above those of epsilon-greedy" in text
    others = [algo for algo in KEYCORRIDOR_ALGOS if algo != "crar_novelty"]
    assert all(share["crar_novelty"]["mean_ci"][0] > share[algo]["mean_ci"][1] for algo in others)
    assert all(len(entry["values"]) >= 3 for entry in share.values())  # "separates": of intervals over seeds
    assert min(share["crar_novelty"]["values"]) > max(value for algo in others for value in share[algo]["values"])
    assert "every seed of the option reached it more often than every seed of the three others" in text
    assert all(share["crar_novelty"]["mean"] >= 3 * share[algo]["mean"] for algo in ("crar", "dqn"))
    assert "several times as often as epsilon-greedy actions" in text
    novelty = [
        load(f"results/minigrid/runs/{summary['env_id']}/crar_novelty_seed{seed}.json")["training"] for seed in (0, 1, 2)
    ]
    assert all(30 <= run["episodes_reaching_goal"] <= 99 for run in novelty) and "a few dozen goal-reaching episodes" in text
    begun = (
        ", ".join(str(run["episodes_after_learning_starts"]) for run in novelty[:2])
        + " and "
        + str(novelty[2]["episodes_after_learning_starts"])
    )
    explored = ", ".join(str(run["novelty_episodes"]) for run in novelty[:2]) + " and " + str(novelty[2]["novelty_episodes"])
    assert f"Of the option's {begun} episodes begun after `learning_starts`, {explored} explored" in text
    minutes = [seconds / 60 for seconds in algos["crar_novelty"]["train_seconds"]]
    assert f"took {math.floor(min(minutes))} to {math.ceil(max(minutes))} minutes on one core" in text
    assert 2 * max(minutes) <= 130 and "runs twice as long would still fit in the two hours" in text
    crar_md = docs_text("crar.md")
    highest = max(share[algo]["mean_ci"][1] for algo in others)
    assert f"on KeyCorridorS3R1 at 200k steps, a share of {option} of the option's training episodes" in crar_md
    assert f"against intervals that end at or below {written(highest, '.3f')} for the other three" in crar_md
    assert (
        f"reached the goal in {novelty[0]['episodes_reaching_goal']} training episodes where the first run reached it in 84"
        in text
    )


def test_the_quick_transfer_in_the_docs_is_its_run_file() -> None:
    text = docs_text("results.md")
    run = load("results/transfer_quick/runs/transfer_seed0.json")
    fit, summary = run["fit"], run["summary"]
    assert f"held-out MSE {fit['val_mse_before']:.3f} → {fit['val_mse_after']:.4f}" in text
    assert f"target variance of {fit['targets_variance']:.2f}" in text
    assert (
        f"{summary['without_after_switch']:.2f} catch rate without the procedure and {summary['with_after_switch']:.2f} "
        f"with it, the phase-1 agent's {summary['before_switch']:.2f}; at the end {summary['without_end']:.2f} and "
        f"{summary['with_end']:.2f}"
    ) in text


def test_the_online_exploration_run_in_the_docs_is_its_run_file() -> None:
    text = docs_text("results.md")
    run = load("results/exploration_online/runs/online_seed0.json")
    arms = run["arms"]
    assert run["gradient_steps"] == 5000 and run["max_steps"] == 20000 and arms["novelty"]["cells"] == 31
    assert f"visited every cell after {arms['novelty']['steps_to_all_cells']} steps" in text
    assert f"the random walk after {arms['random']['steps_to_all_cells']}" in text
    assert arms["epsilon"]["steps_to_all_cells"] is None
    assert f"epsilon-greedy actions had visited {arms['epsilon']['cells_visited']} when the 20000 steps ran out" in text
    novelty, walk = arms["novelty"]["cells_visited_by_step"], arms["random"]["cells_visited_by_step"]
    assert (
        f"{novelty[0]}, {novelty[1]}, {novelty[2]} with the option; {walk[0]}, {walk[1]}, {walk[2]} by the random walk" in text
    )
    every = arms["novelty"]["curve_every"]
    assert all(count == 26 for count in novelty[2:19]) and all(count == 29 for count in novelty[20:]) and every == 50
    assert "stays on 26 cells from step 150 to about 1000 and on 29 from about 1000 to 1900" in text


def test_the_online_exploration_comparisons_in_the_docs_are_the_summary() -> None:
    text = docs_text("results.md")
    summary = load(ONLINE)
    cap, arms = summary["max_steps"], summary["arms"]
    capped = {arm: [cap if value is None else value for value in entry["steps_to_all_cells"]] for arm, entry in arms.items()}
    assert cap == 5000 and summary["max_steps_of_runs"] == [20000, 5000, 5000] and len(summary["seeds"]) == 3
    assert max(capped["novelty"]) < min(capped["epsilon"]) and arms["epsilon"]["all_cells_within_max_steps"] == 1
    assert (
        "Every seed of the option visited the maze faster than every seed of epsilon-greedy actions, which did so in one seed"
        in text
    )
    assert all(walk < option for walk, option in zip(capped["random"], capped["novelty"], strict=True))
    novelty, walk = arms["novelty"]["steps_to_all_cells_capped"], arms["random"]["steps_to_all_cells_capped"]
    assert novelty["mean_ci"][0] <= walk["mean_ci"][1]  # the intervals overlap
    assert "The random walk was faster than the option in each of the 3 seeds; the intervals overlap." in text
    ties = load(ONLINE_TIES)
    assert ties["seeds"] == summary["seeds"] and ties["max_steps"] == cap and set(ties["arms"]) == {"novelty"}
    drawn = ties["arms"]["novelty"]["steps_to_all_cells"]
    assert None not in drawn and max(drawn) < min(capped["novelty"]) and max(drawn) < min(capped["epsilon"])
    assert all(tie < walk for tie, walk in zip(drawn, capped["random"], strict=True)) and max(drawn) > min(capped["random"])
    assert ties["arms"]["novelty"]["steps_to_all_cells_capped"]["mean_ci"][1] >= walk["mean_ci"][0]  # they overlap
    assert (
        "every seed of it visited every cell sooner than every seed of the option with ties to the smallest action and of "
        "epsilon-greedy actions, and sooner than the random walk in each seed (the intervals overlap)" in text
    )
    runs = [load(f"results/exploration_online_random_ties/runs/online_seed{seed}.json") for seed in (0, 1, 2)]
    assert all(run["novelty_settings"] == {"episode_fraction": 1.0, "random_ties": True} for run in runs)


def test_the_empty_8x8_goal_counts_in_the_docs_are_the_run_files() -> None:
    """Empty-8x8's seed 1: goal-reaching training episodes, yet a greedy policy that scores 0 (it loops)."""
    text = docs_text("results.md")
    crar, dqn = (load(f"results/minigrid/runs/MiniGrid-Empty-8x8-v0/{algo}_seed1.json") for algo in ("crar", "dqn"))
    reached = crar["training"]["episodes_reaching_goal"]
    assert crar["final"]["crar"] == 0 and dqn["final"]["dqn"] == 0
    assert (
        f"in seed 1, {reached} of CRAR's {crar['training']['episodes']} training episodes and "
        f"{dqn['training']['episodes_reaching_goal']} of DQN's {dqn['training']['episodes']} reached the goal" in text
    )
    assert f"CRAR's seed 1 reached the goal in {reached} training episodes and its greedy policy still loops" in text


def test_sb3s_dqn_on_doorkey_in_the_docs_is_its_run_files() -> None:
    """The check of value learning on DoorKey-5x5: SB3's own DQN (512 features), its first three seeds in the text
    (the table has them all), and the commits of every seed."""
    text = docs_text("results.md")
    runs = diagnosis_runs("minigrid_dqn_sb3", "dqn_sb3")
    assert [run["seed"] for run in runs] == list(range(len(runs))) and len(runs) >= 3
    first, later = runs[:3], runs[3:]
    assert {run["meta"]["commit"] for run in first} == {"8a92cb4"} and "seeds 0, 1, 2 from `8a92cb4`" in text
    if later:
        (commit,) = {run["meta"]["commit"] for run in later}
        assert f"Seeds 3 to {later[-1]['seed']} of SB3's DQN itself, from `{commit}`" in text
    finals = ", ".join(f"{run['final']['dqn_sb3']:.3f}" for run in first)
    epsilon = ", ".join(f"{run['final_epsilon']['dqn_sb3']:.3f}" for run in first)
    goals = ", ".join(f"{run['training']['episodes_reaching_goal']}/{run['training']['episodes']}" for run in first)
    assert f"final returns {finals} (with epsilon 0.05: {epsilon})" in text
    assert f"training episodes reaching the goal {goals}" in text


def but_the_times(record: dict[str, Any]) -> dict[str, Any]:
    """A MiniGrid run record without what two runs of the same code and seed may differ in: its ``meta`` (commit,
    machine, start, wall time), its ``speed`` and the clock times of its evaluations."""
    kept = {key: value for key, value in record.items() if key not in ("meta", "speed")}
    kept["history"] = [{key: value for key, value in entry.items() if key != "seconds"} for entry in record["history"]]
    return kept


def test_sb3s_dqn_run_again_from_a_later_commit_repeats_its_record() -> None:
    """Seeds of SB3's DQN from two commits form one set: seed 0 run again from the later one repeats the earlier run."""
    text = docs_text("results.md")
    path = "runs/MiniGrid-DoorKey-5x5-v0/dqn_sb3_seed0.json"
    first, again = (load(f"results/{folder}/{path}") for folder in ("minigrid_dqn_sb3", "minigrid_dqn_sb3_recheck"))
    assert first["meta"]["commit"] != again["meta"]["commit"]
    assert but_the_times(again) == but_the_times(first)
    assert (
        f"seed 0 run again from `{again['meta']['commit']}` (`--output-dir results/minigrid_dqn_sb3_recheck`) repeats "
        f"its `{first['meta']['commit']}` record in every field but the times" in text
    )


def diagnosis_runs(folder: str, algo: str = "dqn") -> list[dict[str, Any]]:
    """The DoorKey-5x5 run files of one diagnosis folder, by seed."""
    files = (ROOT / "results" / folder / "runs" / "MiniGrid-DoorKey-5x5-v0").glob(f"{algo}_seed*.json")
    return sorted((json.loads(path.read_text()) for path in files), key=lambda run: run["seed"])


def listed(seeds: list[int]) -> str:
    """ "0, 1, 2": seeds as the docs list them."""
    return ", ".join(map(str, seeds))


def named(seeds: list[int]) -> str:
    """ "seed 0", "seeds 0, 1, 2": seeds as the docs name them."""
    return ("seed " if len(seeds) == 1 else "seeds ") + listed(seeds)


def seeds_named(runs: list[dict[str, Any]]) -> str:
    """ "seed 0 ", "seeds 0, 1, 2 ": how the docs name a folder's seeds."""
    return named([run["seed"] for run in runs]) + " "


def test_the_doorkey_diagnosis_in_the_docs_is_its_run_files() -> None:
    """The second check on DoorKey-5x5: DQN on the shared encoder with SB3's DQN's choices; each folder's runs have
    the flags and the commit that the docs give, and the claims hold in every seed."""
    text = docs_text("results.md")
    optimizer, together = diagnosis_runs("minigrid_dqn_optimizer_sb3"), diagnosis_runs("minigrid_dqn_all_sb3")
    linear = diagnosis_runs("minigrid_dqn_q_head_linear")
    assert all(run["settings"]["dqn_optimizer"] == "sb3" and run["settings"]["dqn_q_head"] == "crar" for run in optimizer)
    assert all(run["settings"]["dqn_optimizer"] == "crar" and run["settings"]["dqn_q_head"] == "linear" for run in linear)
    assert all("features_extractor_kwargs': {'convs': 'nature'}" in run["settings"]["policy_kwargs"] for run in linear)
    assert all(run["settings"]["dqn_optimizer"] == "sb3" and run["settings"]["dqn_q_head"] == "linear" for run in together)
    kwargs = ("'latent_dim': 512", "'net_arch': [512]", "ReLU", "'input_range': (0.0, 1.0)")
    assert all(all(kwarg in run["settings"]["policy_kwargs"] for kwarg in kwargs) for run in together)
    folders = {"minigrid_dqn_optimizer_sb3": optimizer, "minigrid_dqn_q_head_linear": linear, "minigrid_dqn_all_sb3": together}
    for folder, runs in folders.items():
        assert [run["seed"] for run in runs] == list(range(len(runs))) and runs
        (commit,) = {run["meta"]["commit"] for run in runs}
        assert "+" not in commit and f"`--output-dir results/{folder}`, {seeds_named(runs)}from `{commit}`" in text
    # the optimizer alone: no seed learns, and its goal episodes lie within the range of CRAR's optimizer's
    assert not any(run["final"]["dqn"] for run in optimizer)
    assert "In each of the 3 seeds, the optimizer alone does not make DQN on the shared encoder learn DoorKey-5x5" in text
    default = goals_reached(load(DOORKEY_5X5)["algos"]["dqn"])
    counts = [run["training"]["episodes_reaching_goal"] for run in optimizer]
    assert min(default) <= min(counts) and max(counts) <= max(default) and "about as rarely as with CRAR's optimizer" in text


def test_the_doorkey_diagnosis_conclusion_is_its_summaries() -> None:
    """DQN on the shared encoder with all of SB3's DQN's choices against SB3's DQN itself: the seeds whose greedy
    policy reaches the goal, the final returns' intervals and what the text concludes from them."""
    text = docs_text("results.md")
    together = load("results/minigrid_dqn_all_sb3/DoorKey-5x5/summary.json")["algos"]["dqn"]
    sb3 = load("results/minigrid_dqn_sb3/DoorKey-5x5/summary.json")["algos"]["dqn_sb3"]

    def learned(algo: dict[str, Any]) -> list[int]:
        return [seed for seed, value in zip(algo["seeds"], algo["final_return"]["values"], strict=True) if value > 0]

    assert (
        f"its greedy policy reaches the goal after 100k steps in {len(learned(together))} of {len(together['seeds'])} "
        f"seeds, that of SB3's DQN itself in {len(learned(sb3))} of {len(sb3['seeds'])}: final returns "
        f"{minigrid('results/minigrid_dqn_all_sb3/DoorKey-5x5/summary.json', 'dqn').text()} against "
        f"{minigrid(DQN_SB3, 'dqn_sb3').text()}" in text
    )
    overlap = together["final_return"]["mean_ci"][1] >= sb3["final_return"]["mean_ci"][0]
    assert overlap and "the intervals overlap, so these runs do not show that the two encoders differ" in text
    both = sorted(set(learned(together)) & set(learned(sb3)))
    assert both and f"Both learn it in {named(both)}" in text
    goals = goals_reached(sb3)
    solved = [goal for goal, value in zip(goals, sb3["final_return"]["values"], strict=True) if value > 0]
    failed = [goal for goal, value in zip(goals, sb3["final_return"]["values"], strict=True) if not value]
    assert max(failed) < min(solved)
    assert (
        f"In the {len(failed)} seeds where SB3's DQN does not learn it, its training episodes reached the goal at most "
        f"{max(failed)} times; in the {len(solved)} where it does, {min(solved)} times or more" in text
    )
    default = load(DOORKEY_5X5)["algos"]
    assert all(
        len(default[algo]["seeds"]) == 3 and not any(default[algo]["final_return"]["values"]) for algo in ("crar", "dqn")
    )
    assert (
        "With its 8 features and CRAR's choices the shared encoder learned it in none of 3 seeds, under DQN as under CRAR"
        in text
    )
    guide = docs_text("crar.md")
    assert (
        f"even by SB3's own DQN: in {len(learned(sb3))} of {len(sb3['seeds'])}, and by DQN on CRAR's encoder with SB3's "
        f"choices (ReLU, [0, 1] inputs, 512 features) in {len(learned(together))} of {len(together['seeds'])}" in guide
    )


def test_the_third_doorkey_check_in_the_docs_is_its_run_files() -> None:
    """CRAR with SB3's DQN's encoder choices, and the option with SuccessReplayBuffer: each folder's runs have the
    flags and the commits that the docs give, and what the text says of them holds in every run."""
    text = docs_text("results.md")
    epsilon = diagnosis_runs("minigrid_crar_sb3_encoder", "crar")
    novelty = diagnosis_runs("minigrid_crar_sb3_encoder", "crar_novelty")
    success = diagnosis_runs("minigrid_success_replay", "crar_novelty")
    encoder = ("'latent_dim': 512", "'net_arch': [512]", "ReLU", "'input_range': (0.0, 1.0)")
    assert epsilon and novelty and success
    assert all(all(kwarg in run["settings"]["policy_kwargs"] for kwarg in encoder) for run in epsilon + novelty)
    assert not any("success_fraction" in run["settings"] for run in epsilon + novelty)
    assert all(run["settings"]["success_fraction"] == 0.25 for run in success)
    assert all("'latent_dim': 8" in run["settings"]["policy_kwargs"] for run in success)
    by_seed = {run["seed"]: run for run in epsilon}
    later = [seed for seed in sorted(by_seed) if seed != 7]
    assert by_seed[7]["meta"]["commit"] == "ac4524c" and {by_seed[seed]["meta"]["commit"] for seed in later} == {"190153d"}
    assert all(by_seed[seed]["meta"]["argv"][-2:] == ["--final-depths", "0"] for seed in later)
    assert f"seed 7 from `ac4524c`, {named(later)} from `190153d` with `--final-depths 0`" in text
    (commit,) = {run["meta"]["commit"] for run in novelty}
    assert f"`--algo crar_novelty`, {seeds_named(novelty)}from `{commit}`" in text
    first, second = success
    assert (first["seed"], first["meta"]["commit"], second["seed"], second["meta"]["commit"]) == (0, "e13496b", 1, "190153d")
    assert "`--output-dir results/minigrid_success_replay`, seed 0 from `e13496b`, seed 1 from `190153d`" in text
    assert "final_by_depth" not in first and second["meta"]["argv"][-2:] == ["--final-depths", "0"]
    # the runs with --final-depths 0 scored their greedy Q policy (no model) too
    assert all("final_by_depth" in run for run in novelty) and by_seed[6]["final_by_depth"] == {"0": 0.0}


def test_crar_seed_6_run_again_repeats_its_first_record() -> None:
    """Seed 6 of epsilon-greedy CRAR with SB3's encoder choices ran twice, from ac4524c (committed in 6b0992c, whose
    file the second run replaced) and from 190153d with --final-depths 0: the same record but for the times and the
    added score."""
    path = "results/minigrid_crar_sb3_encoder/runs/MiniGrid-DoorKey-5x5-v0/crar_seed6.json"
    shown = subprocess.run(["git", "show", f"6b0992c:{path}"], cwd=ROOT, capture_output=True, text=True)
    if shown.returncode != 0:
        pytest.skip("needs the repository's history (commit 6b0992c)")
    first, again = json.loads(shown.stdout), load(path)
    assert first["meta"]["commit"] == "ac4524c" and "final_by_depth" not in first
    assert but_the_times(first) == {key: value for key, value in but_the_times(again).items() if key != "final_by_depth"}
    assert "seed 6's run from `ac4524c`, committed in `6b0992c`, gave the same record but the times" in docs_text("results.md")


def test_the_third_doorkey_check_conclusion_is_its_run_files() -> None:
    """What the paragraph after the third check's table says: in which seeds the option with SB3's encoder choices
    learned the task (its final return's interval, the seeds at 0.9 or more), epsilon-greedy CRAR with them in none,
    the option against SB3's DQN's interval, what planning depth 0 scores, and that the success buffer did not make
    the option learn it."""
    text = docs_text("results.md")
    novelty = {run["seed"]: run for run in diagnosis_runs("minigrid_crar_sb3_encoder", "crar_novelty")}
    epsilon = {run["seed"]: run for run in diagnosis_runs("minigrid_crar_sb3_encoder", "crar")}
    success = {run["seed"]: run for run in diagnosis_runs("minigrid_success_replay", "crar_novelty")}
    without = {run["seed"]: run for run in diagnosis_runs("minigrid_random_ties", "crar_novelty")}
    dqn = {run["seed"]: run for run in diagnosis_runs("minigrid_dqn_all_sb3")}
    summary = load(CRAR_SB3_ENCODER)["algos"]["crar_novelty"]
    assert summary["seeds"] == sorted(novelty)

    finals = {seed: novelty[seed]["final"]["crar_novelty"] for seed in sorted(novelty)}
    learned, failed = [seed for seed in finals if finals[seed] > 0], [seed for seed in finals if not finals[seed]]
    assert (
        f"the option's greedy policy reaches the goal after 100k steps in {len(learned)} of its {len(finals)} seeds "
        f"({listed(learned)}; in {named(failed)} it scores 0.000): final return "
        f"{minigrid(CRAR_SB3_ENCODER, 'crar_novelty').text()} (mean [95 % CI]), "
        f"{mean(CRAR_SB3_ENCODER, 'algos/crar_novelty/final_return_epsilon').text()} with epsilon 0.05" in text
    )
    solved = [seed for seed in finals if finals[seed] >= 0.9]
    assert f"at least 0.9, the issue's bar for solved, in {len(solved)} of the {len(finals)} ({named(solved)})" in text
    goals = sorted(run["training"]["episodes_reaching_goal"] for run in novelty.values())
    assert f"Their training episodes reached the goal {goals[0]} to {goals[-1]} times per seed" in text
    # the seeds that learn are those with the most goal episodes: every failed seed below every learned one
    goal_episodes = {seed: novelty[seed]["training"]["episodes_reaching_goal"] for seed in finals}
    most_failed, fewest_learned = max(goal_episodes[seed] for seed in failed), min(goal_episodes[seed] for seed in learned)
    assert most_failed < fewest_learned
    assert (
        f"at most {most_failed} times in the {len(failed)} seeds that do not, {fewest_learned} times or more in the "
        f"{len(learned)} that do" in text
    )
    first = {
        seed: min((e["timesteps"] for e in novelty[seed]["history"] if e["crar_novelty"] > 0), default=None) for seed in finals
    }
    reached = [steps for steps in first.values() if steps is not None]
    never = [seed for seed, steps in first.items() if steps is None]
    assert f"first reached it at {min(reached) // 1000}k to {max(reached) // 1000}k steps (in {named(never)} never)" in text
    assert not any(run["final"]["crar"] for run in epsilon.values())
    counts = sorted(run["training"]["episodes_reaching_goal"] for run in epsilon.values())
    assert (
        f"Epsilon-greedy CRAR with the same encoder learns the task in none of its {len(epsilon)} seeds "
        f"({listed(sorted(epsilon))}; {counts[0]} to {counts[-1]} goal episodes)" in text
    )
    learned_by_dqn = [seed for seed in sorted(epsilon) if dqn[seed]["final"]["dqn"] > 0]
    dqn_finals = ", ".join(f"{dqn[seed]['final']['dqn']:.3f}" for seed in learned_by_dqn)
    assert (
        f"though DQN with all of SB3's choices learned seeds {' and '.join(map(str, learned_by_dqn))} ({dqn_finals})" in text
    )
    common = sorted(set(novelty) & set(epsilon))
    above = sum(finals[seed] > epsilon[seed]["final"]["crar"] for seed in common)
    assert f"in the seeds both ran ({listed(common)}), the option scored above it in {above} of {len(common)}" in text
    crar = load(CRAR_SB3_ENCODER)["algos"]["crar"]["final_return"]
    assert summary["final_return"]["mean_ci"][0] > crar["mean_ci"][1]
    assert (
        f"the two intervals of the final return separate ({minigrid(CRAR_SB3_ENCODER, 'crar').text()} for epsilon-greedy CRAR)"
        in text
    )
    sb3 = load(DQN_SB3)["algos"]["dqn_sb3"]["final_return"]
    (low, high), (sb3_low, sb3_high) = summary["final_return"]["mean_ci"], sb3["mean_ci"]
    assert low <= sb3_high and sb3_low <= high  # the intervals overlap
    assert (
        f"The option's interval overlaps that of SB3's own DQN over {sb3['n']} seeds ({minigrid(DQN_SB3, 'dqn_sb3').text()}"
        in text
    )
    depth0 = {seed: novelty[seed]["final_by_depth"]["0"] for seed in finals}
    scores = ", ".join(f"{value:.3f}" for value in depth0.values())
    assert f"the option's runs score {scores} ({named(list(depth0))})" in text
    assert depth0[6] == 0.0 and finals[6] > 0 and "in seed 6 what reaches the goal is CRAR's depth-1 plan" in text
    high_q = [seed for seed, value in depth0.items() if value >= 0.9]
    assert f"while in seeds {listed(high_q[:-1])} and {high_q[-1]} the greedy Q policy alone scores at least 0.9" in text
    reverse = [seed for seed in failed if depth0[seed] > 0]
    assert (
        f"In {named(reverse)} it is the reverse: the plan scores 0.000 where the "
        f"greedy Q policy scores {', '.join(f'{depth0[seed]:.3f}' for seed in reverse)}" in text
    )
    scored = [seed for seed in sorted(epsilon) if "final_by_depth" in epsilon[seed]]
    assert all(epsilon[seed]["final_by_depth"] == {"0": 0.0} for seed in scored)
    unscored = [seed for seed in sorted(epsilon) if seed not in scored]
    assert (
        "Epsilon-greedy CRAR scores 0.000 at planning depth 0 too, in each of its seeds that scored it "
        f"(all but {named(unscored)})" in text
    )
    assert sorted(success) == [0, 1] and not any(run["final"]["crar_novelty"] for run in success.values())
    found, before = ([runs[seed]["training"]["episodes_reaching_goal"] for seed in (0, 1)] for runs in (success, without))
    assert (
        f"did not make the option learn the task in seeds 0 and 1 ({found[0]} and {found[1]} goal episodes, against "
        f"{before[0]} and {before[1]} without)" in text
    )
    seconds = sorted(run["speed"]["train_seconds"] for run in novelty.values())
    assert f"at 100k a run trains for {seconds[0]:.0f} to {seconds[-1]:.0f} s beside another" in text


def test_the_rerun_of_exploration_100k_seed_0_is_described_by_its_files() -> None:
    """Seed 0 of Fig. 7 at 100k steps ran again in one segment; the docs give its commit and wall time, and how it
    differs from its first, resumed run (the file that ``dd40a75`` committed)."""
    text = docs_text("results.md")
    run = load(EXPLORATION_100K_RUN)
    (segment,) = run["meta"]["segments"]
    assert segment["commit"] == run["meta"]["commit"] == "ac4524c" and segment["from_step"] == 0
    minutes = round(run["meta"]["wall_seconds"] / 60)
    assert f"Seed 0 ran again from `ac4524c`, in one segment of {minutes} min" in text
    shown = subprocess.run(["git", "show", f"dd40a75:{EXPLORATION_100K_RUN}"], cwd=ROOT, capture_output=True, text=True)
    if shown.returncode != 0:
        pytest.skip("needs the repository's history (commit dd40a75)")
    first = json.loads(shown.stdout)
    assert [segment["commit"] for segment in first["meta"]["segments"]] == ["30f38c7", "30f38c7"]
    top = {
        name: (first["policies"][name]["top_cells_mean"], run["policies"][name]["top_cells_mean"]) for name in run["policies"]
    }
    before, now = top["novelty_epsilon"]
    assert f"`novelty_epsilon` reached {now:.1f} top cells in 100 steps against {before:.1f} before" in text
    assert all(old == new for name, (old, new) in top.items() if name != "novelty_epsilon")


def test_the_crar_page_says_what_the_third_doorkey_check_found() -> None:
    novelty = {run["seed"]: run for run in diagnosis_runs("minigrid_crar_sb3_encoder", "crar_novelty")}
    epsilon = diagnosis_runs("minigrid_crar_sb3_encoder", "crar")
    assert not any(run["final"]["crar"] for run in epsilon)
    summary = load(CRAR_SB3_ENCODER)["algos"]["crar_novelty"]
    assert summary["seeds"] == sorted(novelty)
    learned = sum(run["final"]["crar_novelty"] > 0 for run in novelty.values())
    assert (
        f"the option's greedy policy reached the goal in {learned} of {len(novelty)} seeds (final return "
        f"{minigrid(CRAR_SB3_ENCODER, 'crar_novelty').text()}), where epsilon-greedy CRAR with them reached it in none of "
        f"{len(epsilon)}" in docs_text("crar.md")
    )


def test_dqn_with_sb3s_encoder_choices_alone_is_its_run_file() -> None:
    (run,) = diagnosis_runs("minigrid_dqn_sb3_encoder")
    text = docs_text("results.md")
    encoder = ("'latent_dim': 512", "'net_arch': [512]", "ReLU", "'input_range': (0.0, 1.0)")
    assert all(kwarg in run["settings"]["policy_kwargs"] for kwarg in encoder)
    assert run["settings"]["dqn_q_head"] == "crar" and run["settings"]["dqn_optimizer"] == "crar"
    assert f"`--output-dir results/minigrid_dqn_sb3_encoder`, seed {run['seed']} from `{run['meta']['commit']}`" in text
    together = {r["seed"]: r for r in diagnosis_runs("minigrid_dqn_all_sb3")}
    assert run["seed"] == 6 and not run["final"]["dqn"] and together[6]["final"]["dqn"] > 0
    goals = run["training"]["episodes_reaching_goal"]
    assert f"did not learn the task in seed 6 either ({run['final']['dqn']:.3f}, {goals} goal episodes; one seed)" in text


# ----------------------------------------------------------------------------------------------------------------
# the key maze at 50k gradient steps: what the paragraphs around its table say of the seeds

KEY_MAZE_MEASURES = {"final_score": "in return", "paper_score": "with the paper's protocol", "good_action_rate": "per state"}
KEY_MAZE_NAMES = {
    "crar_D0": "D = 0",
    "crar_D1": "D = 1",
    "crar_D3": "D = 3",
    "crar_D6": "D = 6",
    "model_based_D3": "the model-based planner",
    "ddqn": "DDQN",
}
KEY_MAZE_PLANNERS = ("crar_D1", "crar_D3", "crar_D6")
KEY_MAZE_BASELINES = ("crar_D0", "ddqn", "model_based_D3")


def key_maze_values(policy: str, measure: str, file: str = KEY_MAZE_50K) -> dict[int, float]:
    """One policy's per-seed values of one measure, by seed."""
    entry = lookup(file, f"policies/{policy}/{measure}")
    return dict(zip(entry["seeds"], entry["values"], strict=True))


def key_maze_written(value: float, measure: str) -> str:
    """A key-maze number as the docs write it: returns with 2 decimals, rates with 3, the minus sign."""
    return written(value, ".3f" if measure == "good_action_rate" else ".2f")


def key_maze_separate(policy: str, baseline: str, measure: str) -> bool:
    """Whether the 95 % intervals of the two policies' IQMs under ``measure`` separate (either one above)."""
    (low, high), (other_low, other_high) = (lookup(KEY_MAZE_50K, f"policies/{p}/{measure}/iqm_ci") for p in (policy, baseline))
    return low > other_high or other_low > high


def key_maze_relation(policy: str, baseline: str, measure: str) -> str:
    """
    How ``policy`` compares with ``baseline`` under ``measure``: the two IQMs, whether their 95 % intervals separate
    and how the seeds fall ("every seed above every seed", else paired by seed: in how many ``policy`` is higher).
    """
    values, other = key_maze_values(policy, measure), key_maze_values(baseline, measure)
    first, second = (
        key_maze_written(lookup(KEY_MAZE_50K, f"policies/{p}/{measure}/iqm"), measure) for p in (policy, baseline)
    )
    intervals = "intervals separate" if key_maze_separate(policy, baseline, measure) else "intervals overlap"
    if min(values.values()) > max(other.values()):
        seeds = "every seed above every seed"
    elif max(values.values()) < min(other.values()):
        seeds = "every seed below every seed"
    else:
        common = sorted(set(values) & set(other))
        assert common, f"{policy} and {baseline} have no seed in common"
        both = f"{len(common)} seeds" if set(values) == set(other) else f"{len(common)} seeds both ran"
        higher = [seed for seed in common if values[seed] > other[seed]]
        lower = [seed for seed in common if values[seed] < other[seed]]
        level = [seed for seed in common if values[seed] == other[seed]]
        if len(higher) == len(common) or len(lower) == len(common):
            seeds = f"{'higher' if higher else 'lower'} in each of the {both}"
        else:
            seeds = f"higher in {len(higher)} of the {both}"
            seeds += f", lower in {named(lower)}" if lower else ""
            seeds += f", level in {named(level)}" if level else ""
    return f"{KEY_MAZE_MEASURES[measure]} {first} against {second}, {intervals}, {seeds}"


def key_maze_pair(policy: str, baseline: str) -> str:
    """The docs' bullet for one pair: the relation under each of the three measures."""
    relations = "; ".join(key_maze_relation(policy, baseline, measure) for measure in KEY_MAZE_MEASURES)
    return f"{KEY_MAZE_NAMES[policy]} against {KEY_MAZE_NAMES[baseline]}: {relations}"


def key_maze_claim() -> str:
    """What the docs say of the paper's claim at 50k: which pairs separate, and where a seed is not above every seed."""
    comparisons = lookup(KEY_MAZE_50K, "comparisons")
    pairs = {(c["measure"], c["policy"], c["baseline"]) for c in comparisons}
    assert pairs == {(m, p, b) for m in KEY_MAZE_MEASURES for p in KEY_MAZE_PLANNERS for b in KEY_MAZE_BASELINES}
    separate = [c for c in comparisons if c["separate"] and c["higher"] == c["policy"]]
    reversed_ = [c for c in comparisons if c["separate"] and c["higher"] == c["baseline"]]
    improvement = sorted(f"{c['probability_of_improvement']:.2f}" for c in comparisons)
    chance = (
        f"{improvement[0]} in each pair" if improvement[0] == improvement[-1] else f"{improvement[0]} to {improvement[-1]}"
    )

    def named_pairs(chosen: list[dict[str, Any]]) -> str:
        return ", ".join(
            f"{KEY_MAZE_NAMES[c['policy']]} against {KEY_MAZE_NAMES[c['baseline']]} {KEY_MAZE_MEASURES[c['measure']]}"
            for c in chosen
        )

    if len(separate) == len(comparisons):
        claim = f"it holds under all three measures, the intervals separating in each of the {len(comparisons)} pairs"
    else:
        overlap = [c for c in comparisons if not c["separate"]]
        claim = f"the intervals separate in {len(separate)} of the {len(comparisons)} pairs"
        claim += f"; they overlap in {named_pairs(overlap)}" if overlap else ""
        claim += f"; the baseline's is above in {named_pairs(reversed_)}" if reversed_ else ""
    exceptions = [
        f"{KEY_MAZE_NAMES[p]} against {KEY_MAZE_NAMES[b]} {KEY_MAZE_MEASURES[m]}"
        for m in KEY_MAZE_MEASURES
        for p in KEY_MAZE_PLANNERS
        for b in KEY_MAZE_BASELINES
        if not min(key_maze_values(p, m).values()) > max(key_maze_values(b, m).values())
    ]
    seeds = "every seed of D = 1, 3 and 6 scored above every seed of D = 0, DDQN and the model-based planner"
    seeds += ", under each measure" if not exceptions else ", except " + ", ".join(exceptions)
    return f"{claim} (probability of improvement {chance}); {seeds}"


def key_maze_runs(folder: str, kind: str) -> dict[int, dict[str, Any]]:
    """The key-maze run files of one folder and kind, by seed."""
    files = (ROOT / "results" / folder / "runs").glob(f"{kind}_seed*.json")
    runs = (json.loads(path.read_text()) for path in files)
    return {run["seed"]: run for run in sorted(runs, key=lambda run: run["seed"])}


def percent_range(values: list[float], digits: int = 0) -> str:
    """ "48–49 %": the smallest and largest of fractions, as rounded percentages."""
    low, high = (f"{100 * value:.{digits}f}" for value in (min(values), max(values)))
    return f"{low} %" if low == high else f"{low}–{high} %"


def minutes_span(runs: dict[int, dict[str, Any]]) -> str:
    """ "67–113": the shortest and longest wall time of runs, in minutes."""
    minutes = sorted(round(run["meta"]["wall_seconds"] / 60) for run in runs.values())
    return f"{minutes[0]}" if minutes[0] == minutes[-1] else f"{minutes[0]}–{minutes[-1]}"


def key_maze_commits() -> str:
    """ "`9c6ee61` (CRAR seeds 0, 1; DDQN seeds 0, 1, 2, 3), ...": the commits the 50k runs were launched from."""
    launched: dict[str, list[str]] = {}
    first_start: dict[str, str] = {}
    for kind, label in (("crar", "CRAR"), ("ddqn", "DDQN")):
        by_commit: dict[str, list[int]] = {}
        for seed, run in key_maze_runs("key_maze_50k", kind).items():
            commit = run["meta"]["commit"]
            by_commit.setdefault(commit, []).append(seed)
            first_start[commit] = min(first_start.get(commit, run["meta"]["started"]), run["meta"]["started"])
        for commit, seeds in by_commit.items():
            launched.setdefault(commit, []).append(f"{label} {named(seeds)}")
    order = sorted(launched, key=first_start.__getitem__)
    return ", ".join(f"`{commit}` ({'; '.join(launched[commit])})" for commit in order)


def test_the_key_maze_50k_paragraphs_are_its_files() -> None:
    """Every claim of the 50k key-maze section and of its "In short" paragraph, computed from the summary and the
    run files: seed counts, commits and run times, the paper's claim, the depth comparisons, the reward model's key
    detection, DDQN and the model-based planner."""
    text = docs_text("results.md")
    crar, ddqn = key_maze_runs("key_maze_50k", "crar"), key_maze_runs("key_maze_50k", "ddqn")
    assert sorted(crar) == lookup(KEY_MAZE_50K, "policies/crar_D1/seeds")
    assert sorted(ddqn) == lookup(KEY_MAZE_50K, "policies/ddqn/seeds")
    counts = f"{len(crar)} seeds of CRAR and {len(ddqn)} of DDQN"
    assert f"At 50k gradient steps (10 % of the paper's training; {counts})" in text
    assert f"CRAR has {len(crar)} seeds and DDQN {len(ddqn)} (seeds are added run by run; the paper has 10)" in text
    assert f"Key maze at 50k gradient steps, {counts}:" in text
    assert f"(CRAR {minutes_span(crar)} min a run, DDQN {minutes_span(ddqn)} min" in text
    assert f"launched from {key_maze_commits()}" in text
    claim = key_maze_claim()
    stated = "is that planning with D = 1, 3 and 6 scores above D = 0, DDQN and the pure model-based planner"
    assert text.count(f"{stated}: {claim}.") == 2  # in the section and in its In-short paragraph
    for policy, baseline in (
        ("crar_D1", "crar_D0"),
        ("crar_D3", "crar_D1"),
        ("crar_D6", "crar_D3"),
        ("ddqn", "crar_D0"),
        ("model_based_D3", "crar_D0"),
        ("model_based_D3", "ddqn"),
    ):
        assert f"- {key_maze_pair(policy, baseline)}." in text
    deeper = key_maze_relation("crar_D3", "crar_D1", "final_score")
    deepest = "; ".join(key_maze_relation("crar_D6", "crar_D3", measure) for measure in KEY_MAZE_MEASURES)
    assert f"D = 3 against D = 1 {deeper}; D = 6 against D = 3 {deepest}" in text
    detection = [run["diagnostics"]["held_out_mazes"]["key_detection_rate"] for run in crar.values()]
    alarms = [run["diagnostics"]["held_out_mazes"]["false_key_rate"] for run in crar.values()]
    before = [run["diagnostics"]["held_out_mazes"]["key_detection_rate"] for run in key_maze_runs("key_maze", "crar").values()]
    rates = ", ".join(f"{100 * value:.0f} %" for value in detection)
    assert (
        f"It predicts ρ > 0.45 on {rates} of the key-taking transitions of held-out mazes ({named(sorted(crar))}; "
        f"{percent_range(alarms, 1)} false alarms), against {percent_range(before)} at 14k" in text
    )
    halved = f"({percent_range(before)}; {percent_range(detection)} at 50k)"
    assert f"the reward model then detected only half of the key-taking transitions {halved}" in text
    returns = ", ".join(written(value, ".2f") for value in sorted(key_maze_values("ddqn", "final_score").values()))
    assert f"over {len(ddqn)} seeds ({returns})" in text

    def iqm_of(policy: str, measure: str, file: str = KEY_MAZE_50K) -> float:
        return lookup(file, f"policies/{policy}/{measure}/iqm")

    # "So deeper plans score higher up to D = 3, and beyond it these seeds do not settle the order."
    assert all(
        key_maze_separate(deep, shallow, m)
        for deep, shallow in (("crar_D1", "crar_D0"), ("crar_D3", "crar_D1"))
        for m in KEY_MAZE_MEASURES
    )
    assert all(
        iqm_of("crar_D1", m) > iqm_of("crar_D0", m) and iqm_of("crar_D3", m) > iqm_of("crar_D1", m) for m in KEY_MAZE_MEASURES
    )
    assert not any(key_maze_separate("crar_D6", "crar_D3", m) for m in KEY_MAZE_MEASURES)
    assert "So deeper plans score higher up to D = 3, and beyond it these seeds do not settle the order." in text
    # DDQN's interval overlaps that of CRAR's greedy D = 0 in return; it is below every planning depth
    assert not key_maze_separate("ddqn", "crar_D0", "final_score")
    below = [c for c in lookup(KEY_MAZE_50K, "comparisons") if c["baseline"] == "ddqn"]
    assert all(c["separate"] and c["higher"] == c["policy"] for c in below)
    ddqn_14k = written(iqm_of("ddqn", "final_score", KEY_MAZE_14K), ".2f")
    ddqn_50k = iqm(KEY_MAZE_50K, "policies/ddqn/final_score").text()
    assert (
        f"DDQN, at {ddqn_14k} after 14k steps, reaches {ddqn_50k} at 50k: its interval overlaps that of CRAR's greedy "
        "D = 0 in return, and it is below every planning depth." in text
    )
    assert f"its held-out return went from {ddqn_14k} at 14k to {ddqn_50k} at 50k" in text
    # "In return D = 3 and D = 6 score above 0"; D = 6, below D = 0 at 14k, "is now above it"
    assert iqm_of("crar_D3", "final_score") > 0 and iqm_of("crar_D6", "final_score") > 0
    assert "In return D = 3 and D = 6 score above 0" in text
    assert iqm_of("crar_D6", "final_score", KEY_MAZE_14K) < iqm_of("crar_D0", "final_score", KEY_MAZE_14K)
    assert all(iqm_of("crar_D6", m) > iqm_of("crar_D0", m) for m in KEY_MAZE_MEASURES)
    assert "which likely explains why D = 6, below D = 0 at 14k (overlapping intervals), is now above it" in text


def test_the_key_maze_code_check_is_its_run_files() -> None:
    """Seed 5's short check: from 30f38c7 and from 81a5b5a DDQN's records are equal but for their meta and CRAR's
    differ; de23014 already gives CRAR's later record; with its fix (89c141f) CRAR repeats every score of 30f38c7;
    as the docs say. And the 50k runs from seed 5 on were launched from 30f38c7."""
    text = docs_text("results.md")
    old, new = (
        {kind: key_maze_runs(f"key_maze_50k_code_check/{commit}", kind)[5] for kind in ("crar", "ddqn")}
        for commit in ("30f38c7", "81a5b5a")
    )
    assert {run["meta"]["commit"] for run in old.values()} == {"30f38c7"}
    assert {run["meta"]["commit"] for run in new.values()} == {"81a5b5a"}

    def but_meta(run: dict[str, Any]) -> dict[str, Any]:
        return {key: value for key, value in run.items() if key != "meta"}

    assert but_meta(old["ddqn"]) == but_meta(new["ddqn"]) and but_meta(old["crar"]) != but_meta(new["crar"])
    assert old["crar"]["settings"]["gradient_steps"] == 400 and old["crar"]["settings"]["transitions"] == 3000
    assert old["crar"]["settings"]["final_mazes"] == 4
    planner = [written(run["final"]["model_based_D3"], ".2f") for run in (old["crar"], new["crar"])]
    reward = [written(run["diagnostics"]["held_out_mazes"]["reward_on_key"], ".4f") for run in (old["crar"], new["crar"])]
    assert f"the model-based planner's return on the 4 mazes is {planner[0]} against {planner[1]}" in text
    assert f"key-taking transitions of held-out mazes {reward[0]} against {reward[1]}" in text
    # the first commit after 30f38c7 that touches the run's code gives CRAR the later record; with the fix, the scores
    # are those of 30f38c7 and only the predicted rewards differ, from the fifth decimal
    shifted = key_maze_runs("key_maze_50k_code_check/de23014", "crar")[5]
    assert shifted["meta"]["commit"] == "de23014" and shifted["final"] == new["crar"]["final"] != old["crar"]["final"]
    assert f"first of them, `de23014`, already gives CRAR's other record ({planner[1]})" in text
    fixed = {kind: key_maze_runs("key_maze_50k_code_check/89c141f", kind)[5] for kind in ("crar", "ddqn")}
    assert {run["meta"]["commit"] for run in fixed.values()} == {"89c141f"}
    assert but_meta(fixed["ddqn"]) == but_meta(old["ddqn"])
    assert fixed["crar"]["final"] == old["crar"]["final"] and fixed["crar"]["history"] == old["crar"]["history"]
    for mazes in ("training_mazes", "held_out_mazes"):
        first, again = old["crar"]["diagnostics"][mazes], fixed["crar"]["diagnostics"][mazes]
        assert {key for key in first if first[key] != again[key]} == {"reward_on_key", "reward_elsewhere"}
        assert all(math.isclose(first[key], again[key], rel_tol=1e-3) for key in ("reward_on_key", "reward_elsewhere"))
    on_key = [written(run["diagnostics"]["held_out_mazes"]["reward_on_key"], ".6f") for run in (fixed["crar"], old["crar"])]
    assert f"the model-based planner's {planner[0]} too" in text
    assert f"differ from the fifth decimal ({on_key[0]} against {on_key[1]} on the key-taking transitions" in text
    paths = ["sb3_crar", "envs", *(f"examples/{name}.py" for name in ("key_maze", "key_maze_diagnostics", "common", "agents"))]
    paths += ["examples/cli.py", "examples/records.py"]
    listed_commits = subprocess.run(
        ["git", "rev-list", "--reverse", "30f38c7..81a5b5a", "--", *paths], cwd=ROOT, capture_output=True, text=True
    )
    if listed_commits.returncode == 0:  # with the repository's history
        commits = listed_commits.stdout.split()
        assert commits[0].startswith("de23014")
        assert f"over the {len(commits)} commits between them that touch the code a run imports" in text
    later = [run for kind in ("crar", "ddqn") for seed, run in key_maze_runs("key_maze_50k", kind).items() if seed >= 5]
    assert all(run["meta"]["commit"] == "30f38c7" for run in later)
    assert "The seeds from 5 on ran from `30f38c7` too" in text


def test_the_key_maze_14k_set_is_said_to_mix_code_versions() -> None:
    """The 14k key-maze runs came from several commits, some with uncommitted changes, as the docs say."""
    runs = [run for kind in ("crar", "ddqn") for run in key_maze_runs("key_maze", kind).values()]
    commits = {run["meta"]["commit"].removesuffix("+dirty") for run in runs}
    dirty = sum(run["meta"]["commit"].endswith("+dirty") for run in runs)
    text = docs_text("results.md")
    assert f"The runs were launched from {len(commits)} commits, {dirty} of the runs with uncommitted changes" in text
    assert "so this 14k set mixes code versions; the 50k set does not" in text


def is_ancestor(first: str, second: str) -> bool | None:
    """Whether commit ``first`` is an ancestor of (or is) ``second``; None without the repository's history."""
    completed = subprocess.run(["git", "merge-base", "--is-ancestor", first, second], cwd=ROOT, capture_output=True)
    return {0: True, 1: False}.get(completed.returncode)


def test_the_transfer_set_is_said_to_be_two_code_versions() -> None:
    """Transfer seeds 3 and 4 ran from a commit after de23014 (the probe that shifted the seeded initial weights),
    seeds 0 to 2 from commits before it, as the docs say."""
    runs = {seed: load(f"results/transfer/runs/transfer_seed{seed}.json") for seed in range(5)}
    before, after = [runs[seed]["commit"] for seed in (0, 1, 2)], [runs[seed]["commit"] for seed in (3, 4)]
    assert after == ["48edf2f", "48edf2f"]
    found = [is_ancestor("de23014", commit) for commit in before + after]
    if None in found:
        pytest.skip("needs the repository's history")
    assert found == [False, False, False, True, True]
    assert {runs[seed]["machine"]["cpu"] for seed in (3, 4)} == {"AMD EPYC"}
    assert {runs[seed]["machine"]["cpu"] for seed in (0, 1, 2)} == {"Intel(R) Xeon(R) Processor"}
    assert "So these 5 seeds are two code versions on two CPU models" in docs_text("results.md")
