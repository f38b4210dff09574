"""
The batched planner against a plain recursive implementation of the paper's equations (section "Planning"), node by
node: ``sb3_crar._reference.reference_plan``, the reference the benchmark times it against too.
"""

import dataclasses
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_crar._reference import reference_plan
from sb3_crar.planning import (
    MAX_PLANNING_NODES,
    PlanningField,
    PlanningSettings,
    check_planning_tree,
    plan,
    resolve_branching,
    tree_size,
)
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
    env.observation_space.seed(0)  # SB3's seed reaches the action space and the env, not the observation space
    obs = np.stack([env.observation_space.sample() for _ in range(4)])
    with th.no_grad():
        x = model.policy.encode(th.as_tensor(obs, device=model.device))
        expected, _ = reference_plan(model.policy, x, resolve_branching(None, 2, 2))
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, expected.cpu().numpy())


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
    obs = th.randint(0, 256, (5, 1, 48, 48), dtype=th.uint8, device=policy.device)
    actions = th.tensor([0, 1, 2, 3, 1], device=policy.device)
    with th.no_grad():
        x = policy.encode(obs)
        reward, discount, x_next = policy.model_step(x, actions)
        th.testing.assert_close(reward, policy.reward(x, actions))
        th.testing.assert_close(discount, policy.discount(x, actions))
        th.testing.assert_close(x_next, policy.next_state(x, actions))


