"""Representation metrics on hand-made embeddings."""

import numpy as np
import pytest

from sb3_crar.metrics import direction_cosine, linear_r2, neighbour_r2, spread, transition_accuracy, trustworthiness

GRID = np.array([(r, c) for r in range(6) for c in range(6)], dtype=float)


def test_a_perfect_grid_embedding_scores_one():
    embedding = (GRID - 2.5) / 2.5 * 0.9  # the grid itself, scaled into the unit ball
    assert trustworthiness(embedding, GRID) > 0.99  # not exactly 1: ties between equidistant grid neighbours
    assert spread(embedding) == pytest.approx(0.9)


def test_a_collapsed_embedding_scores_low():
    rng = np.random.default_rng(0)
    collapsed = rng.normal(scale=1e-4, size=GRID.shape)
    assert trustworthiness(collapsed, GRID) < 0.7
    assert spread(collapsed) < 1e-3


def test_transition_accuracy():
    candidates = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    predicted = np.array([[0.9, 0.1], [0.1, 0.2], [0.4, 0.6]])
    # nearest candidates: 1, 0, 2
    assert transition_accuracy(predicted, candidates, np.array([1, 0, 2])) == 1.0
    assert transition_accuracy(predicted, candidates, np.array([1, 1, 1])) == pytest.approx(1 / 3)


def test_linear_r2_reads_affine_factors_and_rejects_unrelated_ones():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    affine = 2.0 * x[:, 0] - x[:, 2] + 0.5
    unrelated = rng.normal(size=200)
    r2 = linear_r2(x, np.stack([affine, unrelated, np.ones(200)], axis=1))
    assert r2[0] == pytest.approx(1.0)
    assert r2[1] < 0.05  # about 3 / 200 by chance
    assert r2[2] == 0.0  # a constant factor
    assert linear_r2(x, x[:, 1] ** 2)[0] < 0.1  # not an affine function


def test_neighbour_r2_reads_folded_factors_that_an_affine_fit_misses():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(300, 3))
    folded = np.abs(x[:, 0])  # a fold: no affine direction of x holds it
    unrelated = rng.normal(size=300)
    factors = np.stack([folded, unrelated, np.ones(300)], axis=1)
    r2 = neighbour_r2(x, factors)
    assert linear_r2(x, factors)[0] < 0.05
    assert r2[0] > 0.8
    assert r2[1] == pytest.approx(0.0, abs=0.05)
    assert r2[2] == 0.0  # a constant factor
    assert neighbour_r2(np.zeros((300, 3)), folded[:, None])[0] < 0.05  # a collapsed representation


def test_neighbour_r2_by_hand_and_its_bounds():
    x = np.array([[0.0], [1.0], [10.0], [11.0]])
    # one neighbour each: 1, 0, 3, 2; predicted y = 1, 0, 3, 2 against 0, 1, 2, 3: residual 4, total 5
    assert neighbour_r2(x, np.arange(4.0), n_neighbors=1) == [pytest.approx(1 - 4 / 5)]
    with pytest.raises(ValueError, match=r"n_neighbors must be in \[1, 3\]"):
        neighbour_r2(x, np.arange(4.0), n_neighbors=4)


def test_direction_cosine_by_hand():
    v = np.array([1.0, 0.0])
    # along v, against v, orthogonal, and at 45 degrees; the third feature is not compared
    changes = np.array([[2.0, 0.0, 5.0], [-1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [1.0, 1.0, -9.0]])
    assert direction_cosine(changes, v) == pytest.approx((1 - 1 + 0 + 2**-0.5) / 4)
    assert direction_cosine(changes[:1], [0.5, 0.0]) == pytest.approx(1.0)  # the norm of v does not matter
    with pytest.raises(ValueError, match="zero vector"):
        direction_cosine(changes, [0.0, 0.0])
