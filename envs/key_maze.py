"""
The distribution of labyrinths of the CRAR paper (François-Lavet et al., AAAI 2019, meta-learning
experiment and appendix "Details on the distribution of labyrinths").

An 8 x 8 grid with walls on its contour; at every reset a new maze is drawn from ``self.np_random``:
``n_walls`` inner walls on distinct cells of the 6 x 6 interior other than its top-left corner (1, 1), the agent on
that corner (the paper's appendix: "the agent starts in the top left corner") and ``n_keys`` keys on distinct other
free cells. The draw is
rejected and redone until every key is reachable from the agent's start. The agent moves one cell per
step (0 up, 1 down, 2 left, 3 right; moving into a wall leaves it in place). Entering a key's cell takes
the key (it disappears) and gives +1; every other step gives -0.1. The episode terminates when all keys
are taken and is truncated (``truncated=True``, ``terminated=False``) after ``max_episode_steps`` steps.

Observation: a ``uint8`` grey-level image of shape (1, 48, 48) (channel first), 6 x 6 pixels per cell:
walls 0 (black), free cells 255 (white), agent 128 (grey), keys 192 (light grey).
"""

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .grid import (
    AGENT,
    FREE,
    KEY,
    MAZE_PALETTE,
    WALL,
    border_walls,
    check_action,
    check_max_episode_steps,
    check_render_mode,
    free_cells,
    move,
    reachable,
    to_rgb,
    upscale,
)


