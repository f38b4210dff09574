"""
Every committed result file records its run: the full command line, the commit (with ``+dirty`` when the tree
differed), the machine (CPU model, threads) and library versions, when it started and how long it took; a run cut
into segments records the same for each segment, and the whole run's at its top (``examples.records``,
``examples.checkpoints.whole_run``). Aggregations (``summary.json``) name their run files instead and are not
checked here.

Each commit a record names is in this repository's history (where the checkout has it), so that a reader can check
out the code that produced it.

Files from before these records are listed in :data:`INCOMPLETE` with what they lack; the list may only shrink: a
file listed there that has become complete fails too, so that the entry is removed.
"""

import functools
import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"

#: What ``machine`` must say.
MACHINE_FIELDS = ("cpu", "cpu_count", "torch_threads", "platform", "python", "torch", "stable_baselines3", "numpy")
#: What each segment of a segmented run must say.
SEGMENT_FIELDS = ("argv", "commit", "machine", "started", "from_step", "to_step", "train_seconds")
COMMIT = re.compile(r"[0-9a-f]{7,40}(\+dirty)?")

#: Committed files that predate complete records, with what they lack; each is to be rerun (or its row dropped).
INCOMPLETE: dict[str, str] = {
    "results/simple_maze_100k_interpretability/results.json": "segments without machine; the top's start is the first "
    "segment's but no list of commits",
}


@functools.cache
def history() -> bool:
    """Whether the checkout has its whole history (a git repository, not shallow)."""
    try:
        shallow = subprocess.run(
            ["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return False
    return shallow.stdout.strip() == "false"


@functools.cache
def in_history(commit: str) -> bool:
    """:return: whether ``commit`` (a hash, ``+dirty`` left out) names a commit of this repository"""
    found = subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=ROOT, capture_output=True)
    return found.returncode == 0


def recorded_commits(record: dict[str, Any]) -> set[str]:
    """:return: every commit a record names: its own, its list of commits and its segments', ``+dirty`` left out"""
    meta = record.get("meta", record)
    named = [meta.get("commit"), *(meta.get("commits") or [])]
    for segments in [meta.get("segments")] + [v.get("segments") for v in record.get("variants", {}).values()]:
        named += [segment.get("commit") for segment in segments or []]
    return {commit.split("+")[0] for commit in named if isinstance(commit, str) and COMMIT.fullmatch(commit)}


def unknown_commits(record: dict[str, Any]) -> list[str]:
    """:return: the commits a record names that this repository's history lacks (none where it has no history)"""
    return [commit for commit in sorted(recorded_commits(record)) if not in_history(commit)] if history() else []


def run_files() -> list[Path]:
    """Every committed result file but the aggregations."""
    return sorted(path for path in RESULTS.rglob("*.json") if path.name != "summary.json")


def problems(record: dict[str, Any]) -> list[str]:
    """What a result file's record lacks (empty: complete)."""
    meta = record.get("meta", record)
    found = []
    argv = meta.get("argv")
    if not (isinstance(argv, list) and argv and all(isinstance(a, str) for a in argv)):
        found.append("argv")
    if not (isinstance(meta.get("commit"), str) and COMMIT.fullmatch(meta["commit"])):
        found.append("commit")
    machine = meta.get("machine")
    if not isinstance(machine, dict) or any(machine.get(field) in (None, "") for field in MACHINE_FIELDS):
        found.append("machine")
    if not isinstance(meta.get("started"), str):
        found.append("started")
    variants = record.get("variants", {})
    walls = [meta.get("wall_seconds"), record.get("train_wall_seconds"), record.get("wall_seconds")]
    per_variant = bool(variants) and all("train_wall_seconds" in v for v in variants.values())
    if all(wall is None for wall in walls) and not per_variant:
        found.append("wall time")
    segmented = [meta.get("segments")] + [v.get("segments") for v in variants.values()]
    # a run of several segments: each says where it ran (one segment is the invocation that the top describes)
    for segments in (s for s in segmented if s and len(s) > 1):
        if any(field not in segment for segment in segments for field in SEGMENT_FIELDS):
            found.append("segment fields")
        elif meta.get("started") != segments[0]["started"] or meta.get("commits") != [s["commit"] for s in segments]:
            found.append("the whole run's start and commits")
    return found


def test_there_are_result_files() -> None:
    assert len(run_files()) > 50


@pytest.mark.parametrize("path", run_files(), ids=lambda path: str(path.relative_to(ROOT)))
def test_each_result_file_records_its_run(path: Path) -> None:
    name = str(path.relative_to(ROOT))
    record = json.loads(path.read_text())
    found = problems(record) + [f"commit {commit} (not in this repository)" for commit in unknown_commits(record)]
    if name in INCOMPLETE:
        assert found, f"{name} is complete now: remove it from INCOMPLETE"
    else:
        assert not found, f"{name} lacks {found}"


@pytest.mark.skipif(not history(), reason="needs the repository's whole history")
@pytest.mark.parametrize(
    "path", sorted((ROOT / "benchmarks" / "results").rglob("*.json")), ids=lambda path: str(path.relative_to(ROOT))
)
def test_each_benchmark_names_a_commit_of_this_repository(path: Path) -> None:
    missing = unknown_commits(json.loads(path.read_text()))
    assert not missing, f"{path.relative_to(ROOT)} names commits {missing} that are not in this repository"


def test_the_commit_check_finds_a_lost_commit() -> None:
    record = {"meta": {"commit": "0000000+dirty", "segments": [{"commit": "1111111"}, {"commit": "2222222"}]}}
    assert recorded_commits(record) == {"0000000", "1111111", "2222222"}
    if history():
        assert not in_history("0000000") and in_history(
            subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True).strip()
        )


def test_the_incomplete_list_names_committed_files() -> None:
    assert all((ROOT / name).is_file() for name in INCOMPLETE)


def test_a_record_without_a_field_fails() -> None:
    complete: dict[str, dict[str, Any]] = {
        "meta": {
            "argv": ["python", "-m", "examples.catcher"],
            "commit": "5d5e182",
            "machine": dict.fromkeys(MACHINE_FIELDS, "x"),
            "started": "2026-12-23T21:05:00+00:00",
            "wall_seconds": 1.0,
        }
    }
    assert problems(complete) == []
    for field in ("argv", "commit", "machine", "started", "wall_seconds"):
        broken = {"meta": {k: v for k, v in complete["meta"].items() if k != field}}
        assert problems(broken), field
    assert problems({"meta": {**complete["meta"], "commit": "1e934db dirty"}}) == ["commit"]
    machine = {k: v for k, v in complete["meta"]["machine"].items() if k != "cpu"}
    assert problems({"meta": {**complete["meta"], "machine": machine}}) == ["machine"]
    segments = [{field: "x" for field in SEGMENT_FIELDS} for _ in range(2)]
    assert problems({"meta": {**complete["meta"], "segments": segments}}) == ["the whole run's start and commits"]
