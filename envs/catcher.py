"""
The catcher of the CRAR paper (François-Lavet et al., AAAI 2019, appendix "Details on the catcher environment").

A 10 x 10 field of cells. At reset the ball is on row 0, in column 0 or 9 (uniformly), and the
paddle is on the bottom row (row 9) in a uniformly drawn column 0-9. Actions: 0 left, 1 right; the
paddle moves one cell (clipped at the edges). At each step the paddle moves first, then the ball
falls one row. When the ball reaches the bottom row (after exactly 9 steps) the episode terminates
with reward +1 if ``|paddle_col - ball_col| <= 1`` (the ball is caught, the paddle being 3 cells wide)
and -1 otherwise; every other step gives 0.

Observation: a ``uint8`` grey-level image of shape (1, 36, 36) (channel first): the field is drawn in
a 12 x 12 frame of 3 x 3-pixel cells (a 1-cell border of background around the 10 x 10 field).
Background (and border) 0 (black), ball 255 (white), paddle 128 (grey), drawn 3 cells wide centred on
``paddle_col`` and clipped to the field. On the last step the ball lies on the paddle's row and is drawn
over the paddle.
"""

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .grid import check_action, check_render_mode, to_rgb, upscale

BACKGROUND = 0
BALL = 255
PADDLE = 128

CATCHER_PALETTE: dict[int, tuple[int, int, int]] = {
    BACKGROUND: (0, 0, 0),
    BALL: (235, 60, 60),
    PADDLE: (60, 160, 255),
}


class CatcherEnv(gym.Env[np.ndarray, np.int64]):
    """
    Catch a falling ball with a paddle, seen as a 36 x 36 image.

    ``info`` (from ``reset`` and ``step``) holds the true state:
    ``{"ball_row": int, "ball_col": int, "paddle_col": int}``.

    :param render_mode: ``None`` or ``"rgb_array"``
    """

    action_space: spaces.Discrete  # typed as what it is, so that ``.n`` type-checks

    # gymnasium.Env declares metadata as a plain class attribute (dict[str, Any]): ClassVar here would clash with it in mypy
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    FIELD_SIZE = 10
    CELL_PX = 3
    BALL_COLS = (0, 9)
    PADDLE_HALF_WIDTH = 1

    def __init__(self, render_mode: str | None = None) -> None:
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        side = (self.FIELD_SIZE + 2) * self.CELL_PX
        self.observation_space = spaces.Box(low=0, high=255, shape=(1, side, side), dtype=np.uint8)
        self.action_space = spaces.Discrete(2)
        self.ball_row = 0
        self.ball_col = self.BALL_COLS[0]
        self.paddle_col = self.FIELD_SIZE // 2

    @property
    def bottom_row(self) -> int:
        """The row of the paddle; the episode ends when the ball reaches it."""
        return self.FIELD_SIZE - 1

    def _check_state(self, state: Sequence[int]) -> tuple[int, int, int]:
        if len(state) != 3:
            raise ValueError(f"a state is (ball_row, ball_col, paddle_col), got {state!r}")
        ball_row, ball_col, paddle_col = (int(value) for value in state)
        for name, value in (("ball_row", ball_row), ("ball_col", ball_col), ("paddle_col", paddle_col)):
            if not 0 <= value < self.FIELD_SIZE:
                raise ValueError(f"{name} must be in [0, {self.FIELD_SIZE - 1}], got {value}")
        return ball_row, ball_col, paddle_col

    def observation_of(self, state: Sequence[int]) -> np.ndarray:
        """
        The observation of a given true state.

        :param state: (ball_row, ball_col, paddle_col), each in [0, 9]
        :return: ``uint8`` image of shape (1, 36, 36)
        """
        ball_row, ball_col, paddle_col = self._check_state(state)
        cells = np.full((self.FIELD_SIZE + 2, self.FIELD_SIZE + 2), BACKGROUND, dtype=np.uint8)
        left = max(paddle_col - self.PADDLE_HALF_WIDTH, 0)
        right = min(paddle_col + self.PADDLE_HALF_WIDTH, self.FIELD_SIZE - 1)
        # Field cell (row, col) is frame cell (row + 1, col + 1).
        cells[self.bottom_row + 1, left + 1 : right + 2] = PADDLE
        cells[ball_row + 1, ball_col + 1] = BALL
        return upscale(cells, self.CELL_PX)

    def enumerate_states(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Every reachable state: ball row 0-9, ball column 0 or 9, paddle column 0-9 (200 states).

        :return: observations, ``uint8`` array of shape (200, 1, 36, 36), and true states,
            ``int64`` array of shape (200, 3) of (ball_row, ball_col, paddle_col)
        """
        states = np.array(
            [
                (ball_row, ball_col, paddle_col)
                for ball_row in range(self.FIELD_SIZE)
                for ball_col in self.BALL_COLS
                for paddle_col in range(self.FIELD_SIZE)
            ],
            dtype=np.int64,
        )
        observations = np.stack([self.observation_of(state) for state in states])
        return observations, states

    def set_state(self, ball_row: int, ball_col: int, paddle_col: int) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Put the ball and the paddle at given positions.

        :param ball_row: ball row in [0, 9] (9: the episode is over)
        :param ball_col: ball column in [0, 9]
        :param paddle_col: paddle column in [0, 9]
        :return: the observation and the ``info`` dict of the new state
        """
        self.ball_row, self.ball_col, self.paddle_col = self._check_state((ball_row, ball_col, paddle_col))
        return self._get_obs(), self._get_info()

    def _get_obs(self) -> np.ndarray:
        return self.observation_of((self.ball_row, self.ball_col, self.paddle_col))

    def _get_info(self) -> dict[str, Any]:
        return {"ball_row": self.ball_row, "ball_col": self.ball_col, "paddle_col": self.paddle_col}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Ball on row 0 in column 0 or 9, paddle in a uniform column.

        :param seed: seed of ``self.np_random``
        :param options: unused
        :return: the first observation and ``info``
        """
        super().reset(seed=seed)
        self.ball_row = 0
        self.ball_col = self.BALL_COLS[int(self.np_random.integers(len(self.BALL_COLS)))]
        self.paddle_col = int(self.np_random.integers(self.FIELD_SIZE))
        return self._get_obs(), self._get_info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Move the paddle, then let the ball fall one row; score the catch when it reaches the bottom.

        :param action: 0 left, 1 right
        :return: observation, reward (+1 caught, -1 missed, 0 before the bottom), terminated,
            truncated (always ``False``), ``info``
        :raises RuntimeError: when the ball is already at the bottom (call ``reset``)
        """
        direction = 2 * check_action(action, 2) - 1
        if self.ball_row >= self.bottom_row:
            raise RuntimeError("The ball is already at the bottom: the episode is over, call reset()")
        self.paddle_col = int(np.clip(self.paddle_col + direction, 0, self.FIELD_SIZE - 1))
        self.ball_row += 1
        terminated = self.ball_row == self.bottom_row
        reward = 0.0
        if terminated:
            reward = 1.0 if abs(self.paddle_col - self.ball_col) <= self.PADDLE_HALF_WIDTH else -1.0
        return self._get_obs(), reward, terminated, False, self._get_info()

    def render(self) -> np.ndarray | None:
        """
        :return: the current state as an RGB frame of shape (36, 36, 3) (background black, ball red,
            paddle blue) when ``render_mode == "rgb_array"``, else ``None``
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; create the env with render_mode='rgb_array'")
            return None
        return to_rgb(self._get_obs(), CATCHER_PALETTE)
