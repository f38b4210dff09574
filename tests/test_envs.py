import warnings
from collections import deque
from collections.abc import Callable

import crar_envs
import gymnasium as gym
import numpy as np
import pytest
from crar_envs import CatcherEnv, KeyMazeEnv, SimpleMazeEnv
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

ENV_IDS = ["CRAR/SimpleMaze-v0", "CRAR/Catcher-v0", "CRAR/KeyMaze-v0"]
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3


def bfs(walls: np.ndarray, start: tuple[int, int]) -> set[tuple[int, int]]:
    """Independent reachability check (four moves, walls block)."""
    seen = {start}
    queue = deque([start])
    while queue:
        row, col = queue.popleft()
        for d_row, d_col in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nxt = (row + d_row, col + d_col)
            if 0 <= nxt[0] < walls.shape[0] and 0 <= nxt[1] < walls.shape[1] and not walls[nxt] and nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return seen


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_env_checkers_no_warning(env_id: str, render_mode: str | None) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, render_mode=render_mode)
        gym_check_env(env.unwrapped)
        sb3_check_env(env)
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_and_spaces(env_id: str) -> None:
    env = gym.make(env_id)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    assert space.dtype == np.uint8 and space.shape[0] == 1
    assert is_image_space(space) and is_image_space_channels_first(space)
    assert isinstance(env.action_space, gym.spaces.Discrete)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.uint8 and obs.shape == space.shape
    # Episode caps are handled inside the environments, not by a TimeLimit wrapper.
    assert env.spec is not None and env.spec.max_episode_steps is None


def test_reimport_registers_once() -> None:
    import importlib

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(crar_envs)
    assert all(env_id in gym.registry for env_id in ENV_IDS)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_reproducibility(env_id: str) -> None:
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    assert isinstance(env_a.action_space, gym.spaces.Discrete)
    actions = np.random.default_rng(0).integers(int(env_a.action_space.n), size=60)
    for seed in (1, 2):
        obs_a, info_a = env_a.reset(seed=seed)
        obs_b, info_b = env_b.reset(seed=seed)
        assert np.array_equal(obs_a, obs_b) and info_a == info_b
        for action in actions:
            obs_a, rew_a, term_a, trunc_a, info_a = env_a.step(action)
            obs_b, rew_b, term_b, trunc_b, info_b = env_b.step(action)
            assert np.array_equal(obs_a, obs_b)
            assert (rew_a, term_a, trunc_a, info_a) == (rew_b, term_b, trunc_b, info_b)
            if term_a or trunc_a:
                obs_a, info_a = env_a.reset()
                obs_b, info_b = env_b.reset()
                assert np.array_equal(obs_a, obs_b) and info_a == info_b


def test_key_maze_different_seeds_differ() -> None:
    env = KeyMazeEnv()
    mazes = set()
    for seed in range(10):
        env.reset(seed=seed)
        mazes.add((env.walls.tobytes(), tuple(env.keys)))
    assert len(mazes) == 10


