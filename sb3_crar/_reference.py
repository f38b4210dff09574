"""
A plain recursive planner: the paper's equations (section "Planning") computed node by node, one head call per node
and action, each Q̂^d recomputed from the root. It is the reference that the batched planner
(:func:`sb3_crar.planning.plan`) is tested against (``tests/test_planning.py``) and timed against
(``benchmarks/planning.py``); it is slow by design and is not part of the public API.

    Q̂^0(x, a) = Q(x, a)
    Q̂^d(x, a) = ρ(x, a) + g(x, a) · max_{a' ∈ A*(x')} Q̂^{d-1}(x', a'),   x' = x + τ(x, a)
    Q_plan^D(x, a) = Σ_{d=0..D} Q̂^d(x, a)

with A*(x') the ``branching[level + 1]`` best actions by Q(x', ·).
"""

import torch as th

from sb3_crar.planning import AbstractModel


def reference_q_hat(
    model: AbstractModel, x: th.Tensor, actions: list[int], d: int, level: int, branching: list[int]
) -> th.Tensor:
    """
    Q̂^d(x, a) for the given actions at one node, every head called on one node and one action at a time.

    :param model: the model (a CRAR policy, or anything with the planner's interface)
    :param x: one abstract state, shape ``(1, *latent_shape)``
    :param actions: the actions to evaluate at this node
    :param d: the depth of Q̂
    :param level: the tree level of the node (0: the root)
    :param branching: actions expanded per tree level, root first
    :return: Q̂^d(x, a) for each action, shape ``(len(actions),)``
    """
    if d == 0:
        return model.q_values(x)[0, actions]
    values = []
    for action in actions:
        a = th.tensor([action], device=x.device)
        x_next = model.next_state(x, a)
        q_next = model.q_values(x_next)[0]
        if d == 1:  # max over the b best actions of Q̂^0 = Q is the max of Q
            future = q_next.max()
        else:
            best = q_next.topk(branching[level + 1]).indices.tolist()
            future = reference_q_hat(model, x_next, best, d - 1, level + 1, branching).max()
        values.append(model.reward(x, a)[0] + model.discount(x, a)[0] * future)
    return th.stack(values)


def reference_plan(model: AbstractModel, x: th.Tensor, branching: list[int]) -> tuple[th.Tensor, th.Tensor]:
    """
    Plan from each abstract state separately: Q_plan^D = Σ_{d=0..D} Q̂^d, each Q̂^d computed by its own recursion from
    the root (:func:`reference_q_hat`); actions not expanded at the root get ``-inf``.

    :param model: the model (a CRAR policy, or anything with the planner's interface)
    :param x: root abstract states, shape ``(batch, *latent_shape)``
    :param branching: actions expanded per tree level, root first (its length is the depth D)
    :return: the chosen actions ``(batch,)`` and Q_plan^D ``(batch, n_actions)``
    """
    q_plans = []
    for i in range(x.shape[0]):
        node = x[i : i + 1]
        q_root = model.q_values(node)[0]
        q_plan = th.full_like(q_root, -th.inf)
        root_actions = q_root.topk(branching[0]).indices.tolist() if branching else list(range(q_root.shape[0]))
        total = th.zeros(len(root_actions), device=x.device)
        for d in range(len(branching) + 1):
            total = total + reference_q_hat(model, node, root_actions, d, 0, branching)
        q_plan[root_actions] = total
        q_plans.append(q_plan)
    stacked = th.stack(q_plans)
    return stacked.argmax(dim=1), stacked
