"""A short run's TensorBoard event file has every loss term, the schedules, the rewards and the figure."""

import glob

from stable_baselines3.common.env_util import make_vec_env
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_crar import CRAR
from sb3_crar.plotting import AbstractStatePlotCallback


def test_tensorboard_has_every_loss_and_the_figure(tmp_path):
    env = make_vec_env("CRAR/Catcher-v0", n_envs=1, seed=0)
    model = CRAR(
        "CnnPolicy",
        env,
        buffer_size=300,
        learning_starts=95,  # 105 gradient steps: train/planning_agreement is measured every 100
        batch_size=8,
        planning_depth=1,
        interpretability_directions={0: [1.0, 1.0], 1: [-1.0, 1.0]},
        tensorboard_log=str(tmp_path),
        seed=0,
    )
    catcher = env.envs[0].unwrapped
    observations, states = catcher.enumerate_states()
    labels = ["ball left" if col == 0 else "ball right" for col in states[:, 1]]
    model.learn(200, log_interval=1, callback=AbstractStatePlotCallback(observations, labels, plot_freq=100))
    (run,) = glob.glob(str(tmp_path / "CRAR_1" / "events*"))
    events = EventAccumulator(run)
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    for term in ["mf", "reward", "discount", "transition", "random_pairs", "successive_pairs", "ball", "interpretability"]:
        assert f"train/{term}_loss" in scalars
    expected = {
        "train/loss",
        "train/learning_rate",
        "rollout/exploration_rate",
        "rollout/ep_rew_mean",
        "train/planning_agreement",
    }
    assert expected <= scalars
    assert "abstract_states" in events.Tags()["images"]