@pytest.mark.parametrize("env_cls", [SimpleMazeEnv, CatcherEnv, KeyMazeEnv])
def test_render(env_cls: Callable[..., gym.Env]) -> None:
    env = env_cls(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8 and frame.shape == (*obs.shape[1:], 3)
    # Cells of equal grey level get equal colours, and distinct levels distinct colours.
    colours = {level: {tuple(c) for c in frame[obs[0] == level]} for level in np.unique(obs[0])}
    assert all(len(c) == 1 for c in colours.values())
    assert len({next(iter(c)) for c in colours.values()}) == len(colours)


def test_render_without_mode_returns_none() -> None:
    env = SimpleMazeEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


# ---------------------------------------------------------------- simple maze


def test_simple_maze_layout() -> None:
    env = SimpleMazeEnv()
    # 36 interior cells minus 5 inner-wall cells (column 4, rows 1-6, except the doorway at row 4).
    assert len(env.free_cells) == 31
    assert not env.walls[4, 4]
    assert all(env.walls[row, 4] for row in (1, 2, 3, 5, 6))
    regions = [env.region(row, col) for row, col in env.free_cells]
    assert regions.count("left") == 18 and regions.count("right") == 12 and regions.count("doorway") == 1
    obs, info = env.reset(seed=0)
    assert info == {"agent_pos": (4, 4)}
    # Pixel convention: walls 0, free 255, agent 128; 6 px per cell.
    image = obs[0]
    assert np.all(image[0:6, :] == 0)
    assert np.all(image[24:30, 24:30] == 128)
    assert np.all(image[6:12, 6:12] == 255)
    assert np.all(image[6:12, 24:30] == 0)
    assert set(np.unique(image)) == {0, 128, 255}


def test_simple_maze_walls_block_and_doorway() -> None:
    env = SimpleMazeEnv()
    env.reset(seed=0)
    # Next to the inner wall, moving into it leaves the agent in place.
    env.set_state((2, 3))
    _obs, reward, terminated, truncated, info = env.step(RIGHT)
    assert info["agent_pos"] == (2, 3) and reward == 0.0 and not terminated and not truncated
    env.set_state((2, 5))
    assert env.step(LEFT)[4]["agent_pos"] == (2, 5)
    # Border walls block too.
    env.set_state((1, 1))
    assert env.step(UP)[4]["agent_pos"] == (1, 1)
    assert env.step(LEFT)[4]["agent_pos"] == (1, 1)
    # Through the doorway, left room -> doorway -> right room, and back.
    env.set_state((4, 3))
    assert env.step(RIGHT)[4]["agent_pos"] == (4, 4)
    assert env.step(RIGHT)[4]["agent_pos"] == (4, 5)
    assert env.step(LEFT)[4]["agent_pos"] == (4, 4)
    # The doorway is walled above and below.
    assert env.step(UP)[4]["agent_pos"] == (4, 4)
    assert env.step(DOWN)[4]["agent_pos"] == (4, 4)
    assert env.step(LEFT)[4]["agent_pos"] == (4, 3)


def test_simple_maze_truncation_and_start() -> None:
    env = SimpleMazeEnv(max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(UP)[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    env = SimpleMazeEnv(max_episode_steps=None, start="random")
    starts = {env.reset(seed=seed)[1]["agent_pos"] for seed in range(50)}
    assert len(starts) > 10 and starts <= set(env.free_cells)
    for _ in range(1000):
        assert not env.step(int(env.np_random.integers(4)))[3]


def test_simple_maze_enumerate_states() -> None:
    env = SimpleMazeEnv()
    observations, states = env.enumerate_states()
    assert observations.shape == (31, 1, 48, 48) and observations.dtype == np.uint8
    assert states.shape == (31, 2) and np.issubdtype(states.dtype, np.integer)
    assert len({tuple(state) for state in states}) == 31
    env.reset(seed=0)
    for obs, state in zip(observations, states, strict=True):
        assert np.array_equal(env.set_state(tuple(state))[0], obs)
        assert np.array_equal(env.observation_of(state), obs)
    # Every enumerated observation is reached by a random walk from the doorway.
    env.reset(seed=0)
    visited = {env.agent_pos}
    for _ in range(3000):
        visited.add(env.step(int(env.np_random.integers(4)))[4]["agent_pos"])
    assert visited == {tuple(int(v) for v in state) for state in states}


# ---------------------------------------------------------------- catcher


# (ball_col, final paddle offset, action): the paddle moves before the ball lands, then the catch is scored.
# set_state accepts any ball column, so column 4 exercises the full offset range -2..2 away from the edges.
CATCH_CASES = [
    (ball_col, offset, action)
    for ball_col in (0, 4, 9)
    for offset in (-2, -1, 0, 1, 2)
    for action in (0, 1)
    if 0 <= ball_col + offset <= 9 and 0 <= ball_col + offset - (2 * action - 1) <= 9
]


@pytest.mark.parametrize(("ball_col", "offset", "action"), CATCH_CASES)
def test_catcher_reward_at_bottom(ball_col: int, offset: int, action: int) -> None:
    env = CatcherEnv()
    env.reset(seed=0)
    final_paddle = ball_col + offset
    env.set_state(ball_row=8, ball_col=ball_col, paddle_col=final_paddle - (2 * action - 1))
    _, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated
    assert info == {"ball_row": 9, "ball_col": ball_col, "paddle_col": final_paddle}
    assert reward == (1.0 if abs(offset) <= 1 else -1.0)


def test_catcher_paddle_clipped() -> None:
    env = CatcherEnv()
    env.reset(seed=0)
    env.set_state(ball_row=0, ball_col=9, paddle_col=0)
    assert env.step(0)[4]["paddle_col"] == 0
    env.set_state(ball_row=0, ball_col=0, paddle_col=9)
    assert env.step(1)[4]["paddle_col"] == 9


def test_catcher_episode_length() -> None:
    env = CatcherEnv()
    rng = np.random.default_rng(0)
    for seed in range(20):
        _, info = env.reset(seed=seed)
        assert info["ball_row"] == 0 and info["ball_col"] in (0, 9) and 0 <= info["paddle_col"] <= 9
        for step in range(1, 10):
            _, reward, terminated, truncated, info = env.step(int(rng.integers(2)))
            assert info["ball_row"] == step and not truncated
            assert terminated == (step == 9)
            assert reward in ((-1.0, 1.0) if step == 9 else (0.0,))
        with pytest.raises(RuntimeError):
            env.step(0)


def test_catcher_reset_distribution() -> None:
    env = CatcherEnv()
    infos = [env.reset(seed=seed)[1] for seed in range(200)]
    assert {info["ball_col"] for info in infos} == {0, 9}
    assert {info["paddle_col"] for info in infos} == set(range(10))


def test_catcher_pixels() -> None:
    env = CatcherEnv()
    obs, _ = env.set_state(ball_row=2, ball_col=9, paddle_col=0)
    image = obs[0]
    assert image.shape == (36, 36)
    # Ball: field cell (2, 9) is frame cell (3, 10), pixels [9:12, 30:33].
    assert np.all(image[9:12, 30:33] == 255) and (image == 255).sum() == 9
    # Paddle at column 0 is clipped to field columns 0-1 on row 9 (frame row 10, pixels 30:33).
    assert np.all(image[30:33, 3:9] == 128) and (image == 128).sum() == 18
    # The 1-cell border is background.
    assert np.all(image[:3] == 0) and np.all(image[-3:] == 0) and np.all(image[:, :3] == 0) and np.all(image[:, -3:] == 0)
    obs, _ = env.set_state(ball_row=0, ball_col=0, paddle_col=5)
    assert (obs[0] == 128).sum() == 27


def test_catcher_enumerate_states() -> None:
    env = CatcherEnv()
    observations, states = env.enumerate_states()
    assert observations.shape == (200, 1, 36, 36) and observations.dtype == np.uint8
    assert states.shape == (200, 3)
    assert len({obs.tobytes() for obs in observations}) == 200
    assert set(states[:, 1].tolist()) == {0, 9}
    for obs, state in zip(observations, states, strict=True):
        assert np.array_equal(env.set_state(*state)[0], obs)
    # The states visited by episodes are among the enumerated ones.
    known = {tuple(state) for state in states.tolist()}
    rng = np.random.default_rng(0)
    for seed in range(20):
        _, info = env.reset(seed=seed)
        terminated = False
        while not terminated:
            assert (info["ball_row"], info["ball_col"], info["paddle_col"]) in known
            _, _, terminated, _, info = env.step(int(rng.integers(2)))


# ---------------------------------------------------------------- key maze


def test_key_maze_always_reachable() -> None:
    env = KeyMazeEnv()
    for seed in range(300):
        obs, info = env.reset(seed=seed)
        walls = env.walls
        assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
        assert walls[1:-1, 1:-1].sum() == 16
        free = list(zip(*np.nonzero(~walls), strict=True))
        assert info["agent_pos"] == tuple(int(v) for v in free[0])
        assert info["keys_left"] == 3 and len(set(info["keys"])) == 3
        assert info["agent_pos"] not in info["keys"]
        assert set(info["keys"]) <= bfs(walls, info["agent_pos"])
        assert np.sum(obs[0] == 192) == 3 * 36 and np.sum(obs[0] == 128) == 36


def make_open_maze(keys: list[tuple[int, int]]) -> KeyMazeEnv:
    env = KeyMazeEnv(max_episode_steps=50)
    env.reset(seed=0)
    walls = np.zeros((8, 8), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    walls[2, 2] = True
    env.set_state((1, 1), keys=keys, walls=walls)
    return env


def test_key_maze_key_counting() -> None:
    env = make_open_maze([(1, 3), (3, 2), (6, 6)])
    _, reward, terminated, _, info = env.step(RIGHT)  # (1, 2)
    assert reward == pytest.approx(-0.1) and info["keys_left"] == 3 and not terminated
    _, reward, terminated, _, info = env.step(RIGHT)  # (1, 3): key
    assert reward == 1.0 and info["keys_left"] == 2 and info["keys"] == [(3, 2), (6, 6)] and not terminated
    _, reward, _, _, info = env.step(LEFT)  # back on (1, 2): the key is gone
    assert reward == pytest.approx(-0.1) and info["keys_left"] == 2
    _, reward, _, _, info = env.step(DOWN)  # (2, 2) is a wall
    assert info["agent_pos"] == (1, 2) and reward == pytest.approx(-0.1)
    env.step(LEFT)  # (1, 1)
    env.step(DOWN)  # (2, 1)
    env.step(DOWN)  # (3, 1)
    _, reward, terminated, _, info = env.step(RIGHT)  # (3, 2): key
    assert reward == 1.0 and info["keys_left"] == 1 and not terminated
    env.set_state((6, 5))
    obs, reward, terminated, truncated, info = env.step(RIGHT)
    assert reward == 1.0 and info["keys_left"] == 0 and info["keys"] == [] and terminated and not truncated
    assert not np.any(obs[0] == 192)


def test_key_maze_truncation() -> None:
    env = KeyMazeEnv(max_episode_steps=7)
    env.reset(seed=3)
    env.set_state(
        env.agent_pos, keys=[cell for cell in zip(*np.nonzero(~env.walls), strict=True) if cell != env.agent_pos][-1:]
    )
    pos = env.agent_pos
    # Bounce into the top border wall: no key can be taken.
    results = [env.step(UP) for _ in range(7)]
    assert all(info["agent_pos"] == pos for *_, info in results)
    assert [(terminated, truncated) for _, _, terminated, truncated, _ in results] == [(False, False)] * 6 + [(False, True)]
    assert sum(reward for _, reward, *_ in results) == pytest.approx(-0.7)
    # The default cap is 50 steps: the worst score is -5.
    env = KeyMazeEnv()
    env.reset(seed=0)
    total, steps, done = 0.0, 0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(int(env.np_random.integers(4)))
        total, steps, done = total + reward, steps + 1, terminated or truncated
    assert steps <= 50 and total >= -5.0 - 1e-9


def test_key_maze_enumerate_states() -> None:
    env = KeyMazeEnv()
    env.reset(seed=5)
    observations, states = env.enumerate_states()
    reach = bfs(env.walls, env.agent_pos)
    expected = sorted(cell for cell in reach if cell not in env.keys)
    assert observations.shape == (len(expected), 1, 48, 48) and states.shape == (len(expected), 2)
    assert [tuple(state) for state in states.tolist()] == [tuple(int(v) for v in cell) for cell in expected]
    keys = list(env.keys)
    for obs, state in zip(observations, states, strict=True):
        assert np.array_equal(env.set_state(tuple(state))[0], obs)
        assert np.sum(obs[0] == 192) == 36 * len(keys)
    assert env.keys == keys


def test_key_maze_transfer_negative_images_distinct() -> None:
    # The paper's transfer experiment feeds 255 - obs; the grey levels stay distinct under negation.
    env = KeyMazeEnv()
    obs, _ = env.reset(seed=0)
    levels = set(np.unique(obs).tolist())
    assert levels == {0, 128, 192, 255}
    assert len({255 - level for level in levels}) == 4


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("env_cls", "kwargs", "match"),
    [
        (SimpleMazeEnv, {"max_episode_steps": 0}, "max_episode_steps"),
        (SimpleMazeEnv, {"max_episode_steps": 2.5}, "max_episode_steps"),
        (SimpleMazeEnv, {"start": "corner"}, "start"),
        (SimpleMazeEnv, {"render_mode": "human"}, "render_mode"),
        (CatcherEnv, {"render_mode": "human"}, "render_mode"),
        (KeyMazeEnv, {"n_keys": 0}, "n_keys"),
        (KeyMazeEnv, {"n_keys": 36}, "n_keys"),
        (KeyMazeEnv, {"n_walls": -1}, "n_walls"),
        (KeyMazeEnv, {"n_walls": 33}, r"n_walls must be in \[0, 32\]"),
        (KeyMazeEnv, {"n_walls": 30, "n_keys": 6}, r"\[0, 29\]"),
        (KeyMazeEnv, {"max_episode_steps": -3}, "max_episode_steps"),
        (KeyMazeEnv, {"render_mode": "human"}, "render_mode"),
    ],
)
def test_invalid_kwargs(env_cls: Callable[..., gym.Env], kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        env_cls(**kwargs)


def test_invalid_states_and_actions() -> None:
    maze = SimpleMazeEnv()
    maze.reset(seed=0)
    with pytest.raises(ValueError):
        maze.set_state((2, 4))  # inner wall
    with pytest.raises(ValueError):
        maze.step(4)
    catcher = CatcherEnv()
    with pytest.raises(ValueError, match="paddle_col"):
        catcher.set_state(0, 0, 10)
    key_maze = KeyMazeEnv()
    key_maze.reset(seed=0)
    with pytest.raises(ValueError, match="holds a key"):
        key_maze.set_state(key_maze.keys[0])


def test_key_maze_extreme_kwargs() -> None:
    env = KeyMazeEnv(n_walls=0, n_keys=35)
    _, info = env.reset(seed=0)
    assert info["keys_left"] == 35 and info["agent_pos"] == (1, 1)
    env = KeyMazeEnv(n_walls=20, n_keys=1)
    for seed in range(20):
        _, info = env.reset(seed=seed)
        assert info["keys"][0] in bfs(env.walls, info["agent_pos"])


def test_sb3_keeps_channel_first_images() -> None:
    from stable_baselines3 import DQN
    from stable_baselines3.common.vec_env import VecTransposeImage

    model = DQN("CnnPolicy", gym.make("CRAR/Catcher-v0"), buffer_size=100, learning_starts=10, device="cpu")
    assert not isinstance(model.get_env(), VecTransposeImage)
    model.learn(20)


# ---------------------------------------------------------------- fuzz


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_random_steps_stay_in_the_observation_space(env_id: str) -> None:
    env = gym.make(env_id)
    space, n_actions = env.observation_space, int(env.action_space.n)  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    as_types = (int, np.int64, np.int32, np.uint8, lambda a: np.array(a), lambda a: np.array([a]))
    obs, _ = env.reset(seed=0)
    assert space.contains(obs)
    episodes = 0
    for _ in range(10_000):
        action = as_types[int(rng.integers(len(as_types)))](int(rng.integers(n_actions)))
        obs, reward, terminated, truncated, info = env.step(action)
        assert space.contains(obs)
        assert isinstance(reward, float) and np.isfinite(reward)
        assert isinstance(terminated, bool) and isinstance(truncated, bool) and isinstance(info, dict)
        if terminated or truncated:
            episodes += 1
            obs, _ = env.reset()
            assert space.contains(obs)
    assert episodes >= 10_000 // 500  # every env ends its episodes (the simple maze by its 500-step cap)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("action", [-1, "n", 1.5, None, "1", np.float32(0.0), True, np.array([0, 1]), np.array([])])
def test_invalid_actions_are_refused_and_change_nothing(env_id: str, action: object) -> None:
    env = gym.make(env_id).unwrapped
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    if isinstance(action, str) and action == "n":
        action = n_actions
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"action must be an integer in \[0, {n_actions - 1}\]"):
        env.step(action)
    # the refused action left the state as it was: the same step from a fresh copy gives the same result
    reference = gym.make(env_id).unwrapped
    reference.reset(seed=0)
    after, after_ref = env.step(0), reference.step(0)
    assert np.array_equal(after[0], after_ref[0]) and after[1:] == after_ref[1:]


def test_key_maze_agent_starts_in_the_top_left_corner():
    """The paper's appendix: "the agent starts in the top left corner"; no wall is ever drawn there."""
    env = gym.make("CRAR/KeyMaze-v0")
    env.reset(seed=0)
    for _ in range(200):
        _, info = env.reset()
        assert info["agent_pos"] == (1, 1)
        assert not env.unwrapped.walls[1, 1]
        assert (1, 1) not in info["keys"]
