"""
Gymnasium environments of the CRAR paper (François-Lavet et al., AAAI 2019), with image observations.

Importing ``crar_envs`` registers:

- ``CRAR/SimpleMaze-v0``: :class:`SimpleMazeEnv`, two rooms and a doorway, no reward;
- ``CRAR/Catcher-v0``: :class:`CatcherEnv`, catch a falling ball;
- ``CRAR/KeyMaze-v0``: :class:`KeyMazeEnv`, collect the keys of a new random labyrinth each episode.

Observations are ``uint8`` channel-first images (1, H, W). Episode caps are constructor keyword arguments
(``max_episode_steps``) handled inside the environments, so no ``TimeLimit`` wrapper is added.

Beyond the paper, :func:`minigrid_pixels` (``crar_envs.minigrid_pixels("MiniGrid-Empty-8x8-v0", tile_size=8)``) and
the :class:`MiniGridPixels` wrapper give MiniGrid environments as channel-first RGB images of the full grid; they
need the optional ``minigrid`` package (``pip install "sb3-crar[minigrid]"``), imported only when used.
"""

import gymnasium

from .catcher import CatcherEnv
from .key_maze import KeyMazeEnv
from .simple_maze import SimpleMazeEnv
from .wrappers import MiniGridPixels, NegativeImage, minigrid_pixels

__all__ = ["CatcherEnv", "KeyMazeEnv", "MiniGridPixels", "NegativeImage", "SimpleMazeEnv", "minigrid_pixels"]

_ENTRY_POINTS = {
    "CRAR/SimpleMaze-v0": "crar_envs.simple_maze:SimpleMazeEnv",
    "CRAR/Catcher-v0": "crar_envs.catcher:CatcherEnv",
    "CRAR/KeyMaze-v0": "crar_envs.key_maze:KeyMazeEnv",
}

for _env_id, _entry_point in _ENTRY_POINTS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point=_entry_point)
