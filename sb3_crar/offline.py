"""
Offline (batch) data: transitions gathered by a uniformly random policy, as in the paper's batch experiments.

    model = CRAR("CnnPolicy", "CRAR/KeyMaze-v0", buffer_size=200_000)
    collect_random_transitions(model, 200_000)      # fill model.replay_buffer
    model.save_replay_buffer("keymaze_random.pkl")  # a dataset file; model.load_replay_buffer(...) reloads it
    model.learn_offline(100_000, callback=EvalCallback(eval_env, eval_freq=2000))
"""

import numpy as np
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm


def collect_random_transitions(model: OffPolicyAlgorithm, n_transitions: int) -> None:
    """
    Step the model's environment with uniformly random actions and store ``n_transitions`` transitions in its replay
    buffer (terminal observations and time-limit truncations are stored as SB3's own collection stores them).

    Uses the model's action space generator, so a seeded model collects the same data every time.

    :param model: the agent whose environment and replay buffer are used
    :param n_transitions: number of transitions to store (rounded up to a multiple of the number of envs)
    """
    if n_transitions < 1:
        raise ValueError(f"n_transitions: must be >= 1, got {n_transitions}")
    env = model.get_env()
    if env is None or model.replay_buffer is None:
        raise ValueError("model: needs an environment and a replay buffer (create it with an env)")
    n_envs = env.num_envs
    obs = env.reset()
    for _ in range(-(-n_transitions // n_envs)):
        actions = np.array([model.action_space.sample() for _ in range(n_envs)])
        new_obs, rewards, dones, infos = env.step(actions)
        next_obs = np.array(new_obs, copy=True)
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, next_obs, actions.reshape(n_envs, -1), rewards, dones, infos)  # type: ignore[arg-type]
        obs = new_obs
    model._last_obs = obs  # type: ignore[assignment]  # so that a later learn() continues from here
