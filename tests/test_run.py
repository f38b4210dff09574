"""Tiny training runs: every env, both policies, VecEnvs, set_env, progress bar, both loss modes, determinism."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv


@pytest.mark.parametrize(
    "env_id, policy_kwargs",
    [
        ("CRAR/SimpleMaze-v0", dict(latent_dim=2)),
        ("CRAR/Catcher-v0", dict(latent_dim=3)),
        ("CRAR/KeyMaze-v0", dict(latent_channels=3)),
    ],
)
def test_cnn_policy_learns_on_each_env(env_id, policy_kwargs, make_crar):
    model = make_crar("CnnPolicy", env_id, policy_kwargs=policy_kwargs, planning_depth=2, seed=0, tiny=True)
    model.learn(300)
    assert model._n_updates == 300 - 270
    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and 0 <= action[0] < model.action_space.n


def test_mlp_policy_on_cartpole(make_crar):
    model = make_crar(planning_depth=1, seed=0, tiny=True)
    model.learn(300)
    assert model.policy.latent_shape == (3,)


def test_vec_env_with_two_envs_and_progress_bar(make_crar):
    env = make_vec_env("CRAR/Catcher-v0", n_envs=2, seed=0)
    model = make_crar("CnnPolicy", env, seed=0, tiny=True)
    model.learn(300, progress_bar=True)
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2,)


@pytest.mark.parametrize("policy, env_id", [("MlpPolicy", "CartPole-v1"), ("CnnPolicy", "CRAR/Catcher-v0")])
def test_set_env(policy, env_id, make_crar):
    """SB3's convention (sb3-contrib's test_set_env): learning goes on in another VecEnv, or in a plain env it wraps."""
    model = make_crar(policy, make_vec_env(env_id, n_envs=1, seed=0), planning_depth=1, seed=0, tiny=True, learning_starts=100)
    model.learn(110)  # each learn() a new run of 10 gradient steps
    model.set_env(make_vec_env(env_id, n_envs=1, seed=1))  # another VecEnv
    model.learn(110)
    n_updates = model._n_updates
    model.set_env(gym.make(env_id))  # a plain env, wrapped by set_env
    assert isinstance(model.get_env(), DummyVecEnv)
    model.learn(110)
    assert model._n_updates > n_updates


def test_every_loss_is_logged(tmp_path, make_crar):
    model = make_crar(interpretability_directions={0: [1.0, 0.0]}, seed=0, tiny=True)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for term in ["mf", "reward", "discount", "transition", "random_pairs", "successive_pairs", "ball", "interpretability"]:
        assert f"train/{term}_loss" in header
    assert "train/loss" in header and "train/learning_rate" in header


def test_separate_mode_steps_one_optimizer_per_term(make_crar):
    model = make_crar(loss_mode="separate", loss_weights={"random_pairs": 0.0}, seed=0, tiny=True)
    assert set(model.term_optimizers) == {"mf", "reward", "discount", "transition", "successive_pairs", "ball"}
    before = [p.detach().clone() for p in model.policy.online_parameters()]
    model.learn(300)
    after = list(model.policy.online_parameters())
    assert any(not th.equal(a, b) for a, b in zip(before, after, strict=True))
    # β is applied as a learning-rate ratio in this mode
    lr = model.current_learning_rate()
    assert model.term_optimizers["successive_pairs"].param_groups[0]["lr"] == pytest.approx(0.2 * lr)


def test_step_decay_of_the_learning_rate(make_crar):
    model = make_crar(lr_decay_factor=0.5, lr_decay_interval=12, seed=0, tiny=True)
    model.learn(300)  # 30 gradient steps: two decays (after 12 and 24 steps)
    assert model.current_learning_rate() == pytest.approx(5e-4 * 0.25)
    # the optimizer's rate was set before the last step (29 updates done then)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(5e-4 * 0.25)


def test_sb3_schedule_is_accepted(make_crar):
    model = make_crar(learning_rate=lambda progress: 1e-3 * progress, seed=0, tiny=True)
    model.learn(300)
    assert model.policy.optimizer.param_groups[0]["lr"] < 1e-3


def test_target_network_refresh_counts_gradient_steps(make_crar):
    model = make_crar(seed=0, tiny=True, target_update_interval=1000)
    model.learn(300)
    online = list(model.policy.online_target_sources())
    target = list(model.policy.target_parameters())
    assert not all(th.equal(a, b) for a, b in zip(online, target, strict=True))  # 30 updates < 1000: not refreshed
    model.target_update_interval = 10
    model.train(10, 8)
    assert all(th.equal(a, b) for a, b in zip(online, target, strict=True))


def test_same_seed_same_numbers(make_crar):
    def run(seed: int) -> tuple[np.ndarray, float]:
        model = make_crar("CnnPolicy", "CRAR/Catcher-v0", planning_depth=1, seed=seed, tiny=True)
        model.learn(300)
        params = th.cat([p.detach().flatten() for p in model.policy.parameters()]).cpu().numpy()
        return params, model.logger.name_to_value["train/loss"]

    params_a, loss_a = run(3)
    params_b, loss_b = run(3)
    np.testing.assert_array_equal(params_a, params_b)
    assert loss_a == loss_b


def test_device_auto(make_crar):
    model = make_crar(device="auto", seed=0, tiny=True)
    expected = "cuda" if th.cuda.is_available() else "cpu"
    assert model.device.type == expected
    assert next(model.policy.parameters()).device.type == expected


def test_identity_env_reaches_sb3s_reward_threshold():
    """
    A learning check on SB3's IdentityEnv (reward 1 when the action repeats the observation, 100 steps an episode):
    the threshold SB3's and sb3-contrib's identity tests hold DQN-style algorithms to, 90 of 100, after 1500 steps.
    A uniformly random policy scores 25 on average; the untrained model scores below the threshold.
    """
    from stable_baselines3.common.envs import IdentityEnv
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_crar import CRAR

    env = IdentityEnv(4)
    model = CRAR(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        gamma=0.4,
        learning_starts=0,
        batch_size=256,
        train_freq=2,
        target_update_interval=10,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
    )
    untrained, _ = evaluate_policy(model, env, n_eval_episodes=20, warn=False)
    model.learn(1500)
    trained, _ = evaluate_policy(model, env, n_eval_episodes=20, warn=False)
    assert float(untrained) < 90 <= float(trained)
