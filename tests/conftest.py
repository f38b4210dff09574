"""Test settings: one torch thread, so that the suite stays fast when the machine's 2 cores are shared."""

import torch as th


def pytest_configure(config):
    th.set_num_threads(1)
