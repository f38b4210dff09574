"""
SB3's ``OffPolicyAlgorithm`` with two ways of learning it lacks, each computing what an uninterrupted run computes:

- **resuming inside a rollout**: a model saved by a callback in the middle of a rollout (``CheckpointCallback``,
  ``EvalCallback``) and resumed with ``learn(..., reset_num_timesteps=False)`` first does the work the rollout had
  left (:meth:`ResumableOffPolicyAlgorithm._resume_interrupted_rollout`), so counters, schedules and gradient steps go
  on as if the run had never stopped; all the bookkeeping is in the section "resuming" below;
- **offline (batch) learning**: :meth:`ResumableOffPolicyAlgorithm.learn_offline`, gradient steps on the replay
  buffer alone, on SB3's own setup path (``_setup_learn``), with or without an environment.

CRAR (:mod:`sb3_crar.crar`) is one; nothing here is specific to it.
"""

from typing import TypeVar

from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import MaybeCallback, RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv

from sb3_crar.validation import check_int

SelfAlgorithm = TypeVar("SelfAlgorithm", bound="ResumableOffPolicyAlgorithm")


class _NoEnvironment:
    """What SB3's ``_setup_learn`` asks of an environment, a reset, for offline training without one."""

    num_envs = 1

    def reset(self) -> None:
        return None


class ResumableOffPolicyAlgorithm(OffPolicyAlgorithm):
    """
    An ``OffPolicyAlgorithm`` that resumes exactly from checkpoints saved inside a rollout and learns offline from its
    replay buffer (see the module's docstring). Subclasses implement ``train`` as for SB3.
    """

    def learn(
        self: SelfAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAlgorithm:
        """
        Train by interacting with the environment (see SB3's ``OffPolicyAlgorithm.learn``).

        To resume a run from a checkpoint (``CheckpointCallback(save_replay_buffer=True)``): ``Algorithm.load(path, env)``,
        ``load_replay_buffer(...)``, then ``learn(remaining_timesteps, reset_num_timesteps=False)``: the counters, the
        exploration and learning-rate schedules and the target refresh phase go on as in an uninterrupted run.

        :param total_timesteps: number of environment steps (added to ``num_timesteps`` when not resetting)
        :param callback: callback(s) called after every environment step
        :param log_interval: dump the logs every ``log_interval`` episodes
        :param tb_log_name: the name of the run for TensorBoard logging (default: the class name, e.g. ``"CRAR"``)
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model
        """
        try:
            return super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=tb_log_name or type(self).__name__,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
        finally:
            self._mark_rollout_start()  # no rollout is left half done after learn() returns

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        self._mark_rollout_start()
        return super().collect_rollouts(env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        total_timesteps, callback = super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        self._resume_interrupted_rollout(reset_num_timesteps)
        return total_timesteps, callback

    # -- resuming: a checkpoint saved inside a rollout resumes as an uninterrupted run ------------------------------
    def _mark_rollout_start(self) -> None:
        """
        Remember where the current rollout began. A model saved during a rollout (``CheckpointCallback``,
        ``EvalCallback``) keeps it, so that resuming finishes the rollout's work (:meth:`_resume_interrupted_rollout`).
        """
        self._rollout_start = self.num_timesteps

    def _resume_interrupted_rollout(self, reset_num_timesteps: bool) -> None:
        """
        Callbacks run after an environment step but before its progress and exploration update and before the
        rollout's gradient steps: a checkpoint saved then misses them. When its run goes on (``reset_num_timesteps``
        False), do them first: that step's progress and exploration update and, when the rollout was complete
        (``train_freq`` in steps), its gradient steps.

        :param reset_num_timesteps: whether the new ``learn()`` starts a new run
        """
        collected = self.num_timesteps - getattr(self, "_rollout_start", self.num_timesteps)
        self._mark_rollout_start()
        if reset_num_timesteps or collected <= 0:
            return
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        self._on_step()
        train_freq = self.train_freq
        complete = (
            isinstance(train_freq, TrainFreq)
            and train_freq.unit == TrainFrequencyUnit.STEP
            and collected >= train_freq.frequency * self.n_envs
        )
        if complete and self.num_timesteps > self.learning_starts:
            gradient_steps = self.gradient_steps if self.gradient_steps >= 0 else collected
            if gradient_steps > 0:
                self.train(gradient_steps=gradient_steps, batch_size=self.batch_size)

    # -- offline (batch) learning ---------------------------------------------------------------------------------
    def learn_offline(
        self: SelfAlgorithm,
        gradient_steps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAlgorithm:
        """
        Train for ``gradient_steps`` gradient steps on the replay buffer alone, with no environment step (batch RL).

        Fill the buffer first (:func:`sb3_crar.offline.collect_random_transitions`, or ``load_replay_buffer``).
        Callbacks are called after every gradient step, so ``EvalCallback(eval_env, eval_freq=2000)`` evaluates
        every 2000 gradient steps. In this mode ``num_timesteps`` (the logger's x-axis and the progress of the
        learning-rate schedule) counts gradient steps. No environment is needed (a model loaded without one trains);
        ``reset_num_timesteps=False`` resumes a run: ``gradient_steps`` more steps, on the same schedules.

        :param gradient_steps: number of gradient steps
        :param callback: callback(s) called after every gradient step
        :param log_interval: dump the logs every ``log_interval`` gradient steps
        :param tb_log_name: the name of the run for TensorBoard logging (default: the class name, e.g. ``"CRAR"``)
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model
        """
        check_int("gradient_steps", gradient_steps, 1)
        if self.replay_buffer is None or self.replay_buffer.size() == 0:
            raise ValueError("replay buffer: empty; collect transitions (collect_random_transitions) or load a buffer first")
        # SB3's setup resets the environment, which offline training never steps: a model without one (loaded
        # without an env) lends it a stand-in for that reset
        env = self.env
        self.env = env if env is not None else _NoEnvironment()  # type: ignore[assignment]
        try:
            name = tb_log_name or type(self).__name__
            total_timesteps, callback = self._setup_learn(gradient_steps, callback, reset_num_timesteps, name, progress_bar)
        finally:
            self.env = env
        callback.on_training_start(locals(), globals())
        while self.num_timesteps < total_timesteps:
            self.num_timesteps += 1
            self._mark_rollout_start()  # nothing is left undone when a callback saves the model
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self.train(1, self.batch_size)
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if log_interval > 0 and self.num_timesteps % log_interval == 0:
                self.logger.record("train/n_updates", self._n_updates)
                self.logger.dump(step=self.num_timesteps)
        callback.on_training_end()
        return self
