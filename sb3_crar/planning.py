"""
The CRAR planner (paper section "Planning"), batched over observations and over a whole tree level.

With x̂ the abstract state, x̂' = x̂ + τ(x̂, a), and A*(x̂) the ``b`` best actions by Q(x̂, ·) at that node:

    Q̂^0(x̂, a) = Q(x̂, a)
    Q̂^d(x̂, a) = ρ(x̂, a) + g(x̂, a) · max_{a' ∈ A*(x̂')} Q̂^{d-1}(x̂', a')        (d > 0)
    Q_plan^D(x̂, a) = Σ_{d=0..D} Q̂^d(x̂, a),   action = argmax_a Q_plan^D(x̂_t, a)

The tree is expanded once, level by level: level 0 is the root (the observations), and the nodes of level ℓ + 1
are the children of the ``branching[ℓ]`` best actions of each node of level ℓ. Every head is called once per level
on all the nodes of that level (for every observation of the batch at once), never node by node. The A* of a node
does not depend on d, so the same tree serves every Q̂^d of the sum; the backup then computes, for every node and
every remaining depth k, V_k(node) = max_{a' ∈ A*} Q̂^k(node, a').
"""

import dataclasses
from typing import Any, Protocol

import torch as th

from sb3_crar.validation import check_int, is_int


