"""
The losses of CRAR, one function per equation of the paper (section "Learning the model"), and :data:`LOSS_TERMS`,
the one table of the terms of the combined loss: each term's key (in ``loss_weights`` and in the logs, as
``train/<key>_loss``), its function here, the paper's symbol, its equation (the function's docstring) and its
default weight.

Every function takes tensors the policy has already computed (abstract states, head outputs), so one forward pass
of a batch serves every term. Abstract states may be vectors ``(batch, n)`` or structured maps ``(batch, C, h, w)``;
norms are taken over all the features of a sample. Each function returns a scalar (the mean over the batch).
"""

import dataclasses
import inspect
import math
from collections.abc import Callable

import torch as th
from torch.nn import functional as F


def double_dqn_target(
    rewards: th.Tensor, discounts: th.Tensor, q_next_online: th.Tensor, q_next_target: th.Tensor
) -> th.Tensor:
    """
    The double-DQN target::

        Y = r + γ · Q(e(s'; θe⁻), argmax_a' Q(e(s'; θe), a'; θQ); θQ⁻)

    :param rewards: r, shape ``(batch,)``
    :param discounts: γ, already 0 at terminal transitions, shape ``(batch,)``
    :param q_next_online: Q(e(s'; θe), ·; θQ), shape ``(batch, n_actions)``
    :param q_next_target: Q(e(s'; θe⁻), ·; θQ⁻), shape ``(batch, n_actions)``
    :return: Y, shape ``(batch,)`` (no gradient)
    """
    next_actions = q_next_online.argmax(dim=1, keepdim=True)
    return (rewards + discounts * q_next_target.gather(1, next_actions).squeeze(1)).detach()


def model_free_loss(q_taken: th.Tensor, target: th.Tensor) -> th.Tensor:
    """
    L_mf(θe, θQ) = (Q(e(s; θe), a; θQ) − Y)²

    :param q_taken: Q(e(s), a) of the actions taken, shape ``(batch,)``
    :param target: Y from :func:`double_dqn_target`, shape ``(batch,)``
    :return: the mean squared TD error
    """
    return F.mse_loss(q_taken, target)


def reward_loss(predicted: th.Tensor, rewards: th.Tensor) -> th.Tensor:
    """
    L_ρ(θe, θρ) = |r − ρ(e(s; θe), a; θρ)|²

    :param predicted: ρ(e(s), a), shape ``(batch,)``
    :param rewards: r, shape ``(batch,)``
    :return: the mean squared error
    """
    return F.mse_loss(predicted, rewards)


def discount_loss(predicted: th.Tensor, discounts: th.Tensor) -> th.Tensor:
    """
    L_g(θe, θg) = |γ − g(e(s; θe), a; θg)|²

    :param predicted: g(e(s), a), shape ``(batch,)``
    :param discounts: γ (0 at terminal transitions), shape ``(batch,)``
    :return: the mean squared error
    """
    return F.mse_loss(predicted, discounts)


def transition_loss(x: th.Tensor, tau: th.Tensor, x_next: th.Tensor, not_terminal: th.Tensor) -> th.Tensor:
    """
    L_τ(θe, θτ) = |e(s; θe) + τ(e(s; θe), a; θτ) − e(s'; θe)|²

    Not applied when γ = 0 (terminal transitions). The squared error is averaged over the features of a sample (as
    a mean squared error) and over the non-terminal samples of the batch. Gradients flow into e(s') too (no
    stop-gradient), as in the reference implementation.

    :param x: e(s), shape ``(batch, *latent)``
    :param tau: τ(e(s), a), same shape
    :param x_next: e(s'), same shape
    :param not_terminal: 1 for non-terminal transitions, 0 for terminal ones, shape ``(batch,)``
    :return: the masked mean squared error (0 when every transition is terminal)
    """
    error = (x + tau - x_next).flatten(1).pow(2).mean(dim=1)
    return (error * not_terminal).sum() / not_terminal.sum().clamp(min=1.0)


def distinct_states_loss(
    x1: th.Tensor, x2: th.Tensor, c_d: float = 5.0, min_distance: float = 1e-3, max_distance: float = math.sqrt(10.0)
) -> th.Tensor:
    """
    L_d1(θe) = exp(−C_d ‖e(s1; θe) − e(s2; θe)‖₂)

    Pushes pairs of abstract states apart (an approximate entropy maximisation). With s1, s2 random states of the
    replay memory it is L_d1; with successive states s, s' it is L'_d1 (weighted by β). The distance is clipped to
    ``[min_distance, max_distance]`` inside the exponential, as in the reference implementation.

    :param x1: e(s1), shape ``(batch, *latent)``
    :param x2: e(s2), same shape
    :param c_d: the constant C_d (5 in the paper)
    :param min_distance: lower clip of the distance
    :param max_distance: upper clip of the distance
    :return: the mean of exp(−C_d · distance)
    """
    distance = (x1 - x2).flatten(1).pow(2).sum(dim=1).clamp(min=min_distance**2).sqrt()
    return th.exp(-c_d * distance.clamp(max=max_distance)).mean()


