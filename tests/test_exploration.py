"""
Novelty-seeking planning: novelty values, the exhaustive batched search and validation (the experiment,
:mod:`examples.exploration`, runs in ``tests/test_examples.py``).
"""

import itertools
from unittest import mock

import pytest
import torch as th

from sb3_crar import CRAR, exploration
from sb3_crar.exploration import (
    FAST_DISTANCE_FEATURES,
    EpisodeMemory,
    ObservedTransitions,
    apply_observed,
    novelty,
    novelty_plan,
    squared_distances,
)


class ShiftModel:
    """A hand-built model: each action moves the abstract state by a fixed vector; counts its calls."""

    def __init__(self, shifts: list[list[float]]):
        self.shifts = th.tensor(shifts)
        self.n_actions = len(shifts)
        self.calls = 0

    def next_state(self, x: th.Tensor, actions: th.Tensor) -> th.Tensor:
        self.calls += 1
        return x + self.shifts[actions]


# 0 right, 1 down, 2 left, 3 up
SHIFTS = [[1.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [0.0, 1.0]]


def test_novelty_is_the_distance_to_the_nearest_known_state():
    known = th.tensor([[0.0, 0.0], [3.0, 4.0]])
    x = th.tensor([[0.0, 0.0], [3.0, 0.0], [6.0, 8.0], [-3.0, -4.0]])
    th.testing.assert_close(novelty(x, known), th.tensor([0.0, 3.0, 5.0, 5.0]))
    # Structured abstract states are flattened.
    th.testing.assert_close(novelty(x.view(4, 1, 2), known.view(2, 1, 2)), th.tensor([0.0, 3.0, 5.0, 5.0]))


def test_novelty_errors():
    with pytest.raises(ValueError, match="known"):
        novelty(th.zeros(2, 2), th.zeros(0, 2))
    with pytest.raises(ValueError, match="known"):
        novelty(th.zeros(2, 2), th.zeros(3, 5))


def wide_states(features: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    """Known states with exact copies and copies a few last bits off (as two encodings of one observation), and
    points among which some equal known states, some are a few last bits off and the others are new."""
    gen = th.Generator().manual_seed(seed)
    base = th.randn(300, features, generator=gen)
    known = th.cat([base, base[:50], base[:20] * (1 + 1e-7 * th.randn(20, features, generator=gen))])
    points = th.cat([known[th.randint(0, 370, (40,), generator=gen)], th.randn(40, features, generator=gen), base[:10] + 1e-6])
    return points, known


@pytest.mark.parametrize("features", [8, 64, 512])
def test_novelty_with_the_fast_ranking_is_the_exact_distance(features):
    # from FAST_DISTANCE_FEATURES on (at 8 features forced), the known states are ranked by a matrix product first:
    # the result is still the exact pairwise distance of the nearest, bit for bit, and 0 for a known state
    points, known = wide_states(features)
    exact = th.cdist(points, known, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1).values
    with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", min(FAST_DISTANCE_FEATURES, features)):
        assert th.equal(novelty(points, known), exact)
    assert (exact[:40] == 0).all() and (exact[40:] > 0).all()


@pytest.mark.parametrize("features", [8, 64, 512])
def test_observed_transitions_of_wide_states_match_as_feature_by_feature(features):
    points, states = wide_states(features, seed=1)
    gen = th.Generator().manual_seed(2)
    actions = th.randint(0, 3, (points.shape[0],), generator=gen)
    observed = ObservedTransitions(states, th.randint(0, 3, (states.shape[0],), generator=gen), th.randn(states.shape))
    predicted = th.zeros(points.shape)
    with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", 10**9):  # the feature-by-feature comparison alone
        expected = apply_observed(points, actions, predicted, observed)
    with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", min(FAST_DISTANCE_FEATURES, features)):
        assert th.equal(apply_observed(points, actions, predicted, observed), expected)
    assert 0 < int((expected != 0).any(dim=1).sum()) < points.shape[0]  # some nodes matched, some did not
    # every state one (an encoder that maps everything to one point): too many candidates, every pair is compared
    one = th.zeros(points.shape)
    with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", 10**9):
        expected = apply_observed(one, actions, predicted, observed._replace(states=th.zeros(states.shape)))
    with mock.patch.object(exploration, "FAST_DISTANCE_FEATURES", min(FAST_DISTANCE_FEATURES, features)):
        assert th.equal(apply_observed(one, actions, predicted, observed._replace(states=th.zeros(states.shape))), expected)


def test_squared_distances_are_within_their_error_bound():
    points, known = wide_states(512)
    squared, error = squared_distances(points, known)
    exact = (points.double()[:, None] - known.double()[None]).pow(2).sum(dim=2)
    assert squared.shape == exact.shape and error.shape == (points.shape[0], 1)
    assert ((squared - exact).abs() <= error).all()


def test_one_step_plan_goes_away_from_the_known_states():
    model = ShiftModel(SHIFTS)
    known = th.tensor([[0.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [0.0, 1.0]])  # everything but the right neighbour
    actions, scores = novelty_plan(model, th.zeros(1, 2), known, depth=1)
    assert actions.tolist() == [0]
    th.testing.assert_close(scores, th.tensor([[1.0, 0.0, 0.0, 0.0]]))


def test_deeper_plan_sees_past_known_neighbours():
    model = ShiftModel(SHIFTS)
    # Every integer point with y <= 1 near the origin is known: only going up twice leaves the known set.
    known = th.tensor([[float(i), float(j)] for i in range(-4, 5) for j in range(-4, 2)])
    actions, scores = novelty_plan(model, th.zeros(1, 2), known, depth=1)
    assert actions.tolist() == [0] and scores.max().item() == 0.0  # all tied: the smallest action
    model.calls = 0
    actions, scores = novelty_plan(model, th.zeros(1, 2), known, depth=2)
    assert actions.tolist() == [3]  # up, then up again
    assert scores[0, 3].item() == pytest.approx(1.0)
    assert model.calls == 2  # one transition call per level, for every sequence at once


@pytest.mark.parametrize("along_path", [False, True])
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_batched_search_matches_brute_force(depth, along_path):
    gen = th.Generator().manual_seed(depth)
    model = ShiftModel(th.randn(3, 2, generator=gen).tolist())
    known = th.randn(7, 2, generator=gen)
    x = th.randn(5, 2, generator=gen)
    actions, scores = novelty_plan(model, x, known, depth, along_path=along_path)
    for i in range(x.shape[0]):
        best = th.full((model.n_actions,), -th.inf)
        for sequence in itertools.product(range(model.n_actions), repeat=depth):
            node, values = x[i : i + 1], []
            for a in sequence:
                node = node + model.shifts[a]
                values.append(novelty(node, known).item())
            value = max(values) if along_path else values[-1]
            best[sequence[0]] = max(best[sequence[0]].item(), value)
        th.testing.assert_close(scores[i], best)
        assert actions[i].item() == best.argmax().item()


@pytest.mark.parametrize("depth", [0, -1, 1.5, True, "2"])
def test_depth_must_be_a_positive_integer(depth):
    with pytest.raises(ValueError, match="depth"):
        novelty_plan(ShiftModel(SHIFTS), th.zeros(1, 2), th.zeros(1, 2), depth)


def test_plans_with_a_crar_policy():
    model = CRAR("CnnPolicy", "CRAR/SimpleMaze-v0", policy_kwargs=dict(latent_dim=2), buffer_size=10, seed=0)
    obs = th.as_tensor(model.get_env().reset(), device=model.device)
    with th.no_grad():
        x = model.policy.encode(obs)
    actions, scores = novelty_plan(model.policy, x, x, depth=2)
    assert actions.shape == (1,) and scores.shape == (1, 4) and 0 <= actions.item() < 4


def test_observed_transitions_replace_predictions():
    x = th.tensor([[0.0, 0.0], [5.0, 5.0]])
    predicted = th.tensor([[1.0, 1.0], [2.0, 2.0]])
    observed = ObservedTransitions(th.tensor([[0.0, 0.0], [0.0, 0.0]]), th.tensor([3, 3]), th.tensor([[7.0, 7.0], [9.0, 9.0]]))
    # (0, 0) with action 3 was observed twice: the latest outcome wins; the other node keeps its prediction.
    out = apply_observed(x, th.tensor([3, 3]), predicted, observed)
    th.testing.assert_close(out, th.tensor([[9.0, 9.0], [2.0, 2.0]]))
    # Another action from the same state: not observed.
    th.testing.assert_close(apply_observed(x, th.tensor([1, 3]), predicted, observed), predicted)
    assert apply_observed(x, th.tensor([3, 3]), predicted, None) is predicted


def test_observed_transitions_match_within_atol_feature_by_feature():
    # the match is the largest feature difference (not the distance), as the naive (N, M, features) comparison gives
    gen = th.Generator().manual_seed(0)
    states = th.randn(50, 2, 3, 4, generator=gen)
    parents = th.cat([states[:20] + 0.5e-6, states[20:30] + th.tensor(2e-6), th.randn(30, 2, 3, 4, generator=gen)])
    actions = th.randint(0, 3, (60,), generator=gen)
    observed = ObservedTransitions(states, th.randint(0, 3, (50,), generator=gen), th.randn(50, 2, 3, 4, generator=gen))
    predicted = th.zeros(60, 2, 3, 4)
    close = (parents.flatten(1)[:, None] - states.flatten(1)[None]).abs().amax(dim=2) <= 1e-6
    match = close & (actions[:, None] == observed.actions[None])
    expected = predicted.clone()
    for node in range(60):
        if match[node].any():
            expected[node] = observed.next_states[int(th.nonzero(match[node])[-1])]
    out = apply_observed(parents, actions, predicted, observed)
    th.testing.assert_close(out, expected, rtol=0, atol=0)
    assert 0 < int(match.any(dim=1).sum()) <= 20  # some of the close ones matched, none of the others


def test_blocked_move_is_not_repeated_once_observed():
    # Known: everything but the states above the origin, so "up" is the novel prediction from the origin.
    model = ShiftModel(SHIFTS)
    known = th.tensor([[float(i), float(j)] for i in range(-4, 5) for j in range(-4, 1)])
    memory = EpisodeMemory(known)
    x = th.zeros(1, 2)
    actions, _ = novelty_plan(model, x, memory.known, depth=3, observed=memory.observed)
    assert actions.item() == 3
    # A wall: "up" really leaves the agent where it is.
    memory.reached(x)
    memory.transition(x, 3, x)
    actions, scores = novelty_plan(model, x, memory.known, depth=1, observed=memory.observed)
    assert scores[0, 3].item() == 0.0 and actions.item() != 3
    # Deeper sequences starting with "up" continue from the real (unchanged) state: no better than the others.
    actions, scores = novelty_plan(model, x, memory.known, depth=3, observed=memory.observed)
    _, two_moves = novelty_plan(model, x, memory.known, depth=2, observed=memory.observed)
    assert scores[0, 3].item() == pytest.approx(two_moves[0].max().item())  # up, then the best two moves from x
    assert scores[0, 3].item() < scores[0].max().item() and actions.item() != 3
    assert memory.known.shape[0] == known.shape[0] + 1 and memory.observed.states.shape == (1, 2)