class AbstractModel(Protocol):
    """What the planner needs of a model: the paper's functions of the abstract state."""

    n_actions: int

    def q_values(self, x: th.Tensor) -> th.Tensor: ...

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...

    def reward(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...

    def discount(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...


def model_step(model: AbstractModel, x: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """
    ρ(x, a), g(x, a) and x + τ(x, a): one call of the model's ``model_step`` when it has one (the CRAR policy builds
    the action-conditioned input once for the three heads), else its three functions.

    :param model: the model
    :param x: abstract states
    :param actions: one action per abstract state
    :return: rewards, discounts and next abstract states
    """
    fused = getattr(model, "model_step", None)
    if fused is not None:
        return fused(x, actions)
    return model.reward(x, actions), model.discount(x, actions), model.next_state(x, actions)


def resolve_branching(branching: int | list[int] | tuple[int, ...] | None, depth: int, n_actions: int) -> list[int]:
    """
    Turn the user's branching setting into the number of actions expanded at each tree level ``0 .. depth - 1``.

    :param branching: ``None``: all actions at the root and ``min(2, n_actions)`` below (the paper's key-maze setting);
        an int ``b``: all actions at the root and ``b`` below; a list: one entry per level, the root first (it may be
        longer than ``depth``, the extra entries are unused)
    :param depth: planning depth D (>= 0)
    :param n_actions: number of discrete actions
    :return: the branching factor of each level, a list of length ``depth``
    """
    check_int("planning_depth", depth, 0)
    values: list[int] = []
    if branching is None:
        levels = [n_actions] + [min(2, n_actions)] * max(depth - 1, 0)
    elif is_int(branching):
        levels = [n_actions] + [int(branching)] * max(depth - 1, 0)
        values = [int(branching)]
    elif isinstance(branching, (list, tuple)):
        if not all(is_int(b) for b in branching):
            raise TypeError(f"planning_branching: a list must hold integers, one per tree level, got {branching!r}")
        values = [int(b) for b in branching]
        if len(values) < depth:
            raise ValueError(
                f"planning_branching: a list needs one entry per tree level (at least planning_depth={depth}), "
                f"got {branching!r}"
            )
        levels = values[:depth]
    else:
        raise TypeError(f"planning_branching: expected None, an int or a list of ints, got {branching!r}")
    for b in values:
        if not 1 <= b <= n_actions:
            raise ValueError(
                f"planning_branching: each branching factor must be in [1, n_actions={n_actions}], got {branching!r}"
            )
    return levels[:depth]


#: Default of ``max_planning_nodes``: the most nodes the planning tree of one observation may have. The tree is
#: expanded whole before the backup, so its size is the time and memory of one action (on one CPU thread, the
#: catcher's depth-18 tree of 524,287 nodes takes about 0.8 s per action; depth 19 is over the limit).
MAX_PLANNING_NODES = 10**6


def tree_size(branching: list[int]) -> int:
    """
    Number of nodes of the tree that :func:`plan` expands for one observation: the root, then
    ``b_0``, ``b_0 b_1``, ... nodes at the levels below.

    :param branching: the resolved branching (from :func:`resolve_branching`), one entry per level, the root first
    :return: the number of nodes, the root included (1 at depth 0)
    """
    total = width = 1
    for b in branching:
        width *= b
        total += width
    return total


def check_planning_tree(
    branching: int | list[int] | tuple[int, ...] | None, depth: int, n_actions: int, max_nodes: int
) -> list[int]:
    """
    Resolve the planning settings and check the size of their tree before anything is expanded.

    :param branching: the user's branching setting (see :func:`resolve_branching`)
    :param depth: planning depth D (>= 0)
    :param n_actions: number of discrete actions
    :param max_nodes: the most nodes the tree of one observation may have (``max_planning_nodes``, an integer >= 1)
    :return: the resolved branching, as :func:`resolve_branching`
    :raises ValueError: on an invalid setting, or when the tree has more than ``max_nodes`` nodes
    """
    check_int("max_planning_nodes", max_nodes, 1, "must be an integer >= 1 (e.g. 10**7)")
    advice = "lower planning_depth or planning_branching, or raise max_planning_nodes"
    if is_int(depth) and depth >= max_nodes:
        # every level holds at least one node: refuse before building a list of ``depth`` entries
        raise ValueError(
            f"planning_depth={depth}: the planning tree has at least {depth + 1:,} nodes per observation, more than "
            f"max_planning_nodes={max_nodes:,}; {advice}"
        )
    levels = resolve_branching(branching, depth, n_actions)
    total = width = 1
    for b in levels:
        width *= b
        total += width
        if total > max_nodes:
            count = f"{tree_size(levels):,}" if len(levels) <= 1000 else f"more than {max_nodes:,}"
            raise ValueError(
                f"planning_depth={depth}, planning_branching={branching!r}: the planning tree has {count} nodes per "
                f"observation (branching {levels[:8]}{'...' if len(levels) > 8 else ''}), more than "
                f"max_planning_nodes={max_nodes:,}; {advice}"
            )
    return levels


@dataclasses.dataclass(frozen=True)
class PlanningSettings:
    """
    How a policy plans to act: one value, checked when it is built (``depth`` and ``max_nodes``) and when a policy
    takes it (:meth:`check`: the branching against the number of actions, the tree's size against ``max_nodes``).
    CRAR's arguments ``planning_depth``, ``planning_branching`` and ``max_planning_nodes`` are its fields (see
    :data:`ARGUMENTS`); errors name those arguments.

    :param depth: planning depth D (0: act greedily on Q)
    :param branching: actions expanded per tree level (see :func:`resolve_branching`): None (all at the root, 2
        below), an int b (all at the root, b below) or a list with one entry per level
    :param max_nodes: the most nodes the planning tree of one observation may have (the root included); the tree is
        expanded whole, so its size is the time and memory of one action
    """

    depth: int = 1
    branching: int | list[int] | None = None
    max_nodes: int = MAX_PLANNING_NODES

    def __post_init__(self) -> None:
        object.__setattr__(self, "depth", check_int("planning_depth", self.depth, 0))
        object.__setattr__(
            self, "max_nodes", check_int("max_planning_nodes", self.max_nodes, 1, "must be an integer >= 1 (e.g. 10**7)")
        )
        if isinstance(self.branching, (list, tuple)):
            object.__setattr__(self, "branching", list(self.branching))

    def check(self, n_actions: int) -> list[int]:
        """
        :param n_actions: the number of actions of the policy that plans with these settings
        :return: the branching of each tree level (:func:`check_planning_tree`)
        :raises ValueError: for a branching that does not fit the actions, or a tree of more than ``max_nodes`` nodes
        """
        return check_planning_tree(self.branching, self.depth, n_actions, self.max_nodes)

    def replace(self, **changes: Any) -> "PlanningSettings":
        """
        :param changes: new values, by field name (``depth=6``) or by CRAR argument name (``planning_depth=6``)
        :return: a copy with the changes (checked as a whole: no order of changes passes through a refused setting)
        """
        return dataclasses.replace(self, **{ARGUMENTS.get(name, name): value for name, value in changes.items()})


#: CRAR's argument for each field of :class:`PlanningSettings`.
ARGUMENTS: dict[str, str] = {"planning_depth": "depth", "planning_branching": "branching", "max_planning_nodes": "max_nodes"}


class PlanningField:
    """
    One field of an object's ``planning`` (:class:`PlanningSettings`) as an attribute of that object:
    ``model.planning_depth`` reads ``model.planning.depth``, and ``model.planning_depth = 6`` sets ``model.planning`` to
    a copy with the new depth (checked by whatever sets ``planning``).

    :param field: the field of :class:`PlanningSettings`
    """

    def __init__(self, field: str):
        self.field = field

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        return self if obj is None else getattr(obj.planning, self.field)

    def __set__(self, obj: Any, value: Any) -> None:
        obj.planning = obj.planning.replace(**{self.field: value})


def plan(
    model: AbstractModel,
    x: th.Tensor,
    branching: list[int],
    model_based_only: bool = False,
    generator: th.Generator | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Plan from the abstract states ``x`` to depth ``D = len(branching)``.

    With ``model_based_only`` this is the paper's pure model-based baseline: the same tree and compute, but the
    branches are picked at random and the leaf value Q̂^0 is a constant (0), so Q is never used.

    :param model: the model whose ``q_values``, ``next_state``, ``reward`` and ``discount`` are used
    :param x: root abstract states, shape ``(batch, *latent_shape)``
    :param branching: actions expanded at each tree level (root first), from :func:`resolve_branching`
    :param model_based_only: random branches and a constant leaf value instead of Q
    :param generator: random generator of the random branches (``model_based_only`` only): a CPU generator, whatever
        the model's device (the draws are made on the CPU, so that a seed gives the same branches on every device)
    :return: the chosen actions ``(batch,)`` and Q_plan^D ``(batch, n_actions)``; actions not expanded at the root
        get ``-inf``
    """
    depth = len(branching)
    if model_based_only:
        n_actions = model.n_actions

        def q_values(nodes: th.Tensor) -> th.Tensor:
            return th.zeros(nodes.shape[0], n_actions, device=nodes.device)

        def best(q: th.Tensor, b: int) -> tuple[th.Tensor, th.Tensor]:
            scores = th.rand(q.shape, generator=generator, device="cpu").to(q.device)
            return scores.topk(b, dim=1).indices, q.max(dim=1).values

    else:

        def q_values(nodes: th.Tensor) -> th.Tensor:
            return model.q_values(nodes)

        def best(q: th.Tensor, b: int) -> tuple[th.Tensor, th.Tensor]:
            top = q.topk(b, dim=1)  # sorted: its first value is the node's max
            return top.indices, top.values[:, 0]

    q_root = q_values(x)
    batch, n_actions = q_root.shape
    if depth == 0:
        return q_root.argmax(dim=1), q_root

    # Expansion: one call per head per level, on every node of the level.
    nodes, q = x, q_root
    rewards: list[th.Tensor] = []  # level ℓ: (n_nodes_ℓ, b_ℓ)
    discounts: list[th.Tensor] = []
    leaf_values: list[th.Tensor] = []  # level ℓ: V_0 = max_a Q(node, a), (n_nodes_ℓ,)
    # Every action expanded at the root (the default): in action order, so that Q_plan needs no gather or scatter.
    all_at_root = branching[0] == n_actions and not model_based_only
    root_actions = th.arange(n_actions, device=x.device).expand(batch, n_actions) if all_at_root else th.empty(0)
    for level, b in enumerate(branching):
        if level == 0:
            if not all_at_root:
                root_actions = best(q, b)[0]
            selected = root_actions
            leaf_values.append(q_root.new_empty(0))  # the root's V_0 is never used
        else:
            selected, node_max = best(q, b)  # the b chosen actions (n_nodes, b) and max_a Q(node, a)
            leaf_values.append(node_max)
        parents = nodes.repeat_interleave(b, dim=0)
        reward, discount, nodes = model_step(model, parents, selected.reshape(-1))
        rewards.append(reward.view(-1, b))
        discounts.append(discount.view(-1, b))
        q = q_values(nodes)
    leaf_values.append(q.max(dim=1).values)

    # Backup: values[ℓ] = V_k at the nodes of level ℓ for every k = 0 .. depth - ℓ at once, shape (k, n_nodes_ℓ).
    values = leaf_values[depth][None]
    for level in range(depth - 1, 0, -1):
        child = values.view(values.shape[0], -1, branching[level])  # V_{k-1} of the children, k = 1 .. depth - ℓ
        backed_up = (rewards[level] + discounts[level] * child).max(dim=2).values
        values = th.cat([leaf_values[level][None], backed_up])

    # Root: Q_plan^D(x, a) = Q(x, a) + Σ_{d=1..D} [ρ(x, a) + g(x, a) · V_{d-1}(x + τ(x, a))].
    child = values.view(depth, batch, branching[0])
    backed_up_root = (rewards[0] + discounts[0] * child).sum(dim=0)
    if all_at_root:
        q_plan = q_root + backed_up_root
    else:
        q_plan = th.full_like(q_root, -th.inf).scatter(1, root_actions, q_root.gather(1, root_actions) + backed_up_root)
    return q_plan.argmax(dim=1), q_plan
