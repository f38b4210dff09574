"""
A replay buffer that replays the episodes that reached a reward more often (beyond the paper, which samples its
replay memory uniformly).

Where the reward is sparse, the few episodes that reach it are a small part of the buffer (on MiniGrid DoorKey-5x5,
few of an epsilon-greedy agent's training episodes reach the goal in its first 100k steps: ``docs/results.md``), and
the reward's value spreads back along their paths slowly. :class:`SuccessReplayBuffer` draws a share of
every batch from the transitions of the episodes whose return exceeded a threshold, the rest uniformly as SB3's
:class:`~stable_baselines3.common.buffers.ReplayBuffer` does. It works with any SB3 off-policy algorithm with a
``ReplayBuffer`` (``CRAR``, ``DQN``, ``QRDQN``...)::

    CRAR("CnnPolicy", env, replay_buffer_class=SuccessReplayBuffer, replay_buffer_kwargs={"success_fraction": 0.25})
"""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_crar.validation import check_real


class SuccessReplayBuffer(ReplayBuffer):
    """
    SB3's replay buffer, with a share of each batch drawn from the transitions of successful episodes.

    An episode is successful when its return (the sum of its rewards as stored, before any ``VecNormalize``) exceeds
    ``success_return``; its transitions are marked when it ends, and unmarked when the buffer overwrites them. A
    batch of ``batch_size`` takes ``round(success_fraction * batch_size)`` transitions uniformly (with replacement)
    among the marked ones, the rest uniformly from the whole buffer as SB3's; before any episode succeeded, the
    whole batch is uniform. Draws use NumPy's global generator, as SB3's buffers do, so a seeded run is
    reproducible.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        which reduces by almost a factor two the memory used,
        at a cost of more complexity.
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    :param success_fraction: share of each batch drawn from the successful episodes' transitions, in [0, 1]
    :param success_return: an episode whose return exceeds it is successful (default 0: any positive return, e.g.
        MiniGrid's goal)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        success_fraction: float = 0.25,
        success_return: float = 0.0,
    ):
        self.success_fraction = check_real("replay_buffer_kwargs['success_fraction']", success_fraction, 0.0, 1.0)
        self.success_return = check_real("replay_buffer_kwargs['success_return']", success_return)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        #: whether the transition at (position, env) belongs to a successful episode
        self.successful = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        # the running episode of each env: its return and the positions of its transitions (the last buffer_size)
        self._returns = np.zeros(self.n_envs, dtype=np.float64)
        self._episodes: list[list[int]] = [[] for _ in range(self.n_envs)]

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos = self.pos
        self.successful[pos] = False  # overwritten: no longer the transition of the episode it was marked for
        super().add(obs, next_obs, action, reward, done, infos)
        self._returns += np.asarray(reward, dtype=np.float64).reshape(self.n_envs)
        for env, ended in enumerate(np.asarray(done).reshape(self.n_envs)):
            episode = self._episodes[env]
            episode.append(pos)
            if len(episode) > self.buffer_size:  # older positions hold this episode's later steps now
                del episode[0]
            if ended:
                if self._returns[env] > self.success_return:
                    self.successful[episode, env] = True
                self._returns[env] = 0.0
                episode.clear()

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """
        Sample a batch: ``round(success_fraction * batch_size)`` transitions of successful episodes (none before the
        first), the others as SB3's ``ReplayBuffer.sample``.

        :param batch_size: Number of element to sample
        :param env: associated gym VecEnv to normalize the observations/rewards when sampling
        :return: the batch, the successful episodes' transitions last
        """
        positions, envs = np.nonzero(self.successful)
        if self.optimize_memory_usage and self.full:  # its next observation is overwritten, as SB3's sample() excludes it
            kept = positions != self.pos
            positions, envs = positions[kept], envs[kept]
        n_success = round(self.success_fraction * batch_size) if positions.size else 0
        uniform = super().sample(batch_size - n_success, env=env) if n_success < batch_size else None
        if n_success == 0:
            assert uniform is not None
            return uniform
        chosen = np.random.randint(0, positions.size, size=n_success)
        success = self._get_samples_at(positions[chosen], envs[chosen], env)
        if uniform is None:
            return success
        assert uniform.discounts is None and success.discounts is None  # a plain ReplayBuffer's batches have none
        return ReplayBufferSamples(*(th.cat([a, b]) for a, b in zip(uniform[:5], success[:5], strict=True)))

    def _get_samples_at(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        """
        The transitions at the given positions and environments (SB3's ``_get_samples`` draws the environments).

        :param batch_inds: positions in the buffer
        :param env_indices: the environment of each
        :param env: associated gym VecEnv to normalize the observations/rewards
        :return: the transitions
        """
        next_inds = (batch_inds + 1) % self.buffer_size if self.optimize_memory_usage else batch_inds
        stored_next = self.observations if self.optimize_memory_usage else self.next_observations
        obs = self._normalize_obs(self.observations[batch_inds, env_indices, :], env)
        next_obs = self._normalize_obs(stored_next[next_inds, env_indices, :], env)
        assert isinstance(obs, np.ndarray) and isinstance(next_obs, np.ndarray)  # a ReplayBuffer's, not a dict's
        data = (
            obs,
            self.actions[batch_inds, env_indices, :],
            next_obs,
            # only the dones that are not timeouts, as SB3's
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*(self.to_torch(array) for array in data))
