"""
Learning checks: short runs of the paper's experiments, each of which fails when the agent stops learning (a loss
weight set to 0, a learning rate of about 0). Each threshold is written next to its test with its source: a committed
result over seeds, or the per-seed values measured for the short length used here (the command is in the test's
docstring; the values are deterministic on one machine and torch version, so they are read as samples of what a seed
gives). The runs take from seconds to a minute or two on one CPU core: they are marked slow (``pytest -m slow``).

The identity-style check, SB3's IdentityEnv reward threshold, is ``tests/test_run.py::
test_identity_env_reaches_sb3s_reward_threshold``.
"""

from typing import Any

import numpy as np
import pytest
from crar_envs import SimpleMazeEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from examples.agents import make_model
from examples.simple_maze import NO_LD, true_transitions
from sb3_crar import CRAR
from sb3_crar.metrics import encode_observations, spread, trustworthiness
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import SIMPLE_MAZE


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


#: Gradient steps of the simple-maze runs: 250 already separate the two arms, 500 give a margin (see the test).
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

    Per seed (0, 1, 2, 3) at 500 gradient steps, measured with this test's protocol (that of ``python -m
    examples.simple_maze --gradient-steps 500 --seed K --variants crar no_Ld``):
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
