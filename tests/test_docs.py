"""The documentation against the code: the settings tables of docs/settings.md against the constructors' signatures,
the README's CI commands and length, and every relative link of README.md and docs/*.md."""

import inspect
import re
import unicodedata
from pathlib import Path
from typing import Any

import pytest

import sb3_crar
from sb3_crar.buffers import SuccessReplayBuffer
from sb3_crar.exploration import NoveltyExploration
from sb3_crar.losses import LOSS_TERMS
from sb3_crar.policies import CnnPolicy, CRARPolicy

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ROOT / "docs" / "settings.md"
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

#: Constructor parameters that are no settings: the object itself, what the caller always passes, SB3's internals.
NOT_SETTINGS = {
    "CRAR": {"self", "policy", "env", "_init_setup_model"},
    "CRARPolicy": {"self", "observation_space", "action_space", "lr_schedule"},
}

CELL_SEPARATOR = re.compile(r"(?<!\\)\|")


def shown(default: Any) -> str:
    """How the docs write a default: Python's ``repr``, a class by its import path."""
    if inspect.isclass(default):
        return f"{default.__module__}.{default.__qualname__}"
    return repr(default)


def table_after(text: str, heading: str) -> list[list[str]]:
    """The body rows (cells stripped) of the first Markdown table after the line ``heading``."""
    lines = text.splitlines()
    assert heading in lines, f"docs/settings.md: no heading {heading!r}"
    rows: list[list[str]] = []
    for line in lines[lines.index(heading) + 1 :]:
        if line.startswith("|"):
            cells = CELL_SEPARATOR.split(line.strip())[1:-1]
            rows.append([cell.strip().replace("\\|", "|") for cell in cells])
        elif rows:
            break
    assert len(rows) > 2, f"docs/settings.md: no table after {heading!r}"
    return rows[2:]  # without the header and the |---| line


def code(cell: str) -> str:
    """The text of a cell that is one code span."""
    match = re.fullmatch(r"`([^`]+)`", cell)
    assert match, f"expected one `code` span, got {cell!r}"
    return match.group(1)


def documented(heading: str) -> dict[str, str]:
    """parameter -> default cell of the table after ``heading``, each parameter once."""
    rows = table_after(SETTINGS.read_text(encoding="utf-8"), heading)
    names = [code(row[0]) for row in rows]
    assert len(names) == len(set(names)), f"{heading}: a parameter has two rows: {names}"
    return {code(row[0]): code(row[1]) for row in rows}


def settings(cls: type, skip: set[str]) -> dict[str, str]:
    """parameter -> shown default of ``cls``'s constructor, without ``skip`` and ``*args`` / ``**kwargs``."""
    parameters = inspect.signature(cls.__init__).parameters  # type: ignore[misc]
    variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return {name: shown(p.default) for name, p in parameters.items() if name not in skip and p.kind not in variadic}


def forwards_the_rest(cls: type) -> bool:
    """Whether ``cls``'s constructor takes ``**kwargs`` (passed on to its base class)."""
    parameters = inspect.signature(cls.__init__).parameters  # type: ignore[misc]
    return any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())


#: SB3's ``ReplayBuffer``'s own arguments (the algorithm sets most): not rows of the ``SuccessReplayBuffer`` table.
BUFFER_ARGUMENTS = {
    "self",
    "buffer_size",
    "observation_space",
    "action_space",
    "device",
    "n_envs",
    "optimize_memory_usage",
    "handle_timeout_termination",
}


