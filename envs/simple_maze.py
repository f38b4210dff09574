"""
The simple maze of the CRAR paper (François-Lavet et al., AAAI 2019, section "Labyrinth").

An 8 x 8 grid with walls on its contour and an inner wall on column 4, open at row 4: a left room
(columns 1-3), a doorway (cell (4, 4)) and a right room (columns 5-6), 31 free cells in all.
The agent moves one cell per step in the four cardinal directions (0 up, 1 down, 2 left, 3 right);
moving into a wall leaves it in place. There is no reward (always 0) and no terminal state; an
episode is truncated after ``max_episode_steps`` steps.

Observation: a ``uint8`` grey-level image of shape (1, 48, 48) (channel first), 6 x 6 pixels per cell:
walls 0 (black), free cells 255 (white), agent 128 (grey).
"""

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .grid import (
    AGENT,
    FREE,
    MAZE_PALETTE,
    WALL,
    border_walls,
    check_action,
    check_max_episode_steps,
    check_render_mode,
    free_cells,
    move,
    to_rgb,
    upscale,
)


class SimpleMazeEnv(gym.Env[np.ndarray, np.int64]):
    """
    Two rooms joined by a doorway, seen as a 48 x 48 image.

    ``info`` (from ``reset`` and ``step``) holds the true state: ``{"agent_pos": (row, col)}``.

    :param max_episode_steps: the episode is truncated after this many steps (``None``: never)
    :param start: ``"doorway"`` starts every episode at the doorway cell (4, 4), as the paper's data;
        ``"random"`` starts at a free cell drawn uniformly
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    action_space: spaces.Discrete  # typed as what it is, so that ``.n`` type-checks

    # gymnasium.Env declares metadata as a plain class attribute (dict[str, Any]): ClassVar here would clash with it in mypy
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    GRID_SIZE = 8
    CELL_PX = 6
    WALL_COL = 4
    DOORWAY = (4, 4)
    STARTS = ("doorway", "random")

    def __init__(self, max_episode_steps: int | None = 500, start: str = "doorway", render_mode: str | None = None) -> None:
        check_max_episode_steps(max_episode_steps)
        if start not in self.STARTS:
            raise ValueError(f"start must be one of {list(self.STARTS)}, got {start!r}")
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.max_episode_steps = max_episode_steps
        self.start = start
        self.render_mode = render_mode

        walls = border_walls(self.GRID_SIZE)
        walls[1:-1, self.WALL_COL] = True
        walls[self.DOORWAY] = False
        self.walls = walls
        self.free_cells = free_cells(walls)
        self._background = np.where(walls, WALL, FREE).astype(np.uint8)

        side = self.GRID_SIZE * self.CELL_PX
        self.observation_space = spaces.Box(low=0, high=255, shape=(1, side, side), dtype=np.uint8)
        self.action_space = spaces.Discrete(4)

        self.agent_pos: tuple[int, int] = self.DOORWAY
        self._elapsed_steps = 0

    def region(self, row: int, col: int) -> str:
        """
        Which part of the maze a cell belongs to (for colouring plots).

        :param row: cell row
        :param col: cell column
        :return: ``"left"`` (columns < 4), ``"doorway"`` (cell (4, 4)) or ``"right"`` (columns > 4)
        """
        if col < self.WALL_COL:
            return "left"
        if col > self.WALL_COL:
            return "right"
        return "doorway"

    def _check_free(self, state: Sequence[int]) -> tuple[int, int]:
        if len(state) != 2:
            raise ValueError(f"a state is (row, col), got {state!r}")
        row, col = int(state[0]), int(state[1])
        if not (0 <= row < self.GRID_SIZE and 0 <= col < self.GRID_SIZE) or self.walls[row, col]:
            raise ValueError(f"state {(row, col)} is not a free cell of the maze")
        return row, col

    def observation_of(self, state: Sequence[int]) -> np.ndarray:
        """
        The observation of the agent standing on a given cell.

        :param state: (row, col) of a free cell
        :return: ``uint8`` image of shape (1, 48, 48)
        """
        row, col = self._check_free(state)
        cells = self._background.copy()
        cells[row, col] = AGENT
        return upscale(cells, self.CELL_PX)

    def enumerate_states(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Every reachable state (every free cell), in row-major order.

        :return: observations, ``uint8`` array of shape (31, 1, 48, 48), and true states,
            ``int64`` array of shape (31, 2) of (row, col)
        """
        states = np.array(self.free_cells, dtype=np.int64)
        observations = np.stack([self.observation_of(state) for state in self.free_cells])
        return observations, states

    def set_state(self, agent_pos: Sequence[int]) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Put the agent on a given cell (the step counter is left unchanged).

        :param agent_pos: (row, col) of a free cell
        :return: the observation and the ``info`` dict of the new state
        """
        self.agent_pos = self._check_free(agent_pos)
        return self._get_obs(), self._get_info()

    def _get_obs(self) -> np.ndarray:
        return self.observation_of(self.agent_pos)

    def _get_info(self) -> dict[str, Any]:
        return {"agent_pos": self.agent_pos}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Start an episode at the doorway or at a uniformly drawn free cell (see ``start``).

        :param seed: seed of ``self.np_random``
        :param options: unused
        :return: the first observation and ``info``
        """
        super().reset(seed=seed)
        if self.start == "doorway":
            self.agent_pos = self.DOORWAY
        else:
            self.agent_pos = self.free_cells[int(self.np_random.integers(len(self.free_cells)))]
        self._elapsed_steps = 0
        return self._get_obs(), self._get_info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Move the agent one cell (a wall blocks the move).

        :param action: 0 up, 1 down, 2 left, 3 right
        :return: observation, reward (always 0), terminated (always ``False``), truncated, ``info``
        """
        self.agent_pos = move(self.walls, self.agent_pos, check_action(action, 4))
        self._elapsed_steps += 1
        truncated = self.max_episode_steps is not None and self._elapsed_steps >= self.max_episode_steps
        return self._get_obs(), 0.0, False, truncated, self._get_info()

    def render(self) -> np.ndarray | None:
        """
        :return: the current state as an RGB frame of shape (48, 48, 3) (walls black, free cells white,
            agent blue) when ``render_mode == "rgb_array"``, else ``None``
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; create the env with render_mode='rgb_array'")
            return None
        return to_rgb(self._get_obs(), MAZE_PALETTE)