def ball_loss(x: th.Tensor) -> th.Tensor:
    """
    L_d2(θe) = max(‖e(s1; θe)‖∞² − 1, 0)

    Keeps abstract states inside the L∞ ball of radius 1. A structured abstract state ``(batch, C, h, w)`` is a
    feature vector of C channels at each of its h × w locations: the L∞ norm is taken over the channels at each
    location and the penalty averaged over the locations, as in the paper's reference code (one max over all C·h·w
    features would penalise a single location per sample).

    :param x: e(s), shape ``(batch, n)`` or ``(batch, C, h, w)``
    :return: the mean penalty
    """
    norm = x.abs().amax(dim=1)  # (batch,) or (batch, h, w)
    return F.relu(norm.pow(2) - 1.0).mean()


def interpretability_loss(
    tau: th.Tensor, actions: th.Tensor, directions: th.Tensor, has_direction: th.Tensor, eps: float = 1e-6
) -> th.Tensor:
    """
    L_interpr(θe, θτ) = −cos(τ(e(s; θe), a; θτ)_{0:k}, v(a))

    The first ``k`` features of the predicted change of abstract state follow the chosen direction ``v(a)``;
    cos(u, v) = u·v / (‖u‖‖v‖ + ε). Only samples whose action has a direction count.

    :param tau: τ(e(s), a), shape ``(batch, *latent)``
    :param actions: the actions, shape ``(batch,)``
    :param directions: v(a) for every action, shape ``(n_actions, k)`` (rows of actions without a direction unused)
    :param has_direction: 1 for the actions that have a direction, shape ``(n_actions,)``
    :param eps: the ε of the cosine similarity
    :return: minus the mean cosine similarity over the samples whose action has a direction
    """
    actions = actions.long().flatten()
    selected = has_direction[actions] > 0
    if not selected.any():
        return tau.sum() * 0.0
    change = tau.flatten(1)[selected, : directions.shape[1]]
    target = directions[actions[selected]]
    cosine = (change * target).sum(dim=1) / (change.norm(dim=1) * target.norm(dim=1) + eps)
    return -cosine.mean()


def reconstruction_loss(decoded: th.Tensor, observations: th.Tensor) -> th.Tensor:
    """
    L_ae(θe, θd) = ‖d(e(s; θe); θd) − s‖² / n

    The auto-encoder loss of the paper's ablation (appendix), used in place of L_d to show that reconstruction does
    not keep abstract states apart.

    :param decoded: d(e(s)), shape ``(batch, *obs_shape)``
    :param observations: s as the encoder sees it (preprocessed, images in [0, 1]), same shape
    :return: the mean squared error over the features and the batch
    """
    return F.mse_loss(decoded, observations)


@dataclasses.dataclass(frozen=True)
class LossTerm:
    """
    One term of CRAR's combined loss, the weighted sum ``Σ_term loss_weights[term] · term``.

    :param key: the term's name in ``loss_weights`` and in the logs (``train/<key>_loss``)
    :param function: the function of this module that computes it
    :param symbol: the paper's name of the term
    :param default_weight: its weight by default (0: off)
    :param note: what the weight stands for in the paper, where it is more than a weight
    """

    key: str
    function: Callable[..., th.Tensor]
    symbol: str
    default_weight: float
    note: str = ""

    @property
    def equation(self) -> str:
        """The term's equation: the first line of its function's docstring."""
        return (inspect.getdoc(self.function) or "").splitlines()[0]


#: The terms of the combined loss. Their order is the order of the weighted sum and, in ``loss_mode="separate"``, of
#: the per-term optimizer steps.
LOSS_TERMS: tuple[LossTerm, ...] = (
    LossTerm("mf", model_free_loss, "L_mf", 1.0),
    LossTerm("reward", reward_loss, "L_ρ", 1.0),
    LossTerm("discount", discount_loss, "L_g", 1.0),
    LossTerm("transition", transition_loss, "L_τ", 1.0),
    LossTerm("random_pairs", distinct_states_loss, "L_d1", 1.0, "s1, s2: random states of the replay memory"),
    LossTerm("successive_pairs", distinct_states_loss, "L'_d1", 0.2, "β; s1, s2: successive states s, s'"),
    LossTerm("ball", ball_loss, "L_d2", 1.0),
    LossTerm(
        "interpretability", interpretability_loss, "L_interpr", 0.5, "α_interpr / α; only with interpretability_directions"
    ),
    LossTerm("reconstruction", reconstruction_loss, "L_ae", 0.0, "the auto-encoder ablation (appendix), with a decoder"),
)

#: How the terms are minimised: ``"sum"``, one optimizer step on their weighted sum; ``"separate"``, the reference
#: code's scheme, one optimizer per term stepped in sequence on the same batch.
LOSS_MODES = ("sum", "separate")

#: The default weight of each term, by key.
DEFAULT_LOSS_WEIGHTS: dict[str, float] = {term.key: term.default_weight for term in LOSS_TERMS}
