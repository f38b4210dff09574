"""
``CRAR(exploration="novelty")``, beyond the paper: its settings checked, the novelty planner called on a bounded
memory whatever the buffer's size, its actions taken in the exploring episodes and only there, reproducible with a
seed, kept by save and load (``sb3_crar.exploration.NoveltyExploration`` and ``NoveltyExplorer``).
"""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_crar import CRAR
from sb3_crar import exploration as exploration_module
from sb3_crar.exploration import NoveltyExploration, _Episode

#: A novelty run on CartPole: learning from step 100, every episode exploring with the planner's actions only, a
#: refresh every 50 steps, 16 known states from the buffer.
NOVELTY = dict(
    exploration="novelty",
    exploration_kwargs=dict(depth=2, episode_fraction=1.0, epsilon=0.0, memory_size=16, refresh_interval=50),
    buffer_size=2000,
    learning_starts=100,
    batch_size=8,
    target_update_interval=20,
    planning_depth=1,
)


def novelty_model(make_crar: Callable[..., CRAR], **changes: Any) -> CRAR:
    """A novelty run's model, seed 0 unless ``changes`` name one, with ``changes`` to :data:`NOVELTY`
    (``exploration_kwargs`` merged)."""
    kwargs = {"seed": 0, **NOVELTY, **changes}
    kwargs["exploration_kwargs"] = {**NOVELTY["exploration_kwargs"], **changes.get("exploration_kwargs", {})}  # type: ignore[dict-item]
    return make_crar(**kwargs)


def first_episode_start(model: CRAR, step: int, env: int = 0) -> int:
    """The first step at or after ``step`` (a position of the replay buffer) that begins an episode of environment
    ``env`` (from the buffer's ``dones``): where novelty exploration can begin in that environment."""
    assert model.replay_buffer is not None
    dones = model.replay_buffer.dones[: model.replay_buffer.size(), env]
    return step + int(np.flatnonzero(dones[step - 1 :])[0])