class HandModel:
    """
    A model whose functions are simple enough to plan with by hand: a scalar abstract state, three actions moving it
    by a - 1 (-1, 0, +1), reward ρ(x, a) = x + a - 1 (the new position), discount g = 0.5, and Q(x, ·) = (0, 2, 1)
    whatever x, so that Q ranks the actions 1, 2, 0 while the reward ranks them 2, 1, 0.
    """

    n_actions = 3

    def q_values(self, x: th.Tensor) -> th.Tensor:
        return th.tensor([0.0, 2.0, 1.0], device=x.device).expand(x.shape[0], 3)

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return x + (actions.to(x.dtype) - 1.0)[:, None]

    def reward(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return x[:, 0] + actions.to(x.dtype) - 1.0

    def discount(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return th.full((x.shape[0],), 0.5, device=x.device)


# Worked out by hand from the paper's equations (section "Planning"), with u = a - 1 and b actions expanded below the
# root. A*(x) always holds action 1 (the best by Q), so V_0 = max_{A*} Q = 2 and
#   Q̂^1(x, a) = (x + u) + 0.5 · 2                              = x + a
#   Q̂^2(x, a) = (x + u) + 0.5 · max_{a' ∈ A*} (x + u + a')      = 1.5 (x + u) + 0.5 c,  c = 1 (b = 1: A* = {1}), 2 (b = 2)
#   Q̂^3(x, a) = (x + u) + 0.5 · max_{a' ∈ A*} Q̂^2(x + u, a')    = 1.75 (x + u) + 0.25 (b = 1), + 1.25 (b = 2)
# and Q_plan^D = Σ_{d=0..D} Q̂^d with Q̂^0 = (0, 2, 1). At x = 0 and x = 2:
HAND_Q_PLAN = {
    # branching: ([Q_plan at x = 0], [Q_plan at x = 2])
    (3, 1): ([-1.0, 3.5, 5.0], [4.0, 8.5, 10.0]),  # D = 2, b = 1
    (3, 2): ([-0.5, 4.0, 5.5], [4.5, 9.0, 10.5]),  # D = 2, b = 2
    (3, 1, 1): ([-2.5, 3.75, 7.0], [6.0, 12.25, 15.5]),  # D = 3, b = 1
    (3, 2, 2): ([-1.0, 5.25, 8.5], [7.5, 13.75, 17.0]),  # D = 3, b = 2
    # only the best action by Q expanded at the root: the others get -inf; D = 2, b = 1 below
    (1, 1): ([-np.inf, 3.5, -np.inf], [-np.inf, 8.5, -np.inf]),
}


@pytest.mark.parametrize("branching", list(HAND_Q_PLAN))
def test_q_plan_of_a_model_worked_out_by_hand(branching):
    x = th.tensor([[0.0], [2.0]])
    actions, q_plan = plan(HandModel(), x, list(branching))
    np.testing.assert_allclose(q_plan.numpy(), np.array(HAND_Q_PLAN[branching]), rtol=0, atol=1e-6)
    # greedy on Q acts 1; planning acts 2 (the reward's choice) wherever it expands it
    expected = 1 if branching[0] == 1 else 2
    assert actions.tolist() == [expected, expected]
    assert plan(HandModel(), x, [])[0].tolist() == [1, 1]


def test_resolve_branching_by_hand():
    # None: all actions at the root and 2 below; an int b: all at the root and b below; a list: as given
    assert resolve_branching(None, 3, 3) == [3, 2, 2] and resolve_branching(None, 3, 1) == [1, 1, 1]
    assert resolve_branching(1, 3, 3) == [3, 1, 1] and resolve_branching(2, 2, 3) == [3, 2]
    assert resolve_branching([1, 1, 3], 2, 3) == [1, 1] and resolve_branching(2, 0, 3) == []
    assert tree_size([3, 2, 2]) == 1 + 3 + 6 + 12 and tree_size([]) == 1


@pytest.mark.parametrize("branching", [[3, 2, 2, 2, 2, 2], [3, 1, 1, 1, 1, 1], [2, 2, 1, 2, 1, 2]])
def test_depth_6_matches_the_recursive_reference(branching):
    model = RandomModel(latent_dim=2, n_actions=3, seed=7)
    x = th.randn(3, 2, generator=th.Generator().manual_seed(6)) * 2
    with th.no_grad():
        actions, q_plan = plan(model, x, branching)
        expected_actions, expected_q = reference_plan(model, x, branching)
    np.testing.assert_array_equal(actions.numpy(), expected_actions.numpy())
    np.testing.assert_allclose(q_plan.numpy(), expected_q.numpy(), rtol=1e-5, atol=1e-5)
    _, hand_q = reference_plan(HandModel(), th.tensor([[0.0]]), [3, 2, 2])
    np.testing.assert_allclose(hand_q.numpy()[0], HAND_Q_PLAN[(3, 2, 2)][0], atol=1e-6)  # the reference agrees too


class FusedHandModel(HandModel):
    """The hand model with only a fused ``model_step``: its three separate functions must not be called."""

    def __init__(self) -> None:
        self.fused_calls = 0

    def model_step(self, x: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        self.fused_calls += 1
        return HandModel.reward(self, x, actions), HandModel.discount(self, x, actions), HandModel.next_state(self, x, actions)

    def reward(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        raise AssertionError("the fused model_step must be used")

    discount = next_state = reward


def test_plan_uses_the_fused_model_step():
    model = FusedHandModel()
    _, q_plan = plan(model, th.tensor([[0.0], [2.0]]), [3, 2, 2])
    np.testing.assert_allclose(q_plan.numpy(), np.array(HAND_Q_PLAN[(3, 2, 2)]), rtol=0, atol=1e-6)
    assert model.fused_calls == 3  # once per level


def hand_model_based_q_plan(x: float, branching: list[int], seed: int) -> list[float]:
    """
    Q_plan of the pure model-based planner on :class:`HandModel` from one root ``x``, its random branches drawn as the
    planner draws them (one ``rand`` per level, the root's included, the ``b`` best scores of each node), the
    leaf value 0 and the backup of the paper written out node by node.
    """
    generator = th.Generator().manual_seed(seed)
    widths = [1]
    for b in branching:
        widths.append(widths[-1] * b)
    chosen = [th.rand((widths[level], 3), generator=generator).topk(b, dim=1).indices for level, b in enumerate(branching)]

    def value(level: int, node: int, position: float, k: int) -> float:
        """max over the node's chosen actions of Q̂^k, Q̂^0 = 0"""
        if k == 0:
            return 0.0
        return max(q_hat(level, node, i, position, k) for i in range(branching[level]))

    def q_hat(level: int, node: int, i: int, position: float, k: int) -> float:
        u = int(chosen[level][node, i]) - 1
        return (position + u) + 0.5 * value(level + 1, node * branching[level] + i, position + u, k - 1)

    q_plan = [-np.inf] * 3
    for i in range(branching[0]):
        a = int(chosen[0][0, i])
        q_plan[a] = sum(q_hat(0, 0, i, x, d) for d in range(1, len(branching) + 1))
    return q_plan


@pytest.mark.parametrize("branching", [[3, 2], [2, 2, 1], [1, 3], [3, 1, 2]])
def test_pure_model_based_planner_by_hand(branching):
    """The random branches come from the generator: the same seed gives the same tree, another seed another one."""
    q_plans = {}
    for seed in (0, 1, 2, 0):
        _, q_plan = plan(
            HandModel(), th.tensor([[0.5]]), branching, model_based_only=True, generator=th.Generator().manual_seed(seed)
        )
        expected = hand_model_based_q_plan(0.5, branching, seed)
        np.testing.assert_allclose(q_plan.numpy()[0], expected, rtol=0, atol=1e-6)
        q_plans.setdefault(seed, q_plan)
        th.testing.assert_close(q_plan, q_plans[seed])
    assert any(not th.equal(q_plans[0], q_plans[seed]) for seed in (1, 2))


@pytest.mark.parametrize("model_based_only", [False, True])
@pytest.mark.parametrize("branching", [[3, 2], [2, 2]])
def test_plan_makes_its_tensors_on_the_model_device(model_based_only, branching):
    """
    Every tensor the planner makes is on its inputs' device, not torch's default one: with a CPU model and the default
    device set elsewhere ("meta", standing in for a GPU), the plan is the one made on the CPU.
    """
    x = th.tensor([[0.0], [2.0]])
    expected = plan(HandModel(), x, branching, model_based_only, th.Generator().manual_seed(0))
    previous = th.get_default_device()
    th.set_default_device("meta")
    try:
        actions, q_plan = plan(HandModel(), x, branching, model_based_only, th.Generator().manual_seed(0))
    finally:
        th.set_default_device(previous)
    assert actions.device.type == q_plan.device.type == "cpu"
    th.testing.assert_close(q_plan, expected[1])
    th.testing.assert_close(actions, expected[0])


ADVICE = "lower planning_depth or planning_branching, or raise max_planning_nodes"


def test_check_planning_tree_at_its_boundaries():
    # a chain of max_nodes nodes passes; one level more is refused before anything is resolved
    assert check_planning_tree(None, 4, 1, 5) == [1, 1, 1, 1]
    message = (
        f"planning_depth=5: the planning tree has at least 6 nodes per observation, more than max_planning_nodes=5; {ADVICE}"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_planning_tree(None, 5, 1, 5)
    with pytest.raises(
        ValueError, match=re.escape("at least 1,000,001 nodes per observation, more than max_planning_nodes=1,000")
    ):
        check_planning_tree(None, 10**6, 1, 1000)
    assert check_planning_tree(None, 0, 4, 1) == [] and check_planning_tree(2, 1, 2, 3) == [2]
    # the tree refused as soon as it is over max_nodes, its size and branching in the message
    message = (
        f"planning_depth=2, planning_branching=[3, 2]: the planning tree has 10 nodes per observation (branching [3, 2]), "
        f"more than max_planning_nodes=9; {ADVICE}"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_planning_tree([3, 2], 2, 3, 9)
    assert check_planning_tree([3, 2], 2, 3, 10) == [3, 2]
    with pytest.raises(
        ValueError, match=re.escape("has 4 nodes per observation (branching [3]), more than max_planning_nodes=3;")
    ):
        check_planning_tree(3, 1, 3, 3)
    # the branching shown: its first 8 levels, "..." after them
    with pytest.raises(ValueError, match=re.escape(f"has 511 nodes per observation (branching {[2] * 8}), more than")):
        check_planning_tree([2] * 8, 8, 2, 510)
    with pytest.raises(ValueError, match=re.escape(f"has 1,023 nodes per observation (branching {[2] * 8}...), more than")):
        check_planning_tree([2] * 9, 9, 2, 1022)
    # the size counted up to 1000 levels; past them, only that it is over the limit
    with pytest.raises(ValueError, match=re.escape(f"has {2**1001 - 1:,} nodes per observation")):
        check_planning_tree(2, 1000, 2, 10**6)
    with pytest.raises(ValueError, match=re.escape("has more than 1,000,000 nodes per observation")):
        check_planning_tree(2, 1001, 2, 10**6)


def test_check_planning_tree_checks_its_settings():
    with pytest.raises(ValueError, match=re.escape("max_planning_nodes: must be an integer >= 1 (e.g. 10**7), got 0")):
        check_planning_tree(None, 1, 4, 0)
    with pytest.raises(ValueError, match=re.escape("max_planning_nodes: must be an integer >= 1 (e.g. 10**7), got 2.0")):
        check_planning_tree(None, 1, 4, 2.0)  # type: ignore[arg-type]
    # a depth that is not an integer: refused by the depth check, not compared with max_nodes
    with pytest.raises(ValueError, match=re.escape("planning_depth: must be an integer >= 0, got '3'")):
        check_planning_tree(None, "3", 4, 100)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=re.escape("planning_depth: must be an integer >= 0, got -1")):
        check_planning_tree(None, -1, 4, 100)


def test_resolve_branching_refuses_invalid_settings():
    with pytest.raises(ValueError, match=re.escape("planning_depth: must be an integer >= 0, got -1")):
        resolve_branching(None, -1, 4)
    for branching in ([2, 1.5], [True, 1]):
        message = f"planning_branching: a list must hold integers, one per tree level, got {branching!r}"
        with pytest.raises(TypeError, match=f"^{re.escape(message)}$"):
            resolve_branching(branching, 2, 4)  # type: ignore[arg-type]
    message = "planning_branching: a list needs one entry per tree level (at least planning_depth=3), got [2, 2]"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        resolve_branching([2, 2], 3, 4)
    for branching in ("2", 2.0, True):
        message = f"planning_branching: expected None, an int or a list of ints, got {branching!r}"
        with pytest.raises(TypeError, match=f"^{re.escape(message)}$"):
            resolve_branching(branching, 1, 4)  # type: ignore[arg-type]
    # every factor in [1, n_actions], the unused entries of a list and an int at depth 0 or 1 included
    for branching, depth in ((0, 2), (5, 2), (5, 1), (5, 0), ([4, 5], 2), ([0], 1), ([4, 2, 9], 2), ((4, 0), 2)):
        message = f"planning_branching: each branching factor must be in [1, n_actions=4], got {branching!r}"
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            resolve_branching(branching, depth, 4)  # type: ignore[arg-type]
    assert resolve_branching(4, 2, 4) == [4, 4] and resolve_branching([1, 4], 2, 4) == [1, 4]
    assert resolve_branching((4, 1), 2, 4) == [4, 1] and resolve_branching(None, 1, 4) == [4]
    levels = resolve_branching(np.int64(2), 3, 4)
    assert levels == [4, 2, 2] and all(type(b) is int for b in levels)
    assert all(type(b) is int for b in resolve_branching([np.int64(4), np.int64(1)], 2, 4))


def test_planning_settings_are_checked_when_built():
    settings = PlanningSettings()
    assert (settings.depth, settings.branching, settings.max_nodes) == (1, None, MAX_PLANNING_NODES)
    settings = PlanningSettings(depth=np.int64(0), max_nodes=np.int64(1))  # type: ignore[arg-type]
    assert type(settings.depth) is int and type(settings.max_nodes) is int and (settings.depth, settings.max_nodes) == (0, 1)
    with pytest.raises(ValueError, match=re.escape("planning_depth: must be an integer >= 0, got -1")):
        PlanningSettings(depth=-1)
    with pytest.raises(ValueError, match=re.escape("planning_depth: must be an integer >= 0, got 1.0")):
        PlanningSettings(depth=1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=re.escape("max_planning_nodes: must be an integer >= 1 (e.g. 10**7), got 0")):
        PlanningSettings(max_nodes=0)
    # a list or a tuple is held as a list of its own; an int as it is
    given = [4, 2]
    settings = PlanningSettings(depth=2, branching=given)
    given.append(1)
    assert settings.branching == [4, 2] and type(settings.branching) is list
    assert PlanningSettings(branching=(4, 2)).branching == [4, 2]  # type: ignore[arg-type]
    assert type(PlanningSettings(branching=(4, 2)).branching) is list  # type: ignore[arg-type]
    assert PlanningSettings(branching=3).branching == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.depth = 3  # type: ignore[misc]


def test_planning_settings_check_and_replace():
    assert PlanningSettings(depth=3, max_nodes=29).check(4) == [4, 2, 2]
    assert PlanningSettings(depth=2, branching=[3, 1]).check(3) == [3, 1]
    with pytest.raises(ValueError, match=r"29 nodes .*max_planning_nodes=28"):
        PlanningSettings(depth=3, max_nodes=28).check(4)
    with pytest.raises(ValueError, match="n_actions=2"):
        PlanningSettings(depth=2, branching=3).check(2)
    settings = PlanningSettings(depth=2, branching=1, max_nodes=50)
    assert settings.replace(depth=3) == PlanningSettings(depth=3, branching=1, max_nodes=50)
    assert settings.replace(planning_depth=4, planning_branching=[2, 2, 2, 2], max_planning_nodes=99) == PlanningSettings(
        depth=4, branching=[2, 2, 2, 2], max_nodes=99
    )
    assert settings.replace(max_nodes=7, branching=None) == PlanningSettings(depth=2, max_nodes=7)
    assert settings == PlanningSettings(depth=2, branching=1, max_nodes=50)  # a copy: the settings unchanged
    with pytest.raises(ValueError, match="max_planning_nodes"):
        settings.replace(max_planning_nodes=0)
    with pytest.raises(TypeError):
        settings.replace(planning_gamma=0.5)


def make_planner() -> Any:
    """An object with ``planning`` settings and their fields as attributes (its fields made here, at test time)."""

    class Planner:
        depth = PlanningField("depth")
        branching = PlanningField("branching")
        nodes = PlanningField("max_nodes")

        def __init__(self) -> None:
            self.planning = PlanningSettings(depth=2, branching=1, max_nodes=50)

    return Planner()


def test_planning_field_reads_and_replaces_the_settings():
    planner = make_planner()
    Planner = type(planner)
    assert (planner.depth, planner.branching, planner.nodes) == (2, 1, 50)
    planner.depth = 5
    assert planner.planning == PlanningSettings(depth=5, branching=1, max_nodes=50)
    planner.nodes = 60
    planner.branching = [2, 1]
    assert planner.planning == PlanningSettings(depth=5, branching=[2, 1], max_nodes=60)
    assert (planner.depth, planner.branching, planner.nodes) == (5, [2, 1], 60)
    with pytest.raises(ValueError, match="planning_depth"):
        planner.depth = -1
    assert planner.planning.depth == 5
    # on the class: the field itself
    assert isinstance(Planner.depth, PlanningField) and Planner.__dict__["nodes"].field == "max_nodes"
    assert Planner.nodes is Planner.__dict__["nodes"]


def test_pure_model_based_planner_follows_the_model_device():
    """The random branches are drawn on the CPU and moved to the model's device ("meta", standing in for a GPU)."""
    x = th.tensor([[0.0], [2.0]], device="meta")
    actions, q_plan = plan(HandModel(), x, [3, 2, 2], model_based_only=True, generator=th.Generator().manual_seed(0))
    assert actions.device.type == q_plan.device.type == "meta" and q_plan.shape == (2, 3) and actions.shape == (2,)
