"""
Offline (batch) data: transitions gathered by a uniformly random policy, as in the paper's batch experiments.

    model = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=200_000)
    collect_random_transitions(model, 200_000)      # fill model.replay_buffer
    model.save_replay_buffer("keymaze_random.pkl")  # a dataset file; model.load_replay_buffer(...) reloads it
    model.learn_offline(100_000, callback=EvalCallback(eval_env, eval_freq=2000))

A filtered dataset (the paper's exploration experiment: no transition into the top part of the simple maze):

    collect_random_transitions(model, 5000, accept=lambda info: info["agent_pos"][0] > 2)
"""

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

#: With ``accept``, collection stops with an error after this many rejected transitions in a row.
MAX_CONSECUTIVE_REJECTIONS = 100_000


def collect_random_transitions(
    model: OffPolicyAlgorithm,
    n_transitions: int,
    accept: Callable[[dict[str, Any]], bool] | None = None,
) -> None:
    """
    Step the model's environment with uniformly random actions and store ``n_transitions`` transitions in its replay
    buffer (terminal observations and time-limit truncations are stored as SB3's own collection stores them).

    Uses the model's action space generator, so a seeded model collects the same data every time.

    With ``accept``, every step's ``info`` is passed to ``accept`` first; a rejected transition is not stored and the
    environment is reset, so a new episode starts (the paper's "the transition is discarded and the agent starts a
    new epoch"). Rejected steps do not count: ``n_transitions`` accepted transitions are stored. The transition
    stored before a rejection keeps ``done=False`` (the episode was cut short, it did not end).

    :param model: the agent whose environment and replay buffer are used
    :param n_transitions: number of transitions to store (rounded up to a multiple of the number of envs)
    :param accept: ``None`` (store every transition), or a function of a step's ``info`` dict returning whether to
        store that transition; only with a single environment (``n_envs == 1``)
    """
    if n_transitions < 1:
        raise ValueError(f"n_transitions: must be >= 1, got {n_transitions}")
    env = model.get_env()
    if env is None or model.replay_buffer is None:
        raise ValueError("model: needs an environment and a replay buffer (create it with an env)")
    n_envs = env.num_envs
    if accept is not None and n_envs != 1:
        raise ValueError(f"accept: only supported with a single environment (n_envs=1), got n_envs={n_envs}")
    obs = env.reset()
    stored = 0
    rejections = 0
    while stored < n_transitions:
        actions = np.array([model.action_space.sample() for _ in range(n_envs)])
        new_obs, rewards, dones, infos = env.step(actions)
        if accept is not None and not accept(infos[0]):
            rejections += 1
            if rejections >= MAX_CONSECUTIVE_REJECTIONS:
                raise RuntimeError(f"accept: rejected {rejections} transitions in a row, after storing {stored}")
            obs = env.reset()
            continue
        rejections = 0
        next_obs = np.array(new_obs, copy=True)
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, actions.reshape(n_envs, -1), rewards, dones, infos)  # type: ignore[arg-type]
        obs = new_obs
        stored += n_envs
    model._last_obs = obs  # type: ignore[assignment]  # so that a later learn() continues from here
