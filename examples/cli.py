"""
The command-line flags every example script shares: ``--threads``, and ``--output-dir`` and ``--quick`` where the
script has them.
"""

import argparse
import ast
from pathlib import Path
from typing import Any

import torch as th


def add_common_arguments(
    parser: argparse.ArgumentParser, output_dir: str | None = None, threads: int = 1, quick: str | None = None
) -> None:
    """
    Add ``--threads``, and ``--output-dir`` and ``--quick`` where the script has them, to a script's parser.

    :param parser: the script's parser
    :param output_dir: the script's default output folder (None: no ``--output-dir``); with ``--quick`` (see
        :func:`apply_quick`) the default becomes ``<output_dir>_quick``
    :param threads: the default of ``--threads`` (0: torch's default)
    :param quick: the help of ``--quick``, what the quick run is (None: no ``--quick``)
    """
    parser.add_argument("--threads", type=int, default=threads, help=f"torch threads (default {threads}; 0: torch's default)")
    if output_dir is not None:
        suffix = f"; {output_dir}_quick with --quick" if quick is not None else ""
        parser.add_argument(
            "--output-dir", type=Path, default=Path(output_dir), help=f"results folder (default {output_dir}{suffix})"
        )
    if quick is not None:
        parser.add_argument("--quick", action="store_true", help=quick)


def apply_quick(args: argparse.Namespace, settings: dict[str, Any], output_dir: str | None = None) -> None:
    """
    With ``--quick``: set each of ``settings`` on ``args`` and, when ``--output-dir`` is still ``output_dir`` (its
    default), use ``<output_dir>_quick`` instead; without it, nothing.

    :param args: the parsed arguments
    :param settings: the quick run's values, by argument name (``"gradient_steps"`` for ``--gradient-steps``)
    :param output_dir: the script's default output folder, as given to :func:`add_common_arguments`
    """
    if not args.quick:
        return
    for name, value in settings.items():
        setattr(args, name, value)
    if output_dir is not None and args.output_dir == Path(output_dir):
        args.output_dir = Path(f"{output_dir}_quick")


def start_run(args: argparse.Namespace, settings: dict[str, Any], output_dir: str) -> Path:
    """
    What a run that writes to ``--output-dir`` does first: :func:`apply_quick`, create the folder, set the threads.

    :param args: the parsed arguments
    :param settings: the quick run's values (see :func:`apply_quick`)
    :param output_dir: the script's default output folder
    :return: the output folder
    """
    apply_quick(args, settings, output_dir)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    set_threads(args.threads)
    return args.output_dir


def set_threads(threads: int) -> None:
    """
    Use ``threads`` torch threads (0: leave torch's default).

    :param threads: number of threads
    """
    if threads > 0:
        th.set_num_threads(threads)


def parse_settings(parser: argparse.ArgumentParser, flag: str, items: list[str]) -> dict[str, Any]:
    """
    Settings given as ``KEY=VALUE`` on the command line (e.g. ``--novelty episode_fraction=0.25 along_path=True``).

    :param parser: for the error
    :param flag: the flag the items came with, for the error
    :param items: the items, each ``KEY=VALUE`` with the value a Python literal (``0.25``, ``True``)
    :return: the settings, by key
    """
    settings: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"{flag}: KEY=VALUE expected, got {item!r}")
        try:
            settings[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            parser.error(f"{flag} {item}: the value must be a Python literal")
    return settings
