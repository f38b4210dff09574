"""
Observation wrappers for the CRAR environments.

:class:`NegativeImage` shows every image as its negative, the change of rendering of the paper's transfer
experiment (appendix "Illustration of transfer learning": "the negative of an image [is] the image where all pixels
have the opposite value").
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def check_image_space(space: spaces.Space, name: str = "observation_space") -> spaces.Box:
    """
    Check that a space holds ``uint8`` images (a ``Box`` of dtype ``uint8``).

    :param space: the space to check
    :param name: how the space is called in the error message
    :return: the space, as a ``Box``
    :raises TypeError: when the space is not a ``uint8`` ``Box``
    """
    if not isinstance(space, spaces.Box) or space.dtype != np.uint8:
        raise TypeError(f"{name}: negative images need a uint8 Box observation space (images), got {space}")
    return space


def negative(observation: np.ndarray, space: spaces.Box) -> np.ndarray:
    """
    The negative of an image: ``low + high - x`` pixel by pixel, i.e. ``255 - x`` for images in [0, 255].

    The negative lies in the same space, and the negative of the negative is the image itself.

    :param observation: a ``uint8`` image of the space, or a batch of them (the space's shape last)
    :param space: the ``uint8`` ``Box`` the image belongs to
    :return: the negative image, ``uint8``, same shape
    """
    # (high - x) + low stays in [low, high] for x in [low, high], so uint8 arithmetic never wraps around
    return (space.high - observation) + space.low


class NegativeImage(gym.ObservationWrapper[np.ndarray, int, np.ndarray]):
    """
    Show the negative of every observation (``255 - x`` for images in [0, 255]); the observation space is unchanged.

    :param env: an environment with a ``uint8`` ``Box`` observation space
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._space = check_image_space(env.observation_space)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """
        :param observation: the environment's image
        :return: its negative
        """
        return negative(observation, self._space)
