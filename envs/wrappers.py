"""
Observation wrappers for the CRAR environments, and for MiniGrid.

:class:`NegativeImage` shows every image as its negative, the change of rendering of the paper's transfer
experiment (appendix "Illustration of transfer learning": "the negative of an image [is] the image where all pixels
have the opposite value").

:class:`MiniGridPixels` (and :func:`minigrid_pixels`) turn a MiniGrid environment into channel-first ``uint8``
images of the full grid, what ``CnnPolicy`` takes. MiniGrid is optional (``pip install "sb3-crar[minigrid]"``): it
is imported only when one of them is used.
"""

from typing import Any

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


def _minigrid_wrappers() -> tuple[Any, Any]:
    """MiniGrid's ``RGBImgObsWrapper`` and ``ImgObsWrapper``, imported here so that ``crar_envs`` needs no MiniGrid."""
    try:
        from minigrid.wrappers import ImgObsWrapper, RGBImgObsWrapper
    except ImportError as error:
        raise ImportError('MiniGrid is not installed: pip install "sb3-crar[minigrid]" (or pip install minigrid)') from error
    return RGBImgObsWrapper, ImgObsWrapper


class MiniGridPixels(gym.ObservationWrapper[np.ndarray, int, dict]):
    """
    MiniGrid's fully observable RGB image of the whole grid, channel-first: MiniGrid's ``RGBImgObsWrapper``
    (``tile_size`` pixels per cell) and ``ImgObsWrapper`` (the image alone, without the mission string), then a
    transpose to ``(3, H, W)``. ``MiniGrid-Empty-8x8-v0`` with ``tile_size=8`` gives 3x64x64 ``uint8`` images.

    Usable from a zoo configuration: ``env_wrapper: [{crar_envs.MiniGridPixels: {tile_size: 8}}]``.

    :param env: a MiniGrid environment (its observations are dicts with an ``"image"`` key)
    :param tile_size: pixels per grid cell (an integer >= 1)
    """

    def __init__(self, env: gym.Env, tile_size: int = 8) -> None:
        if not isinstance(tile_size, (int, np.integer)) or isinstance(tile_size, bool) or tile_size < 1:
            raise ValueError(f"tile_size: pixels per grid cell, an integer >= 1, got {tile_size!r}")
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "image" not in space.spaces:
            raise TypeError(
                f"env: MiniGridPixels needs a MiniGrid environment (a Dict observation space with an 'image' key), got {space}"
            )
        rgb_wrapper, image_wrapper = _minigrid_wrappers()
        super().__init__(image_wrapper(rgb_wrapper(env, tile_size=int(tile_size))))
        height, width, channels = self.env.observation_space.shape  # type: ignore[misc]
        self.tile_size = int(tile_size)
        self.observation_space = spaces.Box(0, 255, (channels, height, width), np.uint8)

    def observation(self, observation: Any) -> np.ndarray:
        """
        :param observation: the ``(H, W, 3)`` RGB image of the grid
        :return: the same image, ``(3, H, W)``
        """
        return np.ascontiguousarray(np.transpose(observation, (2, 0, 1)))


def minigrid_pixels(env_id: str, tile_size: int = 8, **make_kwargs: Any) -> gym.Env:
    """
    ``gym.make(env_id)`` of a MiniGrid environment, wrapped in :class:`MiniGridPixels`.

    :param env_id: a MiniGrid id, e.g. ``"MiniGrid-Empty-8x8-v0"`` (importing ``minigrid`` registers them)
    :param tile_size: pixels per grid cell
    :param make_kwargs: keyword arguments of ``gym.make`` (``render_mode``, ``max_episode_steps``, ...)
    :return: the environment, with ``(3, H, W)`` ``uint8`` image observations
    """
    _minigrid_wrappers()
    import minigrid  # noqa: F401  (registers the MiniGrid-... environments)

    return MiniGridPixels(gym.make(env_id, **make_kwargs), tile_size=tile_size)
