"""
Novelty-seeking planning (paper section "Discussion", Fig. "lab_explo"): choose the actions whose predicted abstract
state is as far (L2) as possible from every known abstract state.

With x̂ the abstract state, x̂' = x̂ + τ(x̂, a) the learned transition and K a set of known abstract states (e.g. the
encodings of the observations seen so far):

    novelty(x̂) = min_{k ∈ K} ||x̂ - k||_2
    a_0 .. a_{D-1} = argmax over all n_actions^D action sequences of novelty(x̂_D),   act a_0

where x̂_D is the abstract state predicted after the whole sequence (or, with ``along_path``, the most novel of
x̂_1 .. x̂_D). The search is exhaustive and batched: one ``next_state`` call per level, on every sequence of that
level (and every observation of the batch) at once. Only the model's transition is used: no reward, discount or Q.
"""

from typing import Protocol

import numpy as np
import torch as th


class TransitionModel(Protocol):
    """What the novelty planner needs of a model: the number of actions and x' = x + τ(x, a)."""

    n_actions: int

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor: ...


def novelty(x_pred: th.Tensor, known: th.Tensor) -> th.Tensor:
    """
    The L2 distance of each abstract state to its nearest known abstract state.

    :param x_pred: abstract states, shape ``(N, *latent_shape)`` (flattened to vectors)
    :param known: known abstract states, shape ``(K, *latent_shape)``, ``K >= 1``
    :return: ``min_k ||x_pred[i] - known[k]||_2`` for each ``i``, shape ``(N,)``
    """
    if known.shape[0] == 0:
        raise ValueError("known: needs at least one known abstract state")
    points = x_pred.flatten(1)
    reference = known.flatten(1).to(device=points.device, dtype=points.dtype)
    if points.shape[1] != reference.shape[1]:
        raise ValueError(f"known: abstract states of {reference.shape[1]} features, x_pred has {points.shape[1]}")
    # Exact differences (no matrix-product shortcut), so that a state equal to a known one gets exactly 0.
    distances = th.cdist(points, reference, compute_mode="donot_use_mm_for_euclid_dist")
    return distances.min(dim=1).values


def novelty_plan(
    model: TransitionModel,
    x: th.Tensor,
    known: th.Tensor,
    depth: int,
    along_path: bool = False,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Search every action sequence of length ``depth`` from the abstract states ``x`` and return, for each of them,
    the first action of the sequence whose predicted abstract state is the most novel with respect to ``known``.

    The cost is ``n_actions ** depth`` predicted states per observation (``depth`` calls of ``next_state``).
    Ties go to the smallest first action.

    :param model: the model whose ``next_state`` is used (a CRAR policy, or anything with ``n_actions`` and
        ``next_state``)
    :param x: root abstract states, shape ``(batch, *latent_shape)``
    :param known: known abstract states, shape ``(K, *latent_shape)``, ``K >= 1``
    :param depth: length D of the action sequences (>= 1)
    :param along_path: score a sequence by the most novel of its D predicted states instead of its final one
    :return: the chosen first actions ``(batch,)`` and, for each first action, the best novelty of the sequences
        starting with it ``(batch, n_actions)``
    """
    if not isinstance(depth, (int, np.integer)) or isinstance(depth, bool) or depth < 1:
        raise ValueError(f"depth: must be an integer >= 1, got {depth!r}")
    n_actions = model.n_actions
    batch = x.shape[0]
    with th.no_grad():
        nodes = x
        score = th.full((batch,), -th.inf, dtype=x.dtype, device=x.device)
        for _ in range(depth):
            # Sequence i of the next level is sequence i // n_actions of this one followed by action i % n_actions.
            parents = nodes.repeat_interleave(n_actions, dim=0)
            actions = th.arange(n_actions, device=x.device).repeat(nodes.shape[0])
            nodes = model.next_state(parents, actions)
            score = score.repeat_interleave(n_actions)
            level_novelty = novelty(nodes, known)
            score = th.maximum(score, level_novelty) if along_path else level_novelty
        per_first_action = score.view(batch, n_actions, -1).max(dim=2).values
        return per_first_action.argmax(dim=1), per_first_action
