"""
Shared helpers for the grid worlds of ``crar_envs``: cell-to-pixel drawing, RGB rendering,
moves on a wall grid and breadth-first reachability.

Grey-level convention of the two mazes (one channel, ``uint8``):

- ``WALL = 0`` (black, as in the paper),
- ``FREE = 255`` (white),
- ``AGENT = 128`` (mid grey),
- ``KEY = 192`` (light grey, key maze only).
"""

from collections import deque
from collections.abc import Mapping

import numpy as np

WALL = 0
FREE = 255
AGENT = 128
KEY = 192

#: Row/column displacement of the four moves: 0 up, 1 down, 2 left, 3 right.
MOVES: tuple[tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))

#: RGB colours used by ``render()`` for the maze grey levels (other levels stay grey).
MAZE_PALETTE: dict[int, tuple[int, int, int]] = {
    WALL: (0, 0, 0),
    FREE: (255, 255, 255),
    AGENT: (30, 90, 220),
    KEY: (235, 175, 0),
}


def upscale(cells: np.ndarray, cell_px: int) -> np.ndarray:
    """
    Draw a grid of grey levels as a channel-first image, each cell a ``cell_px`` x ``cell_px`` block.

    :param cells: grey level of every cell, ``uint8`` array of shape (rows, cols)
    :param cell_px: side of a cell in pixels
    :return: ``uint8`` image of shape (1, rows * cell_px, cols * cell_px)
    """
    image = np.repeat(np.repeat(np.asarray(cells, dtype=np.uint8), cell_px, axis=0), cell_px, axis=1)
    return image[np.newaxis]


def to_rgb(image: np.ndarray, palette: Mapping[int, tuple[int, int, int]]) -> np.ndarray:
    """
    Colour a grey-level image for display.

    :param image: ``uint8`` image of shape (1, H, W) or (H, W)
    :param palette: RGB colour of some grey levels; the other levels are rendered as grey
    :return: ``uint8`` RGB frame of shape (H, W, 3)
    """
    lut = np.repeat(np.arange(256, dtype=np.uint8)[:, np.newaxis], 3, axis=1)
    for level, colour in palette.items():
        lut[level] = colour
    grey = np.asarray(image, dtype=np.uint8)
    if grey.ndim == 3:
        grey = grey[0]
    return lut[grey]


def border_walls(size: int) -> np.ndarray:
    """
    A square wall grid whose only walls are on its contour.

    :param size: number of cells per side
    :return: boolean array of shape (size, size), ``True`` on walls
    """
    walls = np.zeros((size, size), dtype=bool)
    walls[0, :] = walls[-1, :] = True
    walls[:, 0] = walls[:, -1] = True
    return walls


def move(walls: np.ndarray, pos: tuple[int, int], action: int) -> tuple[int, int]:
    """
    One move on a wall grid; moving into a wall (or off the grid) leaves the position unchanged.

    :param walls: boolean array, ``True`` on walls
    :param pos: current (row, col)
    :param action: 0 up, 1 down, 2 left, 3 right
    :return: the new (row, col)
    """
    d_row, d_col = MOVES[action]
    row, col = pos[0] + d_row, pos[1] + d_col
    if 0 <= row < walls.shape[0] and 0 <= col < walls.shape[1] and not walls[row, col]:
        return row, col
    return pos


def reachable(walls: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """
    Cells reachable from ``start`` with the four moves (breadth-first search).

    :param walls: boolean array, ``True`` on walls
    :param start: (row, col) of a free cell
    :return: boolean array of the shape of ``walls``, ``True`` on the reachable cells (``start`` included)
    """
    seen = np.zeros(walls.shape, dtype=bool)
    seen[start] = True
    queue = deque([start])
    while queue:
        pos = queue.popleft()
        for action in range(len(MOVES)):
            nxt = move(walls, pos, action)
            if not seen[nxt]:
                seen[nxt] = True
                queue.append(nxt)
    return seen


def free_cells(walls: np.ndarray) -> list[tuple[int, int]]:
    """
    The free cells of a wall grid, in row-major order.

    :param walls: boolean array, ``True`` on walls
    :return: list of (row, col)
    """
    return [(int(row), int(col)) for row, col in zip(*np.nonzero(~walls), strict=True)]


def check_max_episode_steps(max_episode_steps: int | None) -> None:
    """
    Validate an episode cap.

    :param max_episode_steps: ``None`` or a positive integer
    :raises ValueError: when the value is neither
    """
    if max_episode_steps is None:
        return
    if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")


def check_render_mode(render_mode: str | None, render_modes: list[str]) -> None:
    """
    Validate a ``render_mode`` constructor argument.

    :param render_mode: the requested mode
    :param render_modes: the supported modes
    :raises ValueError: when the mode is not ``None`` and not supported
    """
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be None or one of {render_modes}, got {render_mode!r}")


def check_action(action: object, n_actions: int) -> int:
    """
    Convert an action (Python or NumPy integer, or size-1 array) to ``int`` and check its range.

    :param action: the action
    :param n_actions: size of the discrete action space
    :return: the action as an ``int``
    :raises ValueError: when the action is not in ``[0, n_actions - 1]``
    """
    value = np.asarray(action)
    if value.size != 1 or not np.issubdtype(value.dtype, np.integer):
        raise ValueError(f"action must be an integer in [0, {n_actions - 1}], got {action!r}")
    index = int(value.item())
    if not 0 <= index < n_actions:
        raise ValueError(f"action must be an integer in [0, {n_actions - 1}], got {action!r}")
    return index
