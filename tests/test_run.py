"""
Tiny training runs: every env, both policies, VecEnvs, set_env, progress bar, both loss modes, determinism; the
planning agreement's value, custom and n-step replay buffers, soft target refreshes, gradient clipping on and off,
and the exploration of ``predict``.
"""

from collections.abc import Callable
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_crar import CRAR, losses
from sb3_crar.offline import collect_random_transitions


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


# -- behaviours of training and acting that the runs above leave out -------------------------------------------------
def zero_output_layer(net: th.nn.Module) -> th.nn.Linear:
    """Zero the weights and bias of a network's last linear layer (in place, so every derived weight is rebuilt)."""
    last = [module for module in net.modules() if isinstance(module, th.nn.Linear)][-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    return last


def set_action_bonus(model: CRAR, bonus: float) -> None:
    """
    Make the reward model ρ(x, a) = 0 for action 0 and a positive constant for action 1 whatever x, and the discount
    model g ≡ 0, so that the depth-1 planner's Q_plan(x, a) = Q(x, a) + ρ(x, a) (the paper's Q_plan^1 with g = 0).
    The constant is ``bonus`` up to rounding (a path of one tanh unit per layer carries the one-hot of action 1).
    """
    zero_output_layer(model.policy.discount_net)
    layers = [module for module in model.policy.reward_net.modules() if isinstance(module, th.nn.Linear)]
    latent = model.policy.latent_dim
    with th.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        layers[0].weight[0, latent + 1] = 1.0  # hidden unit 0 is on for action 1 only
        for layer in layers[1:-1]:
            layer.weight[0, 0] = 1.0
        layers[-1].weight[0, 0] = 1.0
        unit = float(model.policy.reward(th.zeros(1, latent), th.ones(1, dtype=th.long)))
        layers[-1].weight[0, 0] = bonus / unit


def test_planning_agreement_is_the_share_of_planned_actions_that_are_greedy(make_crar: Callable[..., CRAR]) -> None:
    """
    The value of ``planning_agreement``: 1 when the planner must act greedily (ρ ≡ 0 and g ≡ 0 make Q_plan^1 = Q), the
    share of the observations where a reward bonus for action 1 outweighs Q's preference for action 0 otherwise.
    """
    model = make_crar(planning_depth=1, seed=0, buffer_size=10)
    observations = th.as_tensor(np.random.default_rng(0).normal(size=(16, 4)), dtype=th.float32)
    zero_output_layer(model.policy.reward_net)
    zero_output_layer(model.policy.discount_net)
    assert model.planning_agreement(observations) == 1.0
    # Q prefers action 0 everywhere, by a margin d(s) = Q(s, 0) - Q(s, 1) > 0 that differs between observations
    with th.no_grad():
        q_last = [module for module in model.policy.q_net.modules() if isinstance(module, th.nn.Linear)][-1]
        q = model.policy.q_values(model.policy.encode(observations))
        q_last.bias[0] += float((q[:, 1] - q[:, 0]).max()) + 1.0
        q = model.policy.q_values(model.policy.encode(observations))
    margins = (q[:, 0] - q[:, 1]).sort().values
    assert bool((margins > 0).all()) and bool((margins.diff() > 1e-4).all())
    for bonus, agreement in (
        (float(margins[0]) / 2, 1.0),  # below every margin: the planner keeps the greedy action
        (float(margins[7] + margins[8]) / 2, 0.5),  # above the 8 smallest margins: those 8 of 16 switch to action 1
        (float(margins[-1]) + 1.0, 0.0),  # above every margin: every planned action is 1, every greedy one 0
    ):
        set_action_bonus(model, bonus)
        assert model.planning_agreement(observations) == agreement, bonus
        assert model.predict(observations.numpy(), deterministic=True)[0].sum() == round(16 * (1 - agreement))


class CountingBuffer(ReplayBuffer):
    """A replay buffer that counts its samples; ``label`` shows that ``replay_buffer_kwargs`` reach it."""

    def __init__(self, *args: Any, label: str = "", **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.label = label
        self.samples = 0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        self.samples += 1
        return super().sample(batch_size, env)


def test_replay_buffer_class_and_kwargs(make_crar: Callable[..., CRAR]) -> None:
    model = make_crar(replay_buffer_class=CountingBuffer, replay_buffer_kwargs=dict(label="mine"), seed=0, tiny=True)
    buffer = model.replay_buffer
    assert isinstance(buffer, CountingBuffer) and buffer.label == "mine" and buffer.buffer_size == 400
    model.learn(300)
    assert buffer.samples == model._n_updates == 30  # one batch per gradient step


def test_n_step_replay_buffer_discounts_are_the_targets_discounts(make_crar: Callable[..., CRAR]) -> None:
    """
    SB3's n-step buffer gives each sample its own discount (γ^k, k the steps until the episode ends or n): the
    discount model's target and the double-DQN target use it, in place of ``gamma``.
    """
    buffers = pytest.importorskip("stable_baselines3.common.buffers")
    n_step_buffer = getattr(buffers, "NStepReplayBuffer", None)
    if n_step_buffer is None:
        pytest.skip("NStepReplayBuffer needs stable-baselines3 >= 2.6")
    model = make_crar(
        replay_buffer_class=n_step_buffer, replay_buffer_kwargs=dict(n_steps=3, gamma=0.5), gamma=0.9, seed=0, tiny=True
    )
    model.learn(300)  # CartPole: some of the 300 steps end an episode
    assert model._n_updates == 30
    assert model.replay_buffer is not None
    data = model.replay_buffer.sample(256)
    assert data.discounts is not None
    discounts = data.discounts.flatten()
    assert set(discounts.tolist()) <= {0.5, 0.25, 0.125} and 0.125 in discounts.tolist() and len(set(discounts.tolist())) > 1
    not_done = 1.0 - data.dones.flatten()
    policy = model.policy
    with th.no_grad():
        terms = model.compute_losses(data, ["mf", "discount"])
        x, x_next = policy.encode(data.observations), policy.encode(data.next_observations)
        actions = data.actions.long().flatten()
        predicted = policy.discount(x, actions)
        q_taken = policy.q_values(x).gather(1, actions[:, None]).squeeze(1)
        q_target = policy.q_values_target(policy.encode_target(data.next_observations))
        for gamma, same in ((discounts, True), (0.9, False)):
            discount = losses.discount_loss(predicted, gamma * not_done)
            target = losses.double_dqn_target(data.rewards.flatten(), gamma * not_done, policy.q_values(x_next), q_target)
            mf = losses.model_free_loss(q_taken, target)
            assert th.allclose(terms["discount"], discount) is same and th.allclose(terms["mf"], mf) is same


def test_soft_target_refresh_in_training(make_crar: Callable[..., CRAR]) -> None:
    """With ``tau < 1`` the last refresh (at gradient step 30) moves the targets part of the way: not a copy."""
    model = make_crar(tau=0.5, seed=0, tiny=True, target_update_interval=10)
    online_before = [p.detach().clone() for p in model.policy.online_parameters()]
    target_before = [p.detach().clone() for p in model.policy.target_parameters()]
    model.learn(300)
    assert model._n_updates == 30
    online = [p.detach() for p in model.policy.online_target_sources()]
    target = [p.detach() for p in model.policy.target_parameters()]
    assert not all(th.equal(a, b) for a, b in zip(online_before, model.policy.online_parameters(), strict=True))
    assert not any(th.equal(a, b) for a, b in zip(target_before, target, strict=True) if a.numel() > 1)
    assert not any(th.equal(a, b) for a, b in zip(online, target, strict=True) if a.numel() > 1)


def one_sgd_step(model: CRAR, state: dict[str, th.Tensor], max_grad_norm: float | None) -> th.Tensor:
    """One gradient step from ``state`` on the batch of seed 1: the change of the online parameters, flattened."""
    model.policy.load_state_dict(state)
    model.max_grad_norm = max_grad_norm
    np.random.seed(1)
    model.train(1, 8)
    after = th.cat([p.detach().flatten() for p in model.policy.online_parameters()])
    model.policy.load_state_dict(state)
    return after - th.cat([p.detach().flatten() for p in model.policy.online_parameters()])


def test_gradient_clipping_and_no_clipping(make_crar: Callable[..., CRAR]) -> None:
    """
    With plain SGD a step is -lr × the gradient: ``max_grad_norm=None`` steps along the whole gradient; a smaller
    ``max_grad_norm`` shortens the same step to lr × max_grad_norm (lr = 1, so that the step is the gradient itself,
    well above the rounding of the parameters).
    """
    lr = 1.0
    model = make_crar(learning_rate=lr, seed=0, buffer_size=100, policy_kwargs=dict(optimizer_class=th.optim.SGD))
    collect_random_transitions(model, 100)
    model.set_logger(configure(None, [""]))
    state = deepcopy(model.policy.state_dict())
    np.random.seed(1)
    data = model.replay_buffer.sample(8)  # type: ignore[union-attr]
    terms = model.compute_losses(data)
    total = th.stack([model.loss_weights[t] * v for t, v in terms.items()]).sum()
    gradients = th.autograd.grad(total, list(model.policy.online_parameters()), allow_unused=True)
    parameters = list(model.policy.online_parameters())
    gradient = th.cat([th.zeros(p.numel()) if g is None else g.flatten() for g, p in zip(gradients, parameters, strict=True)])
    norm = float(gradient.norm())
    assert norm > 5.0  # above the default max_grad_norm (1.0), so that no clipping differs from the default
    unclipped = one_sgd_step(model, state, None)
    th.testing.assert_close(unclipped, -lr * gradient, rtol=1e-4, atol=1e-6)
    clipped = one_sgd_step(model, state, norm / 10)
    assert float(clipped.norm()) == pytest.approx(lr * norm / 10, rel=1e-3)
    th.testing.assert_close(clipped, unclipped / 10, rtol=1e-3, atol=1e-6)
    assert one_sgd_step(model, state, norm * 10).equal(unclipped)  # a norm under the limit is left as it is


@pytest.mark.parametrize("vectorised", [False, True])
def test_predict_explores_with_the_exploration_rate(vectorised: bool, make_crar: Callable[..., CRAR]) -> None:
    """
    ``predict(deterministic=False)``: with exploration rate 1 the actions are uniformly random over the 4 actions,
    independent across the observations of a batch; with rate 0 they are the planned ones.
    """
    model = make_crar(env=IdentityEnv(4), planning_depth=1, seed=0, buffer_size=10)
    obs = np.array([0, 1, 2, 3, 0, 1, 2, 3]) if vectorised else np.array(2)
    planned, _ = model.predict(obs, deterministic=True)
    assert planned.shape == obs.shape
    model.exploration_rate = 1.0
    actions = np.stack([model.predict(obs, deterministic=False)[0] for _ in range(1000)])
    assert actions.shape == (1000, *obs.shape)
    counts = np.bincount(actions.flatten(), minlength=4)
    n = actions.size
    assert len(counts) == 4 and np.all(np.abs(counts - n / 4) < 5 * np.sqrt(n * 3 / 16)), counts  # within 5 sigma
    if vectorised:  # each observation draws its own action
        assert np.mean([len(set(row)) == 1 for row in actions]) < 0.01
    deterministic = np.stack([model.predict(obs, deterministic=True)[0] for _ in range(20)])
    assert (deterministic == planned).all()  # the exploration rate is for deterministic=False only
    model.exploration_rate = 0.0
    greedy = np.stack([model.predict(obs, deterministic=False)[0] for _ in range(50)])
    assert (greedy == planned).all()
