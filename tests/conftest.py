"""
What the tests share: one torch thread (the suite stays fast when the machine's 2 cores are shared), full-fp32
convolutions on CUDA (no TF32: the tests compare code paths to fp32 accuracy, as on the CPU), the tiny CRAR settings
of the short training runs, ``make_crar`` (a CRAR model, MlpPolicy on CartPole unless told otherwise) and the helper
that runs an example script.
"""

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch as th
from gymnasium import Env
from stable_baselines3.common.vec_env import VecEnv

from sb3_crar import CRAR

ROOT = Path(__file__).resolve().parents[1]

#: A replay buffer of 400, 30 gradient steps in a 300-step ``learn()``, batch 8, a target refresh every 20 steps.
TINY_SETTINGS: dict[str, Any] = dict(buffer_size=400, learning_starts=270, batch_size=8, target_update_interval=20)


def pytest_configure(config):
    th.set_num_threads(1)
    # cuDNN convolutions default to TF32 on Ampere and later GPUs (about 1e-3 relative error): the equivalence tests
    # (e.g. tests/test_step_equivalence.py, the optimised step against a plain reference) need fp32. No effect on a CPU.
    th.backends.cudnn.allow_tf32 = False


@pytest.fixture
def make_crar() -> Callable[..., CRAR]:
    """
    Build CRAR models: ``make_crar(policy="MlpPolicy", env="CartPole-v1", *, tiny=False, **kwargs)`` is
    ``CRAR(policy, env, **kwargs)``; ``tiny=True`` merges :data:`TINY_SETTINGS` in first (``kwargs`` win).

    :return: the builder
    """

    def make(
        policy: str | type = "MlpPolicy", env: str | Env | VecEnv = "CartPole-v1", *, tiny: bool = False, **kwargs: Any
    ) -> CRAR:
        return CRAR(policy, env, **((TINY_SETTINGS if tiny else {}) | kwargs))

    return make


@pytest.fixture
def run_example() -> Callable[..., subprocess.CompletedProcess]:
    """
    Run an example script, ``python -m examples.<module>``, in a subprocess from the repository root, one OpenMP
    thread, and check that it succeeds.

    :return: ``run(module, *args, timeout=300)`` (``module`` as in ``"catcher"``), which returns the completed process
        (its output captured as text)
    """

    def run(module: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        completed = subprocess.run(
            [sys.executable, "-m", f"examples.{module}", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        assert completed.returncode == 0, completed.stderr[-3000:]
        return completed

    return run
