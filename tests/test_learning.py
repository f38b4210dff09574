"""
Learning checks: runs of the paper's experiments, each of which fails when the agent stops learning (a loss weight set
to 0, a learning rate of about 0). Each threshold is written next to its test with its source: a committed result over
seeds, and the per-seed values measured for the length used here (with this file's code; they are deterministic on one
machine and torch version, here a 2-core AMD EPYC, torch 2.13.0+cpu, stable-baselines3 2.9.2, so they are read as
samples of what a seed gives). All are marked slow (``pytest -m slow``): the simple maze's take well under a minute
each on one CPU core, the catcher's several minutes (the shortest run that separates; see its test).

The identity-style check, SB3's IdentityEnv reward threshold, is ``tests/test_run.py::
test_identity_env_reaches_sb3s_reward_threshold``.

The key maze has no check here: no short offline run learns it. With the paper's settings and 20,000 random
transitions, the greedy policy's good-action rate (``examples.key_maze_diagnostics.diagnose``, 10 mazes) after 250 to
2000 gradient steps stays within 0.11 of a random action's on the training mazes (seed 0: 0.37-0.43 against 0.32;
seed 1: 0.31 against 0.315) and at or below it on held-out mazes (0.24-0.31 against 0.30), and the reward model does
not yet tell the key-taking transitions apart (``key_detection_rate`` 0). With a target refresh every 100 gradient
steps, or 2000 transitions, it stays within 0.15 and does not grow with the steps (2000 transitions, seed 0: 0.46,
0.35, 0.41 at 500, 1000, 1500 steps). results/key_maze (5 seeds, 14k gradient steps, 31-42 min a run) is the shortest
committed run above random (good-action rate 0.54-0.62 against 0.28-0.31 on the training mazes), and its
paper-protocol scores are at or below the random walk's up to 8k steps.
"""

from typing import Any

import numpy as np
import pytest
from crar_envs import CatcherEnv, SimpleMazeEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from examples.agents import make_model
from examples.simple_maze import NO_LD, true_transitions
from sb3_crar import CRAR
from sb3_crar.metrics import encode_observations, spread, trustworthiness
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import CATCHER, SIMPLE_MAZE


# -- simple maze: the layout kept with L_d, collapsed without it (the paper's Fig. 4) -----------------------------------
def trained_maze_agent(seed: int, gradient_steps: int, **overrides: Any) -> tuple[CRAR, np.ndarray, np.ndarray]:
    """
    The protocol of ``examples/simple_maze.py``: the paper's settings, 5000 random transitions (10 episodes of 500
    steps from the doorway), then offline training.

    :return: the agent, and the observation and true coordinates of every reachable state
    """
    model = make_model(SIMPLE_MAZE, seed, SIMPLE_MAZE.run["transitions"], **overrides)
    collect_random_transitions(model, SIMPLE_MAZE.run["transitions"])
    env = model.get_env()
    assert isinstance(env, DummyVecEnv)
    maze = env.envs[0].unwrapped
    assert isinstance(maze, SimpleMazeEnv)
    observations, states, _, _ = true_transitions(maze)
    model.learn_offline(gradient_steps)
    return model, observations, states


