"""Tiny training runs: every env, both policies, VecEnvs, progress bar, both loss modes, determinism."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_crar import CRAR


@pytest.mark.parametrize(
    "env_id, policy_kwargs",
    [
        ("CRAR/SimpleMaze-v0", dict(latent_dim=2)),
        ("CRAR/Catcher-v0", dict(latent_dim=3)),
        ("CRAR/KeyMaze-v0", dict(latent_channels=3)),
    ],
)
def test_cnn_policy_learns_on_each_env(env_id, policy_kwargs, tiny_settings):
    model = CRAR("CnnPolicy", env_id, policy_kwargs=policy_kwargs, planning_depth=2, seed=0, **tiny_settings)
    model.learn(300)
    assert model._n_updates == 300 - 270
    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and 0 <= action[0] < model.action_space.n


def test_mlp_policy_on_cartpole(tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", planning_depth=1, seed=0, **tiny_settings)
    model.learn(300)
    assert model.policy.latent_shape == (3,)


def test_vec_env_with_two_envs_and_progress_bar(tiny_settings):
    env = make_vec_env("CRAR/Catcher-v0", n_envs=2, seed=0)
    model = CRAR("CnnPolicy", env, seed=0, **tiny_settings)
    model.learn(300, progress_bar=True)
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2,)


def test_every_loss_is_logged(tmp_path, tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", interpretability_directions={0: [1.0, 0.0]}, seed=0, **tiny_settings)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for term in ["mf", "reward", "discount", "transition", "random_pairs", "successive_pairs", "ball", "interpretability"]:
        assert f"train/{term}_loss" in header
    assert "train/loss" in header and "train/learning_rate" in header


def test_separate_mode_steps_one_optimizer_per_term(tiny_settings):
    weights = {"random_pairs": 0.0}
    model = CRAR("MlpPolicy", "CartPole-v1", loss_mode="separate", loss_weights=weights, seed=0, **tiny_settings)
    assert set(model.term_optimizers) == {"mf", "reward", "discount", "transition", "successive_pairs", "ball"}
    before = [p.detach().clone() for p in model.policy.online_parameters()]
    model.learn(300)
    after = list(model.policy.online_parameters())
    assert any(not th.equal(a, b) for a, b in zip(before, after, strict=True))
    # β is applied as a learning-rate ratio in this mode
    lr = model.current_learning_rate()
    assert model.term_optimizers["successive_pairs"].param_groups[0]["lr"] == pytest.approx(0.2 * lr)


def test_step_decay_of_the_learning_rate(tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", lr_decay_factor=0.5, lr_decay_interval=12, seed=0, **tiny_settings)
    model.learn(300)  # 30 gradient steps: two decays (after 12 and 24 steps)
    assert model.current_learning_rate() == pytest.approx(5e-4 * 0.25)
    # the optimizer's rate was set before the last step (29 updates done then)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(5e-4 * 0.25)


def test_sb3_schedule_is_accepted(tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", learning_rate=lambda progress: 1e-3 * progress, seed=0, **tiny_settings)
    model.learn(300)
    assert model.policy.optimizer.param_groups[0]["lr"] < 1e-3


def test_target_network_refresh_counts_gradient_steps(tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", seed=0, **tiny_settings | {"target_update_interval": 1000})
    model.learn(300)
    online = list(model.policy.online_target_sources())
    target = list(model.policy.target_parameters())
    assert not all(th.equal(a, b) for a, b in zip(online, target, strict=True))  # 30 updates < 1000: not refreshed
    model.target_update_interval = 10
    model.train(10, 8)
    assert all(th.equal(a, b) for a, b in zip(online, target, strict=True))


def _run(seed: int, settings: dict) -> tuple[np.ndarray, float]:
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", planning_depth=1, seed=seed, **settings)
    model.learn(300)
    params = th.cat([p.detach().flatten() for p in model.policy.parameters()]).numpy()
    return params, model.logger.name_to_value["train/loss"]


def test_same_seed_same_numbers(tiny_settings):
    params_a, loss_a = _run(3, tiny_settings)
    params_b, loss_b = _run(3, tiny_settings)
    np.testing.assert_array_equal(params_a, params_b)
    assert loss_a == loss_b


def test_device_auto(tiny_settings):
    model = CRAR("MlpPolicy", "CartPole-v1", device="auto", seed=0, **tiny_settings)
    expected = "cuda" if th.cuda.is_available() else "cpu"
    assert model.device.type == expected
    assert next(model.policy.parameters()).device.type == expected