@pytest.mark.parametrize(
    "heading, cls, skip",
    [
        ("## `CRAR`", sb3_crar.CRAR, NOT_SETTINGS["CRAR"]),
        ("## `policy_kwargs`: `CRARPolicy`", CRARPolicy, NOT_SETTINGS["CRARPolicy"]),
        ("## `exploration_kwargs`: `NoveltyExploration`", NoveltyExploration, {"self"}),
        ("## `replay_buffer_kwargs`: `SuccessReplayBuffer`", SuccessReplayBuffer, BUFFER_ARGUMENTS),
    ],
)
def test_settings_table_equals_the_signature(heading: str, cls: type, skip: set[str]) -> None:
    in_docs, in_code = documented(heading), settings(cls, skip)
    assert not set(in_docs) - set(in_code), f"{heading}: rows for parameters that do not exist"
    assert not set(in_code) - set(in_docs), f"{heading}: parameters without a row"
    assert in_docs == in_code


def test_cnn_policy_table_lists_exactly_the_defaults_that_differ() -> None:
    base = settings(CRARPolicy, NOT_SETTINGS["CRARPolicy"])
    cnn = settings(CnnPolicy, NOT_SETTINGS["CRARPolicy"])
    assert not set(cnn) - set(base), "CnnPolicy takes parameters that CRARPolicy's table does not list"
    if not forwards_the_rest(CnnPolicy):
        assert set(cnn) == set(base), "CnnPolicy lacks some of CRARPolicy's parameters"
    assert documented("### `CnnPolicy`") == {name: value for name, value in cnn.items() if value != base[name]}


def test_loss_table_equals_loss_terms() -> None:
    rows = table_after(SETTINGS.read_text(encoding="utf-8"), "## Loss terms")
    in_docs = [
        (code(key), symbol, code(equation), weight, note, code(function))
        for key, symbol, equation, weight, note, function in rows
    ]
    in_code = [
        (term.key, term.symbol, term.equation, repr(term.default_weight), term.note, term.function.__name__)
        for term in LOSS_TERMS
    ]
    assert in_docs == in_code


def test_readme_runs_two_commands_and_fits_on_a_screen() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"^```bash\n(.*?)^```$", text, flags=re.MULTILINE | re.DOTALL)
    assert block, "README.md: no ```bash block (.ci/run runs its two lines)"
    install, tests = block.group(1).splitlines()
    assert install.startswith("python -m venv .venv && ") and install.endswith(" && python -m examples.catcher --quick")
    assert tests == ".venv/bin/python -m pytest"
    assert len(text.splitlines()) <= 150


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda path: path.name)
def test_docs_run_scripts_as_modules(document: Path) -> None:
    old = re.findall(r"python (?:examples|benchmarks)/\w+\.py", document.read_text(encoding="utf-8"))
    assert not old, f"{document.name}: scripts are run as python -m examples.<name> / benchmarks.<name>, not {old}"


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but - and _ dropped, spaces to hyphens."""
    text = heading.strip().lower()
    kept = "".join(ch for ch in text if ch in " -_" or unicodedata.category(ch)[0] in "LN")
    return kept.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    found: set[str] = set()
    counts: dict[str, int] = {}
    inside_code = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            inside_code = not inside_code
        match = None if inside_code else re.match(r"#{1,6} (.+)", line)
        if match:
            base = slug(match.group(1))
            found.add(base if base not in counts else f"{base}-{counts[base]}")
            counts[base] = counts.get(base, 0) + 1
    return found


LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)|<img [^>]*src=\"([^\"]+)\"")


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda path: path.name)
def test_relative_links_reach_a_file_and_its_heading(document: Path) -> None:
    text = re.sub(r"^```.*?^```$", "", document.read_text(encoding="utf-8"), flags=re.MULTILINE | re.DOTALL)
    broken = []
    for match in LINK.finditer(text):
        target = match.group(1) or match.group(2)
        if re.match(r"[a-z]+:", target):
            continue  # https:, mailto:
        path_part, _, anchor = target.partition("#")
        path = (document.parent / path_part).resolve() if path_part else document
        missing_heading = bool(anchor) and path.suffix == ".md" and path.exists() and anchor not in anchors(path)
        if not path.exists() or missing_heading:
            broken.append(target)
    assert not broken, f"{document.name}: links to missing files or headings: {broken}"
