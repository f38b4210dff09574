"""The ``accept`` hook of collect_random_transitions: rejected transitions are not stored and start a new episode."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from crar_envs import SimpleMazeEnv
from crar_envs.grid import AGENT
from stable_baselines3.common.env_util import make_vec_env

from sb3_crar import CRAR, offline
from sb3_crar.offline import collect_random_transitions

KWARGS: dict[str, Any] = dict(buffer_size=400, batch_size=8, seed=0, learning_starts=0, policy_kwargs=dict(latent_dim=2))


class ResetCounter(gym.Wrapper):
    resets = 0

    def reset(self, **kwargs):
        ResetCounter.resets += 1
        return super().reset(**kwargs)


def make_model(n_envs: int = 1) -> CRAR:
    env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=n_envs, seed=0, wrapper_class=ResetCounter)
    return CRAR("CnnPolicy", env, **KWARGS)


def rows(observations: np.ndarray) -> np.ndarray:
    """The agent's row in each simple-maze image ``(N, 1, 48, 48)``."""
    cells = observations[:, 0, :: SimpleMazeEnv.CELL_PX, :: SimpleMazeEnv.CELL_PX]
    return np.array([np.argwhere(grid == AGENT)[0][0] for grid in cells])


def test_rejected_transitions_are_never_stored_and_each_starts_a_new_episode():
    model = make_model()
    decisions: list[bool] = []

    def accept(info):
        decisions.append(info["agent_pos"][0] > 3)  # reject every move into rows 1-3
        return decisions[-1]

    ResetCounter.resets = 0
    collect_random_transitions(model, 300, accept=accept)
    buffer = model.replay_buffer
    assert buffer.size() == 300 and decisions.count(True) == 300
    n_rejected = decisions.count(False)
    assert n_rejected > 10  # a random walk from the doorway (row 4) often moves up
    assert rows(buffer.next_observations[:300, 0]).min() > 3 and rows(buffer.observations[:300, 0]).min() > 3
    assert ResetCounter.resets == 1 + n_rejected  # the first reset, then one after each rejection
    assert not buffer.dones[:300].any()  # a cut episode is not a terminal one
    # After a rejection, the next stored transition starts from the reset state (the doorway).
    doorway = SimpleMazeEnv().observation_of(SimpleMazeEnv.DOORWAY)
    stored = np.cumsum(decisions)  # number of transitions stored after each call
    for call, accepted in enumerate(decisions[:-1]):
        if not accepted and decisions[call + 1]:
            np.testing.assert_array_equal(buffer.observations[stored[call], 0], doorway)


def test_accepting_everything_is_the_plain_collection():
    plain, hooked = make_model(), make_model()
    collect_random_transitions(plain, 150)
    collect_random_transitions(hooked, 150, accept=lambda info: True)
    for name in ("observations", "next_observations", "actions", "dones"):
        np.testing.assert_array_equal(getattr(plain.replay_buffer, name), getattr(hooked.replay_buffer, name))


def test_accept_needs_a_single_env():
    with pytest.raises(ValueError, match="accept"):
        collect_random_transitions(make_model(n_envs=2), 10, accept=lambda info: True)


def test_rejecting_everything_fails(monkeypatch):
    monkeypatch.setattr(offline, "MAX_CONSECUTIVE_REJECTIONS", 20)
    with pytest.raises(RuntimeError, match="accept"):
        collect_random_transitions(make_model(), 10, accept=lambda info: False)