#: Gradient steps of the simple-maze runs: 250 already separate the two arms (with L_d trustworthiness 0.866-0.894 and
#: spread 0.82-0.85 over seeds 0-2, without 0.523-0.614 and 0.0001-0.0009 over seeds 0-3), 500 give a margin.
MAZE_STEPS = 500
#: Trustworthiness (5 neighbours) between the two arms at 500 steps: with L_d 0.907-0.945 over seeds 0-3, without
#: 0.520-0.615 (and the untrained encoder 0.521-0.638); about halfway. At 3000 steps (results/simple_maze_quick_summary/
#: summary.json, 5 seeds): 0.957 [0.921, 0.991] with L_d, 0.586 [0.536, 0.642] without.
MAZE_TRUSTWORTHINESS = 0.77
#: Spread (range of the abstract states over the unit ball's diameter, 1: the whole ball) with L_d: 0.929-0.974 at
#: 500 steps over seeds 0-3, 0.0017-0.0026 for the untrained encoder (which maps every state to about one point);
#: halfway. At 3000 steps (the summary above): 0.9771 [0.9713, 0.9844].
MAZE_SPREAD = 0.47
#: Without L_d the states collapse from the untrained encoder's spread: to 0.14-0.35 of it at 500 steps over seeds
#: 0-3 (0.0003-0.0009 against 0.0017-0.0026; at 3000 steps the summary gives 0.0004 [0.0003, 0.0005]), while an
#: agent that does not learn keeps 1.0 of it and one with L_d grows it several hundred times; about halfway to 1.
MAZE_COLLAPSE_RATIO = 0.67


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("with_l_d", [True, False], ids=["with_L_d", "without_L_d"])
def test_simple_maze_keeps_its_layout_with_l_d_and_collapses_without(with_l_d: bool, seed: int) -> None:
    """
    The paper's Fig. 4: after a short offline run on 5000 random transitions, the 2-D abstract states keep the maze's
    layout with the representation loss L_d (trustworthiness against the true coordinates, spread) and collapse to a
    point without it (L_d1, L'_d1 and L_d2 at weight 0, the ``no_Ld`` variant of ``examples/simple_maze.py``).

    Per seed (0, 1, 2, 3) at 500 gradient steps, measured with this test's code (the protocol of
    ``examples/simple_maze.py``; the measures at 500 steps of one run per seed and arm, read on the way):
    with L_d, trustworthiness 0.9453, 0.9318, 0.9212, 0.9069 and spread 0.9503, 0.9741, 0.9286, 0.9289; without L_d,
    trustworthiness 0.5201, 0.5245, 0.6034, 0.6149 and spread 0.0003, 0.0009, 0.0005, 0.0003; the untrained encoder
    (the same seeds): trustworthiness 0.5588, 0.6250, 0.6381, 0.5206 and spread 0.0018, 0.0026, 0.0017, 0.0022.
    """
    overrides: dict[str, Any] = {} if with_l_d else {"loss_weights": NO_LD}
    untrained = make_model(SIMPLE_MAZE, seed, 10, **overrides)
    model, observations, states = trained_maze_agent(seed, MAZE_STEPS, **overrides)
    initial_spread = spread(encode_observations(untrained.policy, observations))
    x = encode_observations(model.policy, observations)
    kept, spread_now = trustworthiness(x, states), spread(x)
    if with_l_d:
        assert kept > MAZE_TRUSTWORTHINESS and spread_now > MAZE_SPREAD, (kept, spread_now)
    else:
        assert kept < MAZE_TRUSTWORTHINESS and spread_now < MAZE_COLLAPSE_RATIO * initial_spread, (
            kept,
            spread_now,
            initial_spread,
        )


# -- catcher: catching more than a random policy (the paper's Fig. 5 and appendix) --------------------------------------
def catch_rate(model: CRAR) -> float:
    """
    The greedy (D = 0) policy's catch rate, exactly: the mean over the 20 first states a reset draws uniformly (ball
    column 0 or 9, paddle column 0-9), each played to its end (the policy and the catcher are deterministic, so one
    episode per first state is its whole outcome).
    """
    env = CatcherEnv()
    env.reset(seed=0)
    caught = []
    for ball_col in CatcherEnv.BALL_COLS:
        for paddle_col in range(CatcherEnv.FIELD_SIZE):
            obs, _ = env.set_state(0, ball_col, paddle_col)
            terminated, reward = False, 0.0
            while not terminated:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, _, _ = env.step(int(action))
            caught.append(reward > 0)
    return float(np.mean(caught))