@pytest.fixture
def planner_calls(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Every call of the novelty planner during ``learn()``: the sizes of its known set and of its observed moves."""
    calls: list[dict[str, Any]] = []
    plan = exploration_module.novelty_plan

    def recording(model, x, known, depth, along_path=False, observed=None):  # type: ignore[no-untyped-def]
        calls.append({"known": known.shape[0], "observed": 0 if observed is None else observed.states.shape[0], "x": x})
        return plan(model, x, known, depth, along_path, observed)

    monkeypatch.setattr(exploration_module, "novelty_plan", recording)
    return calls


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(depth=0), "exploration_kwargs['depth']: must be an integer >= 1"),
        (dict(depth=2.0), "exploration_kwargs['depth']: must be an integer >= 1"),
        # every level of the search counts: 2 + 4 + ... + 2 ** 13 = 16382 (2 ** 13 alone is 8192)
        (dict(depth=13), "exploration_kwargs['depth']: 2 actions to depth 13 predict 16,382 states a step, more than "),
        (dict(depth=10**6), "2 actions to depth 1000000 predict more than 10,000 states a step"),  # no 10**6-bit number
        (dict(depth=3, max_nodes=13), "2 actions to depth 3 predict 14 states a step, more than exploration_kwargs['max_nod"),
        (dict(episode_fraction=-0.1), "exploration_kwargs['episode_fraction']: must be in [0.0, 1.0]"),
        (dict(episode_fraction=1.5), "exploration_kwargs['episode_fraction']: must be in [0.0, 1.0]"),
        (dict(episode_fraction=float("nan")), "exploration_kwargs['episode_fraction']"),
        (dict(epsilon=1.01), "exploration_kwargs['epsilon']: must be in [0.0, 1.0]"),
        (dict(memory_size=0), "exploration_kwargs['memory_size']: must be an integer >= 1"),
        (dict(refresh_interval=0), "exploration_kwargs['refresh_interval']: must be an integer >= 1"),
        (dict(along_path="yes"), "exploration_kwargs['along_path']: must be True or False"),
        (dict(max_nodes=0), "exploration_kwargs['max_nodes']: must be an integer >= 1"),
        (dict(random_ties=1), "exploration_kwargs['random_ties']: must be True or False"),
        (dict(dpeth=2), "exploration_kwargs: unknown key(s) ['dpeth']; accepted: ['depth'"),
    ],
)
def test_bad_settings_fail_at_construction(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError) as error:
        CRAR("MlpPolicy", "CartPole-v1", exploration="novelty", exploration_kwargs=kwargs)
    assert message in str(error.value)


def test_exploration_takes_epsilon_or_novelty_and_its_settings_only_with_novelty() -> None:
    with pytest.raises(ValueError, match=r"exploration: must be one of \('epsilon', 'novelty'\), got 'ucb'"):
        CRAR("MlpPolicy", "CartPole-v1", exploration="ucb")
    with pytest.raises(ValueError, match="exploration_kwargs: settings of exploration='novelty'"):
        CRAR("MlpPolicy", "CartPole-v1", exploration_kwargs={"depth": 2})
    assert CRAR("MlpPolicy", "CartPole-v1", exploration="novelty")._novelty == NoveltyExploration()


def test_the_planner_sees_a_bounded_memory_while_the_buffer_grows(
    make_crar: Callable[..., CRAR], planner_calls: list[dict[str, Any]]
) -> None:
    model = novelty_model(make_crar).learn(400)
    assert model.replay_buffer is not None and model.replay_buffer.size() == 400
    # one call per step from the first episode begun at or after learning_starts (every episode explores), never
    # more than 16 + 16 known states
    start = first_episode_start(model, 100)
    assert 100 <= start < 150 and len(planner_calls) == 400 - start
    assert all(16 < call["known"] <= 32 for call in planner_calls)
    assert max(call["known"] for call in planner_calls) == 32  # the episode's part reached its limit
    assert max(call["observed"] for call in planner_calls) == 15  # the moves between its 16 last states
    assert all(call["x"].shape == (1, 3) for call in planner_calls)


def test_its_actions_are_taken_in_exploring_episodes_only(
    make_crar: Callable[..., CRAR], monkeypatch: pytest.MonkeyPatch
) -> None:
    # a planner that always answers 1, where the usual policy of a model that does not act at random never does
    monkeypatch.setattr(
        exploration_module,
        "novelty_plan",
        lambda copy, *args, **kwargs: (th.ones(1, dtype=th.long), th.eye(copy.n_actions)[1:2]),  # action 1 the most novel
    )
    monkeypatch.setattr(CRAR, "predict", lambda self, *args, **kwargs: (np.zeros(1, dtype=np.int64), None))
    model = novelty_model(make_crar).learn(300)
    actions = model.replay_buffer.actions[:300, 0, 0]  # type: ignore[union-attr]
    assert (actions[:100] == 0).sum() > 0  # random before learning_starts
    # the episode running at learning_starts acts as usual to its end (none, where an episode begins at learning_starts
    # itself): an episode explores from its start or not at all
    start = first_episode_start(model, 100)
    assert start >= 100 and (actions[100:start] == 0).all() and (actions[start:] == 1).all()
    # counted from their start, the one that an end at the last step begins included
    begun = int(model.replay_buffer.dones[start - 1 : 300].sum())  # type: ignore[union-attr]
    assert model._explorer is not None and model._explorer.episodes_started == begun
    never = novelty_model(make_crar, exploration_kwargs={"episode_fraction": 0.0}).learn(300)
    assert (never.replay_buffer.actions[100:300, 0, 0] == 0).all()  # type: ignore[union-attr]


def test_ties_go_to_the_smallest_action_or_at_random(make_crar: Callable[..., CRAR], monkeypatch: pytest.MonkeyPatch) -> None:
    # every first action equally novel (as where every searched state is known), then action 1 alone the best
    scores = {"all": th.zeros(1, 2), "one": th.tensor([[0.0, 0.5]])}
    chosen = {"now": "all"}
    monkeypatch.setattr(
        exploration_module,
        "novelty_plan",
        lambda *args, **kwargs: (scores[chosen["now"]].argmax(dim=1), scores[chosen["now"]]),
    )

    def explored(model: CRAR) -> np.ndarray:
        """The actions of the exploring episodes: from the first one begun after learning_starts."""
        return model.replay_buffer.actions[first_episode_start(model, 100) : 300, 0, 0]  # type: ignore[union-attr]

    first = novelty_model(make_crar, exploration_kwargs={"random_ties": False}).learn(300)
    assert (explored(first) == 0).all()
    drawn = novelty_model(make_crar).learn(300)  # random_ties=True, the default
    counts = np.bincount(explored(drawn).astype(int), minlength=2)
    assert counts.min() > 0.3 * len(explored(drawn))  # about half each
    chosen["now"] = "one"
    best = novelty_model(make_crar).learn(300)
    assert (explored(best) == 1).all()


def test_epsilon_of_the_steps_are_random_in_exploring_episodes(
    make_crar: Callable[..., CRAR], planner_calls: list[dict[str, Any]]
) -> None:
    model = novelty_model(make_crar, exploration_kwargs={"epsilon": 1.0}).learn(300)
    assert planner_calls == []  # every step of the exploring episodes random
    assert len(np.unique(model.replay_buffer.actions[100:300])) == 2  # type: ignore[union-attr]
    novelty_model(make_crar, exploration_kwargs={"epsilon": 0.5}).learn(300)
    assert 50 < len(planner_calls) < 150  # about half of the 200 exploring steps


def test_a_share_of_the_episodes_explores(make_crar: Callable[..., CRAR], planner_calls: list[dict[str, Any]]) -> None:
    model = novelty_model(make_crar, exploration_kwargs={"episode_fraction": 0.5}).learn(400)
    assert 0 < len(planner_calls) < 300  # some episodes explored, others acted as usual
    assert model._explorer is not None and model._explorer.settings.episode_fraction == 0.5


def test_the_planners_copy_is_refreshed_every_refresh_interval_steps(
    make_crar: Callable[..., CRAR], monkeypatch: pytest.MonkeyPatch
) -> None:
    refreshes: list[int] = []
    refresh = exploration_module.NoveltyExplorer.refresh

    def recording(self, policy, sample):  # type: ignore[no-untyped-def]
        refresh(self, policy, sample)
        refreshes.append(model.num_timesteps)
        assert all(th.equal(a, b) for a, b in zip(self.copy.parameters(), policy.parameters(), strict=True))
        assert self.known is not None and self.known.shape == (16, 3)  # a new sample of memory_size, encoded

    monkeypatch.setattr(exploration_module.NoveltyExplorer, "refresh", recording)
    model = novelty_model(make_crar)
    model.learn(360)
    assert refreshes == [100, 150, 200, 250, 300, 350]  # from the first exploring step, every 50 steps
    explorer = model._explorer
    assert explorer is not None
    lagging = [not th.equal(a, b) for a, b in zip(explorer.copy.parameters(), model.policy.parameters(), strict=True)]
    assert any(lagging)  # 10 gradient steps since the last copy


def test_an_episode_keeps_its_last_states_and_the_moves_between_them() -> None:
    episode = _Episode(np.array([0.0]), limit=3)
    for k in range(1, 6):
        episode.step(k % 2, np.array([float(k)]))
    assert [float(o[0]) for o in episode.observations] == [3.0, 4.0, 5.0]
    assert episode.moves == [(0, 0, 1), (1, 1, 2)]  # 3 -> 4 by action 0, 4 -> 5 by action 1


def test_an_observation_met_again_is_the_same_state() -> None:
    episode = _Episode(np.array([0.0]), limit=10)
    episode.step(1, np.array([1.0]))  # 0 -> 1
    episode.step(2, np.array([1.0]))  # a bump: 1 -> 1
    episode.step(3, np.array([0.0]))  # back: 1 -> 0
    assert [float(o[0]) for o in episode.observations] == [0.0, 1.0]  # two states, each once
    assert episode.moves == [(0, 1, 1), (1, 2, 1), (1, 3, 0)] and episode.current == 0


def test_a_full_episode_drops_the_moves_to_the_states_it_forgets() -> None:
    episode = _Episode(np.array([0.0]), limit=2)
    episode.step(0, np.array([1.0]))
    episode.step(1, np.array([0.0]))  # back to the first state: 1 -> 0
    episode.step(0, np.array([2.0]))  # a third state: the first one (0.0) is forgotten, with its moves
    assert [float(o[0]) for o in episode.observations] == [1.0, 2.0] and episode.current == 1
    assert episode.moves == []  # 0 -> 1, 1 -> 0 and 0 -> 2 each touched the forgotten state
    episode.step(1, np.array([1.0]))  # the state 1.0 is still known, by its index after the shift
    assert episode.moves == [(1, 1, 0)] and episode.current == 0 and len(episode.observations) == 2


def test_a_seeded_run_is_reproducible(make_crar: Callable[..., CRAR]) -> None:
    runs = [novelty_model(make_crar, seed=7, exploration_kwargs={"episode_fraction": 0.5}).learn(250) for _ in range(2)]
    buffers = [run.replay_buffer for run in runs]
    assert buffers[0] is not None and buffers[1] is not None
    np.testing.assert_array_equal(buffers[0].actions[:250], buffers[1].actions[:250])
    for a, b in zip(runs[0].policy.parameters(), runs[1].policy.parameters(), strict=True):
        assert th.equal(a, b)


def test_several_environments_explore_each_their_own_episode(
    make_crar: Callable[..., CRAR], planner_calls: list[dict[str, Any]]
) -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = novelty_model(make_crar, env=env).learn(400)
    assert model._explorer is not None and len(model._explorer.episodes) == 2
    # both environments, every step from the first episode each begins at or after learning_starts (step 50 of 200)
    starts = [first_episode_start(model, 50, env) for env in (0, 1)]
    assert all(50 < start < 100 for start in starts) and len(planner_calls) == sum(200 - start for start in starts)


def test_save_and_load_keep_the_option(make_crar: Callable[..., CRAR], tmp_path: Path) -> None:
    model = novelty_model(make_crar, exploration_kwargs={"episode_fraction": 0.25, "along_path": True}).learn(150)
    model.save(tmp_path / "novelty")
    loaded = CRAR.load(tmp_path / "novelty", env=model.get_env())
    assert loaded.exploration == "novelty"
    assert loaded._novelty == NoveltyExploration(
        depth=2, episode_fraction=0.25, epsilon=0.0, memory_size=16, refresh_interval=50, along_path=True
    )
    assert loaded._explorer is None  # rebuilt at the next exploring step
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._explorer is not None
    with pytest.raises(ValueError, match=r"exploration_kwargs\['depth'\]"):
        CRAR.load(tmp_path / "novelty", exploration_kwargs={"depth": 0})
    # back to the paper's epsilon-greedy exploration: the saved novelty settings go with the saved mode
    plain = CRAR.load(tmp_path / "novelty", exploration="epsilon")
    assert plain.exploration == "epsilon" and plain._novelty is None and plain.exploration_kwargs is None


def test_non_finite_novelty_scores_fail_with_a_clear_error(
    make_crar: Callable[..., CRAR], monkeypatch: pytest.MonkeyPatch
) -> None:
    # as where the observations or the weights hold NaN: the tie rule would otherwise fail on an empty argmax
    monkeypatch.setattr(
        exploration_module, "novelty_plan", lambda *args, **kwargs: (th.zeros(1, dtype=th.long), th.full((1, 2), th.nan))
    )
    with pytest.raises(FloatingPointError, match=r"exploration='novelty': non-finite novelty scores \[nan, nan\]"):
        novelty_model(make_crar).learn(300)


def test_an_episode_keeps_copies_of_its_observations(make_crar: Callable[..., CRAR]) -> None:
    # not views of each step's array of every environment, which the episode would keep alive
    model = novelty_model(make_crar, env=make_vec_env("CartPole-v1", n_envs=2, seed=0)).learn(300)
    assert model._explorer is not None
    kept = [obs for episode in model._explorer.episodes if episode is not None for obs in episode.observations]
    assert kept and all(obs.base is None and obs.shape == (4,) for obs in kept)