class KeyMazeEnv(gym.Env[np.ndarray, np.int64]):
    """
    Collect the keys of a random labyrinth, seen as a 48 x 48 image.

    ``info`` (from ``reset`` and ``step``) holds the true state:
    ``{"agent_pos": (row, col), "keys_left": int, "keys": [(row, col), ...]}`` (the keys still present).
    The current maze is ``self.walls`` (boolean (8, 8) array, ``True`` on walls).

    :param n_walls: number of inner walls, in [0, 36 - n_keys - 1] (never on the start cell (1, 1))
    :param n_keys: number of keys, in [1, 35]
    :param max_episode_steps: the episode is truncated after this many steps (``None``: never)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param max_draws: a maze is redrawn at most this many times at reset before giving up
    """

    action_space: spaces.Discrete  # typed as what it is, so that ``.n`` type-checks

    # gymnasium.Env declares metadata as a plain class attribute (dict[str, Any]): ClassVar here would clash with it in mypy
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    GRID_SIZE = 8
    CELL_PX = 6
    N_INTERIOR = (GRID_SIZE - 2) ** 2
    #: The agent's start: the top-left cell of the interior, never a wall.
    START = (1, 1)
    KEY_REWARD = 1.0
    STEP_REWARD = -0.1

    def __init__(
        self,
        n_walls: int = 16,
        n_keys: int = 3,
        max_episode_steps: int | None = 50,
        render_mode: str | None = None,
        max_draws: int = 100_000,
    ) -> None:
        for name, value in (("n_keys", n_keys), ("n_walls", n_walls), ("max_draws", max_draws)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        if not 1 <= n_keys <= self.N_INTERIOR - 1:
            raise ValueError(f"n_keys must be in [1, {self.N_INTERIOR - 1}], got {n_keys}")
        max_walls = self.N_INTERIOR - n_keys - 1
        if not 0 <= n_walls <= max_walls:
            raise ValueError(f"n_walls must be in [0, {max_walls}] (36 - n_keys - 1), got {n_walls}")
        if max_draws < 1:
            raise ValueError(f"max_draws must be >= 1, got {max_draws}")
        check_max_episode_steps(max_episode_steps)
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.n_walls = int(n_walls)
        self.n_keys = int(n_keys)
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.max_draws = int(max_draws)

        side = self.GRID_SIZE * self.CELL_PX
        self.observation_space = spaces.Box(low=0, high=255, shape=(1, side, side), dtype=np.uint8)
        self.action_space = spaces.Discrete(4)

        # A valid (wall-free) maze until the first reset.
        self.walls = border_walls(self.GRID_SIZE)
        self.start_pos = self.START
        self.agent_pos = self.start_pos
        self.keys: list[tuple[int, int]] = free_cells(self.walls)[1 : 1 + self.n_keys]
        self._elapsed_steps = 0

    def _draw_maze(self) -> tuple[np.ndarray, tuple[int, int], list[tuple[int, int]]]:
        interior = self.GRID_SIZE - 2
        for _ in range(self.max_draws):
            walls = border_walls(self.GRID_SIZE)
            # interior cells 1 .. 35 in row-major order: every cell but the start (1, 1), which stays free
            for index in 1 + self.np_random.choice(self.N_INTERIOR - 1, size=self.n_walls, replace=False):
                walls[1 + int(index) // interior, 1 + int(index) % interior] = True
            start = self.START
            others = [cell for cell in free_cells(walls) if cell != start]
            keys = [others[int(i)] for i in self.np_random.choice(len(others), size=self.n_keys, replace=False)]
            seen = reachable(walls, start)
            if all(seen[key] for key in keys):
                return walls, start, keys
        raise RuntimeError(
            f"No maze with all {self.n_keys} keys reachable in {self.max_draws} draws; lower n_walls ({self.n_walls})"
        )

    def _check_cell(self, walls: np.ndarray, cell: Sequence[int], name: str) -> tuple[int, int]:
        if len(cell) != 2:
            raise ValueError(f"{name} must be (row, col), got {cell!r}")
        row, col = int(cell[0]), int(cell[1])
        if not (0 <= row < self.GRID_SIZE and 0 <= col < self.GRID_SIZE) or walls[row, col]:
            raise ValueError(f"{name} {(row, col)} is not a free cell of the maze")
        return row, col

    def observation_of(self, state: Sequence[int]) -> np.ndarray:
        """
        The observation of the agent on a given cell of the current maze, with the keys still present.

        :param state: (row, col) of a free cell
        :return: ``uint8`` image of shape (1, 48, 48)
        """
        row, col = self._check_cell(self.walls, state, "state")
        cells = np.where(self.walls, WALL, FREE).astype(np.uint8)
        for key in self.keys:
            cells[key] = KEY
        cells[row, col] = AGENT
        return upscale(cells, self.CELL_PX)

    def enumerate_states(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Every state of the current maze with the keys still present: the agent on every free cell that is
        reachable from its current position and holds no key (entering a key's cell takes the key), in
        row-major order.

        :return: observations, ``uint8`` array of shape (N, 1, 48, 48), and true states, ``int64`` array
            of shape (N, 2) of (row, col)
        """
        seen = reachable(self.walls, self.agent_pos)
        cells = [cell for cell in free_cells(self.walls) if seen[cell] and cell not in self.keys]
        states = np.array(cells, dtype=np.int64).reshape(-1, 2)
        observations = np.stack([self.observation_of(cell) for cell in cells])
        return observations, states

    def set_state(
        self,
        agent_pos: Sequence[int],
        keys: Sequence[Sequence[int]] | None = None,
        walls: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Set the agent's position and, optionally, the keys and the maze (the step counter is left unchanged).

        :param agent_pos: (row, col) of a free cell holding no key
        :param keys: (row, col) of the keys still present, on distinct free cells (``None``: unchanged)
        :param walls: boolean (8, 8) array, ``True`` on walls, with walls on the whole contour (``None``: unchanged)
        :return: the observation and the ``info`` dict of the new state
        """
        new_walls = self.walls if walls is None else np.asarray(walls, dtype=bool).copy()
        if new_walls.shape != (self.GRID_SIZE, self.GRID_SIZE) or not np.array_equal(
            new_walls & border_walls(self.GRID_SIZE), border_walls(self.GRID_SIZE)
        ):
            raise ValueError(f"walls must be a ({self.GRID_SIZE}, {self.GRID_SIZE}) boolean array walled on its contour")
        new_keys = self.keys if keys is None else [self._check_cell(new_walls, key, "key") for key in keys]
        if len(set(new_keys)) != len(new_keys):
            raise ValueError(f"keys must be on distinct cells, got {new_keys}")
        pos = self._check_cell(new_walls, agent_pos, "agent_pos")
        if pos in new_keys:
            raise ValueError(f"agent_pos {pos} holds a key")
        self.walls, self.keys, self.agent_pos = new_walls, list(new_keys), pos
        return self._get_obs(), self._get_info()

    def _get_obs(self) -> np.ndarray:
        return self.observation_of(self.agent_pos)

    def _get_info(self) -> dict[str, Any]:
        return {"agent_pos": self.agent_pos, "keys_left": len(self.keys), "keys": list(self.keys)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Draw a new maze whose keys are all reachable and put the agent on its top-left corner (1, 1).

        :param seed: seed of ``self.np_random``
        :param options: unused
        :return: the first observation and ``info``
        """
        super().reset(seed=seed)
        self.walls, self.start_pos, self.keys = self._draw_maze()
        self.agent_pos = self.start_pos
        self._elapsed_steps = 0
        return self._get_obs(), self._get_info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Move the agent one cell; take the key on the new cell if any.

        :param action: 0 up, 1 down, 2 left, 3 right
        :return: observation, reward (+1 on taking a key, else -0.1), terminated (all keys taken),
            truncated (the step cap is reached and the episode did not terminate), ``info``
        """
        self.agent_pos = move(self.walls, self.agent_pos, check_action(action, 4))
        reward = self.STEP_REWARD
        if self.agent_pos in self.keys:
            self.keys.remove(self.agent_pos)
            reward = self.KEY_REWARD
        self._elapsed_steps += 1
        terminated = not self.keys
        truncated = not terminated and self.max_episode_steps is not None and self._elapsed_steps >= self.max_episode_steps
        return self._get_obs(), reward, terminated, truncated, self._get_info()

    def render(self) -> np.ndarray | None:
        """
        :return: the current state as an RGB frame of shape (48, 48, 3) (walls black, free cells white,
            agent blue, keys gold) when ``render_mode == "rgb_array"``, else ``None``
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; create the env with render_mode='rgb_array'")
            return None
        return to_rgb(self._get_obs(), MAZE_PALETTE)