def random_policy_catch_rate() -> float:
    """
    A uniformly random policy's catch rate on the same 20 first states, exactly: the distribution of the paddle's
    column is carried down the rows with the catcher's own steps (each action with probability 1/2).
    """
    env = CatcherEnv()
    env.reset(seed=0)
    rates = []
    for ball_col in CatcherEnv.BALL_COLS:
        for paddle_col in range(CatcherEnv.FIELD_SIZE):
            mass, caught = {paddle_col: 1.0}, 0.0
            for row in range(env.bottom_row):
                below: dict[int, float] = {}
                for col, probability in mass.items():
                    for action in (0, 1):
                        env.set_state(row, ball_col, col)
                        _, reward, terminated, _, info = env.step(action)
                        if terminated:
                            caught += probability / 2 * (reward > 0)
                        else:
                            below[info["paddle_col"]] = below.get(info["paddle_col"], 0.0) + probability / 2
                mass = below
            rates.append(caught)
    return float(np.mean(rates))


#: Environment steps of the catcher runs (12,400 gradient steps after the paper's 100 random steps): from here on every
#: seed measured (0-3) and every seed of results/catcher_15k catches every ball; at 10,500 steps seed 2 catches 0.8,
#: at 9500 0.6 (see the test).
CATCHER_STEPS = 12_500
#: The greedy catch rate a run must reach: halfway between the learners' (1.0 at 12,500 steps, seeds 0-3 measured
#: and the 5 seeds of results/catcher_15k/summary.md) and 0.5, what an agent that does not learn scores (see the test).
CATCHER_THRESHOLD = 0.75


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_catcher_catches_more_than_a_random_policy(seed: int) -> None:
    """
    The catcher with the paper's settings (``sb3_crar.paper.CATCHER``, as ``python -m examples.catcher``: a uniformly
    random behaviour policy, 100 random steps before learning) catches clearly more balls than a random policy, and
    than an agent that does not learn, after 12,500 steps. The catch rate is the greedy (D = 0) policy's over the 20
    first states (exact: see :func:`catch_rate`).

    Baselines, measured here: a uniformly random policy catches 0.2 of the balls (:func:`random_policy_catch_rate`);
    the untrained agent of each of seeds 0-5 moves the same way from every state and catches 0.5, every ball on one
    side. This test fails when the agent does not learn: with a learning rate of 1e-12 seed 0 catches 0.5 after the
    12,500 steps, and without L_mf (its weight 0) 0.0.

    The learners, per seed, greedy catch rate over the 20 first states (this test's protocol, checkpoints of one run
    per seed: ``examples.catcher``'s model, ``learn(12_500)`` with the rate measured on the way):

    - seeds 0, 1, 2, 3 at 4000 steps: 0.75, 0.75, 0.5, 0.7 (seeds 4, 5: 0.2, 0.5); at 7500 steps: 0.8, 0.95, 0.5, 0.8;
      at 8500 steps: 0.9, 1.0, 0.45, 0.85; at 10,500 steps: 1.0, 1.0, 0.8, 1.0;
    - at 12,500 steps: 1.0, 1.0, 1.0, 1.0.

    Shorter runs do not separate: within the ~2 minutes of a 4000-step run no threshold above 0.5 holds for every seed.
    results/catcher_15k (5 seeds, 50 episodes an evaluation) agrees: every seed catches every ball from 12.5k steps on
    (docs/results.md, "The catch rate holds in every seed"), seed 2 still 0.68 at 7.5k and 0.66 at 10k.
    """
    random_rate = random_policy_catch_rate()
    assert random_rate == pytest.approx(0.2)
    model = make_model(CATCHER, seed, CATCHER_STEPS, env=CATCHER.env_id, learning_starts=100, planning_depth=0)
    model.learn(CATCHER_STEPS)
    rate = catch_rate(model)
    assert rate >= CATCHER_THRESHOLD > random_rate, rate
