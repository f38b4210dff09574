"""
The plotting functions write PNGs with no display (and without touching matplotlib's backend), and the callback logs
an image to TensorBoard.
"""

import glob
import os
import subprocess
import sys

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from sb3_crar import CRAR
from sb3_crar.plotting import AbstractStatePlotCallback, save_abstract_state_figure


def _maze_states(model):
    env = model.get_env().envs[0].unwrapped
    observations, states = env.enumerate_states()
    labels = [env.region(int(r), int(c)) for r, c in states]
    return observations, labels


def test_png_is_written_for_2d_and_3d(tmp_path):
    for latent_dim in (2, 3):
        model = CRAR("CnnPolicy", make_vec_env("CRAR/SimpleMaze-v0", n_envs=1), policy_kwargs=dict(latent_dim=latent_dim))
        observations, labels = _maze_states(model)
        path = save_abstract_state_figure(tmp_path / f"maze{latent_dim}.png", model.policy, observations, labels)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.pyplot as plt

    assert plt.get_fignums() == []  # drawn outside pyplot: nothing left open


def test_importing_plotting_leaves_the_backend_alone():
    code = "import matplotlib, sb3_crar.plotting; print(matplotlib.get_backend())"
    env = {**os.environ, "MPLBACKEND": "svg", "OMP_NUM_THREADS": "1"}
    completed = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr[-3000:]
    assert completed.stdout.strip().lower() == "svg"


def test_callback_logs_an_image_to_tensorboard(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = CRAR(
        "CnnPolicy",
        make_vec_env("CRAR/SimpleMaze-v0", n_envs=1),
        policy_kwargs=dict(latent_dim=2),
        buffer_size=100,
        learning_starts=10,
        batch_size=4,
        tensorboard_log=str(tmp_path),
    )
    observations, labels = _maze_states(model)
    model.learn(20, callback=AbstractStatePlotCallback(observations, np.array(labels), plot_freq=10))
    events = EventAccumulator(glob.glob(str(tmp_path / "CRAR_1" / "events*"))[0])
    events.Reload()
    assert "abstract_states" in events.Tags()["images"]
