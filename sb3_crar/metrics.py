"""
Representation metrics: how well the abstract states keep the layout of the true states, and how readable
the true factors are from them.

They work on any environment that can enumerate its true states (e.g. ``env.unwrapped.enumerate_states()`` of the
CRAR environments): the caller passes the observations and the true coordinates, these functions do the rest.
"""

import numpy as np
import torch as th
from numpy.typing import ArrayLike
from sklearn.manifold import trustworthiness as sk_trustworthiness

from sb3_crar.policies import CRARPolicy


def encode_observations(policy: CRARPolicy, observations: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """
    The abstract states e(s) of raw observations, flattened to ``(N, n_features)``.

    :param policy: a CRAR policy
    :param observations: raw observations, shape ``(N, *observation_shape)``
    :param batch_size: observations encoded per call
    :return: the abstract states
    """
    out = []
    with th.no_grad():
        for start in range(0, len(observations), batch_size):
            obs = th.as_tensor(observations[start : start + batch_size], device=policy.device)
            out.append(policy.encode(obs).flatten(1).cpu().numpy())
    return np.concatenate(out)


def predicted_next_states(policy: CRARPolicy, observations: np.ndarray, action: int) -> np.ndarray:
    """
    e(s) + τ(e(s), a) for one action and every observation, flattened to ``(N, n_features)``.

    :param policy: a CRAR policy
    :param observations: raw observations
    :param action: the action
    :return: the predicted next abstract states
    """
    with th.no_grad():
        obs = th.as_tensor(observations, device=policy.device)
        x = policy.encode(obs)
        actions = th.full((len(observations),), action, dtype=th.long, device=policy.device)
        return policy.next_state(x, actions).flatten(1).cpu().numpy()


def trustworthiness(abstract_states: np.ndarray, true_states: np.ndarray, n_neighbors: int = 5) -> float:
    """
    scikit-learn's trustworthiness of the abstract states as an embedding of the true coordinates: 1 when the
    nearest neighbours in the abstract space are neighbours in the true layout, about 0.5 for a random embedding.

    :param abstract_states: ``(N, n_features)``
    :param true_states: true coordinates, ``(N, k)``
    :param n_neighbors: neighbourhood size
    :return: the trustworthiness in [0, 1]
    """
    return float(
        sk_trustworthiness(np.asarray(true_states, float), np.asarray(abstract_states, float), n_neighbors=n_neighbors)
    )


def transition_accuracy(predicted: np.ndarray, candidates: np.ndarray, true_next: np.ndarray) -> float:
    """
    Fraction of transitions whose predicted abstract next state is nearer (L2) the encoding of the true next state
    than that of any other state.

    :param predicted: predicted next abstract states, ``(M, n_features)``
    :param candidates: the abstract states of every state, ``(N, n_features)``
    :param true_next: for each prediction, the index in ``candidates`` of the true next state, ``(M,)``
    :return: the accuracy in [0, 1]
    """
    distances = np.linalg.norm(predicted[:, None, :] - candidates[None, :, :], axis=2)
    return float(np.mean(distances.argmin(axis=1) == np.asarray(true_next)))


def spread(abstract_states: np.ndarray) -> float:
    """
    Collapse measure: the mean over features of the range covered by the abstract states, relative to the
    diameter 2 of the unit L∞ ball (1: the states span the ball, 0: they collapsed to a point).

    :param abstract_states: ``(N, n_features)``
    :return: the relative spread
    """
    x = np.asarray(abstract_states, float)
    return float(np.mean((x.max(axis=0) - x.min(axis=0)) / 2.0))


def _r2_per_column(y: np.ndarray, predicted: np.ndarray) -> list[float]:
    """:return: per column of ``y``, 1 − residual / total sum of squares of ``predicted``, clipped to [0, 1]; 0 for
    a column that does not vary"""
    residual = ((y - predicted) ** 2).sum(axis=0)
    total = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
    return [float(max(0.0, 1.0 - r / t)) if t > 0 else 0.0 for r, t in zip(residual, total, strict=True)]


def linear_r2(abstract_states: np.ndarray, factors: np.ndarray) -> list[float]:
    """
    How linearly each true factor can be read from the abstract states: for each column of ``factors``, the
    coefficient of determination R² of its least-squares fit by an affine function of the abstract state (1: the
    factor is an exact affine function of it, 0: it explains none of the factor's variance). A factor that does not
    vary gets 0.

    :param abstract_states: ``(N, n_features)``
    :param factors: true factors, ``(N, k)`` (e.g. ball row, ball side and paddle column of the catcher)
    :return: the R² of each factor, in [0, 1]
    """
    x = np.asarray(abstract_states, float)
    y = np.asarray(factors, float).reshape(len(x), -1)
    design = np.hstack([x, np.ones((len(x), 1))])
    coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
    return _r2_per_column(y, design @ coefficients)


def neighbour_r2(abstract_states: np.ndarray, factors: np.ndarray, n_neighbors: int = 5) -> list[float]:
    """
    How well each true factor can be read from the abstract states by any smooth function, not only an affine one:
    for each column of ``factors``, the R² of its leave-one-out k-nearest-neighbour regression (each state's factor
    predicted by the mean over its ``n_neighbors`` nearest other states in the abstract space, L2). 1: states that
    are close in the abstract space share the factor; 0 (or below, clipped to 0): the neighbours predict it no
    better than its mean. A factor that does not vary gets 0. States with equal abstract states (a collapsed
    representation) are ordered by index among their neighbours.

    :param abstract_states: ``(N, n_features)``
    :param factors: true factors, ``(N, k)``
    :param n_neighbors: neighbours averaged per state, in [1, N - 1]
    :return: the R² of each factor, in [0, 1]
    """
    x = np.asarray(abstract_states, float)
    y = np.asarray(factors, float).reshape(len(x), -1)
    if not 1 <= n_neighbors <= len(x) - 1:
        raise ValueError(f"n_neighbors must be in [1, {len(x) - 1}] (the number of states minus one), got {n_neighbors}")
    distances = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    np.fill_diagonal(distances, np.inf)
    neighbours = np.argsort(distances, axis=1, kind="stable")[:, :n_neighbors]
    return _r2_per_column(y, y[neighbours].mean(axis=1))


def direction_cosine(changes: np.ndarray, direction: ArrayLike, eps: float = 1e-12) -> float:
    """
    How well predicted changes of abstract state follow a chosen direction (what L_interpr asks of τ, paper section
    "Interpretability"): the mean over rows of cos(changes[:, :k], v), with ``k = len(direction)``. 1: every change
    points along ``v``; about 0 for directions unrelated to ``v``; −1: every change points against it.

    :param changes: predicted changes τ(x, a) = x' − x, ``(M, n_features)`` (``n_features >= k``)
    :param direction: v, ``(k,)``, not zero
    :param eps: added to the product of the norms
    :return: the mean cosine in [−1, 1]
    """
    v = np.asarray(direction, float).ravel()
    if not np.any(v):
        raise ValueError("direction must not be the zero vector")
    u = np.asarray(changes, float).reshape(len(changes), -1)[:, : len(v)]
    return float(np.mean(u @ v / (np.linalg.norm(u, axis=1) * np.linalg.norm(v) + eps)))
