"""
The batched planner against a plain recursive implementation of the paper's equations (section "Planning"), node by
node: ``sb3_crar._reference.reference_plan``, the reference the benchmark times it against too.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_crar._reference import reference_plan
from sb3_crar.planning import MAX_PLANNING_NODES, check_planning_tree, plan, resolve_branching, tree_size
from sb3_crar.policies import CnnPolicy


class RandomModel(nn.Module):
    """Small random networks with the planner's interface."""

    def __init__(self, latent_dim: int, n_actions: int, seed: int):
        super().__init__()
        th.manual_seed(seed)
        self.n_actions = n_actions
        self.q = nn.Sequential(nn.Linear(latent_dim, 16), nn.Tanh(), nn.Linear(16, n_actions))
        self.tau = nn.Sequential(nn.Linear(latent_dim + n_actions, 16), nn.Tanh(), nn.Linear(16, latent_dim))
        self.rho = nn.Sequential(nn.Linear(latent_dim + n_actions, 16), nn.Tanh(), nn.Linear(16, 1))
        self.g = nn.Sequential(nn.Linear(latent_dim + n_actions, 16), nn.Sigmoid(), nn.Linear(16, 1))

    def _xa(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return th.cat([x, nn.functional.one_hot(actions.long(), self.n_actions).float()], dim=1)

    def q_values(self, x):
        return self.q(x)

    def next_state(self, x, actions):
        return x + self.tau(self._xa(x, actions))

    def reward(self, x, actions):
        return self.rho(self._xa(x, actions)).squeeze(-1)

    def discount(self, x, actions):
        return self.g(self._xa(x, actions)).squeeze(-1)


@pytest.mark.parametrize("depth", [0, 1, 2, 3])
@pytest.mark.parametrize("branching", [None, 1, 3, [2, 2, 2]])
@pytest.mark.parametrize("seed", [0, 1])
def test_batched_planner_matches_recursive(depth, branching, seed):
    n_actions, batch = 4, 5
    model = RandomModel(latent_dim=3, n_actions=n_actions, seed=seed)
    x = th.randn(batch, 3, generator=th.Generator().manual_seed(100 + seed)) * 2
    levels = resolve_branching(branching, depth, n_actions)
    with th.no_grad():
        actions, q_plan = plan(model, x, levels)
        expected_actions, expected_q = reference_plan(model, x, levels)
    np.testing.assert_array_equal(actions.numpy(), expected_actions.numpy())
    np.testing.assert_allclose(q_plan.numpy(), expected_q.numpy(), rtol=1e-5, atol=1e-5)


def test_planner_on_a_structured_policy_matches_recursive():
    """The real CRAR heads with a structured C x 8 x 8 abstract state."""
    obs_space = spaces.Box(0, 255, (1, 48, 48), np.uint8)
    th.manual_seed(3)
    policy = CnnPolicy(obs_space, spaces.Discrete(4), lambda _: 1e-3, latent_channels=3)
    obs = th.as_tensor(np.random.default_rng(0).integers(0, 256, (3, 1, 48, 48)), dtype=th.uint8)
    levels = resolve_branching(None, 3, 4)
    with th.no_grad():
        x = policy.encode(obs)
        assert x.shape == (3, 3, 8, 8)
        actions, q_plan = plan(policy, x, levels)
        expected_actions, expected_q = reference_plan(policy, x, levels)
    np.testing.assert_array_equal(actions.numpy(), expected_actions.numpy())
    np.testing.assert_allclose(q_plan.numpy(), expected_q.numpy(), rtol=1e-4, atol=1e-5)


def test_depth_zero_is_greedy_in_q():
    model = RandomModel(latent_dim=2, n_actions=3, seed=0)
    x = th.randn(6, 2)
    actions, q_plan = plan(model, x, [])
    assert th.equal(actions, model.q_values(x).argmax(1))
    assert th.equal(q_plan, model.q_values(x))


def test_root_branching_masks_unexpanded_actions():
    model = RandomModel(latent_dim=2, n_actions=4, seed=0)
    x = th.randn(2, 2)
    _, q_plan = plan(model, x, [2, 2])
    assert (th.isinf(q_plan).sum(dim=1) == 2).all()


def test_resolve_branching_defaults():
    assert resolve_branching(None, 0, 4) == []
    assert resolve_branching(None, 3, 4) == [4, 2, 2]
    assert resolve_branching(3, 2, 4) == [4, 3]
    assert resolve_branching([4, 1, 1, 1], 2, 4) == [4, 1]
    assert resolve_branching(None, 2, 1) == [1, 1]


def test_policy_predict_uses_the_planner(make_crar):
    env = gym.make("CartPole-v1")
    model = make_crar(env=env, planning_depth=2, seed=0)
    obs = np.stack([env.observation_space.sample() for _ in range(4)])
    with th.no_grad():
        x = model.policy.encode(th.as_tensor(obs))
        expected, _ = reference_plan(model.policy, x, resolve_branching(None, 2, 2))
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, expected.numpy())


