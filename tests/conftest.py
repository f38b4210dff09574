"""
What the tests share: one torch thread (the suite stays fast when the machine's 2 cores are shared), the tiny CRAR
settings of the short training runs, and the helper that runs an example script.
"""

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch as th

ROOT = Path(__file__).resolve().parents[1]

#: A replay buffer of 400, 30 gradient steps in a 300-step ``learn()``, batch 8, a target refresh every 20 steps.
TINY_SETTINGS = dict(buffer_size=400, learning_starts=270, batch_size=8, target_update_interval=20)


def pytest_configure(config):
    th.set_num_threads(1)


@pytest.fixture
def tiny_settings() -> dict[str, Any]:
    """
    CRAR keyword arguments of a tiny training run (a fresh copy for each test).

    :return: the keyword arguments
    """
    return dict(TINY_SETTINGS)


@pytest.fixture
def run_example() -> Callable[..., subprocess.CompletedProcess]:
    """
    Run ``examples/<script>`` in a subprocess from the repository root, one OpenMP thread, and check that it succeeds.

    :return: ``run(script, *args, timeout=300)``, which returns the completed process (its output captured as text)
    """

    def run(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        completed = subprocess.run(
            [sys.executable, str(ROOT / "examples" / script), *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        assert completed.returncode == 0, completed.stderr[-3000:]
        return completed

    return run
