"""
What the experiments' agents share: CRAR built from the paper's settings of an experiment (:mod:`sb3_crar.paper`),
and the seed of the episodes they are tested on.
"""

from typing import Any

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.type_aliases import GymEnv

from sb3_crar import CRAR
from sb3_crar.paper import Experiment

#: Seed of the first reset of the test episodes (the held-out key mazes; the catcher's evaluation episodes), never a
#: training seed (those are the run's seed + env index).
TEST_SEED = 10_000


def make_model(experiment: Experiment, seed: int, buffer_size: int, env: GymEnv | str | None = None, **overrides: Any) -> CRAR:
    """
    CRAR (``CnnPolicy``) with the paper's settings of ``experiment``.

    :param experiment: the experiment (:mod:`sb3_crar.paper`)
    :param seed: seed of the agent and of its environment
    :param buffer_size: replay buffer size
    :param env: the agent's environment (default: one ``experiment.env_id`` with ``experiment.env_kwargs``, seeded
        with ``seed``)
    :param overrides: further CRAR arguments, or changes to the paper's (see :meth:`Experiment.crar_kwargs`)
    :return: the agent, its buffer empty
    """
    if env is None:
        env = make_vec_env(experiment.env_id, n_envs=1, seed=seed, env_kwargs=experiment.env_kwargs)
    return CRAR("CnnPolicy", env, buffer_size=buffer_size, seed=seed, **experiment.crar_kwargs(**overrides))