def test_pure_model_based_planner_never_uses_q():
    model = RandomModel(latent_dim=3, n_actions=4, seed=0)
    model.q_values = lambda x: (_ for _ in ()).throw(AssertionError("Q must not be called"))  # type: ignore[assignment]
    x = th.randn(3, 3)
    with th.no_grad():
        actions, q_plan = plan(model, x, [4, 2], model_based_only=True, generator=th.Generator().manual_seed(0))
    assert actions.shape == (3,) and th.isfinite(q_plan).all()


def test_pure_model_based_planner_at_depth_one_is_the_best_reward():
    """With a constant leaf value 0 and D = 1, Q_plan(x, a) = ρ(x, a) + g(x, a) · 0."""
    model = RandomModel(latent_dim=3, n_actions=4, seed=1)
    x = th.randn(5, 3)
    with th.no_grad():
        _, q_plan = plan(model, x, [4], model_based_only=True)
        rewards = th.stack([model.reward(x, th.full((5,), a)) for a in range(4)], dim=1)
    th.testing.assert_close(q_plan, rewards)


@pytest.mark.parametrize("depth", [0, 1, 2, 4])
@pytest.mark.parametrize("branching", [None, 1, 3, [4, 2, 1, 3]])
def test_tree_size_counts_the_nodes_plan_expands(depth, branching):
    model = RandomModel(latent_dim=3, n_actions=4, seed=0)
    expanded = []
    next_state = model.next_state
    model.next_state = lambda x, actions: expanded.append(x.shape[0]) or next_state(x, actions)  # type: ignore[method-assign]
    levels = resolve_branching(branching, depth, 4)
    with th.no_grad():
        plan(model, th.randn(1, 3), levels)
    assert tree_size(levels) == 1 + sum(expanded)


def test_tree_size_values():
    assert tree_size([]) == 1
    assert tree_size([2] * 60) == 2**61 - 1
    assert tree_size([4, 2, 2]) == 1 + 4 + 8 + 16
    assert MAX_PLANNING_NODES == 10**6


def test_check_planning_tree():
    assert check_planning_tree(None, 3, 4, 29) == [4, 2, 2]
    with pytest.raises(ValueError, match=r"planning_depth=3, planning_branching=None: .* 29 nodes .*max_planning_nodes=28"):
        check_planning_tree(None, 3, 4, 28)
    with pytest.raises(ValueError, match="at least 1,000,000,000,001 nodes"):
        check_planning_tree(1, 10**12, 4, 10**6)  # refused before a list of 10^12 levels is built
    with pytest.raises(ValueError, match="max_planning_nodes: must be an integer >= 1"):
        check_planning_tree(None, 1, 4, 0)
    with pytest.raises(ValueError, match="planning_branching"):
        check_planning_tree(5, 2, 4, 100)  # the settings themselves are still checked


@pytest.mark.parametrize("policy_kwargs", [dict(latent_dim=3), dict(latent_channels=3)])
def test_fused_model_step_equals_the_three_heads(policy_kwargs):
    from sb3_crar import CRAR

    policy = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=10, seed=0, policy_kwargs=policy_kwargs).policy
    obs = th.randint(0, 256, (5, 1, 48, 48), dtype=th.uint8)
    actions = th.tensor([0, 1, 2, 3, 1])
    with th.no_grad():
        x = policy.encode(obs)
        reward, discount, x_next = policy.model_step(x, actions)
        th.testing.assert_close(reward, policy.reward(x, actions))
        th.testing.assert_close(discount, policy.discount(x, actions))
        th.testing.assert_close(x_next, policy.next_state(x, actions))
