"""MiniGrid from pixels: the wrapper, the zoo entries, and examples/minigrid_vs_dqn.py at a tiny size (needs minigrid)."""

import json
import os
import subprocess
import sys
from importlib import resources

import crar_envs
import gymnasium as gym
import numpy as np
import pytest
from torch import nn

from sb3_crar import CRAR

ZOO_ENVS = ("MiniGrid-Empty-8x8-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-FourRooms-v0")


def test_crar_envs_imports_without_minigrid():
    code = (
        "import sys; sys.modules['minigrid'] = None\n"  # as if minigrid were not installed
        "import crar_envs\n"
        "try:\n"
        "    crar_envs.minigrid_pixels('MiniGrid-Empty-5x5-v0')\n"
        "except ImportError as error:\n"
        "    print(error)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert 'MiniGrid is not installed: pip install "sb3-crar[minigrid]"' in proc.stdout


def test_minigrid_pixels_gives_channel_first_images():
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper, RGBImgObsWrapper
    from stable_baselines3.common.env_checker import check_env

    env = crar_envs.minigrid_pixels("MiniGrid-Empty-5x5-v0", tile_size=8)
    assert isinstance(env, crar_envs.MiniGridPixels)
    assert env.observation_space.shape == (3, 40, 40) and env.observation_space.dtype == np.uint8
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 40, 40) and obs.flags["C_CONTIGUOUS"] and env.observation_space.contains(obs)
    reference = ImgObsWrapper(RGBImgObsWrapper(gym.make("MiniGrid-Empty-5x5-v0"), tile_size=8))
    np.testing.assert_array_equal(obs, reference.reset(seed=0)[0].transpose(2, 0, 1))
    check_env(crar_envs.minigrid_pixels("MiniGrid-DoorKey-5x5-v0", tile_size=8))
    with pytest.raises(ValueError, match="tile_size: pixels per grid cell, an integer >= 1, got 0"):
        crar_envs.MiniGridPixels(gym.make("MiniGrid-Empty-5x5-v0"), tile_size=0)
    with pytest.raises(TypeError, match="env: MiniGridPixels needs a MiniGrid environment"):
        crar_envs.MiniGridPixels(gym.make("CartPole-v1"))


def test_zoo_entries_use_the_wrapper_and_the_strided_encoder():
    yaml = pytest.importorskip("yaml")
    pytest.importorskip("minigrid")
    rl_zoo3_utils = pytest.importorskip("rl_zoo3.utils")
    config = yaml.safe_load((resources.files("sb3_crar") / "crar.yml").read_text())
    for env_id in ZOO_ENVS:
        entry = config[env_id]
        assert entry["policy"] == "CnnPolicy" and entry["planning_depth"] == 1 and entry["gamma"] == 0.9
        policy_kwargs = eval(entry["policy_kwargs"], {"dict": dict})  # the zoo evaluates the string too
        assert policy_kwargs["features_extractor_kwargs"]["convs"] == "nature"
        wrapper = rl_zoo3_utils.get_wrapper_class(entry)  # how the zoo reads env_wrapper
        env = wrapper(gym.make(env_id))
        assert env.observation_space.shape[0] == 3 and env.observation_space.dtype == np.uint8
    model = CRAR("CnnPolicy", env, buffer_size=10, policy_kwargs=policy_kwargs)
    assert [conv.stride for conv in model.policy.encoder.trunk if isinstance(conv, nn.Conv2d)] == [(4, 4), (2, 2), (1, 1)]


def test_zoo_trains_on_minigrid(tmp_path):
    pytest.importorskip("minigrid")
    pytest.importorskip("rl_zoo3")
    tiny = ["-n", "100", "-params", "buffer_size:500", "learning_starts:50", "--num-threads", "1", "--seed", "0"]
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_crar.zoo", "train", "--env", "MiniGrid-DoorKey-5x5-v0", "-f", str(tmp_path), *tiny],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    model = CRAR.load(tmp_path / "crar" / "MiniGrid-DoorKey-5x5-v0_1" / "MiniGrid-DoorKey-5x5-v0.zip", buffer_size=1)
    assert model.observation_space.shape == (3, 40, 40) and model.planning_depth == 1 and model.gamma == 0.9


def test_example_script_writes_one_file_per_algo_env_and_seed(tmp_path, run_example):
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    args = ["--env", "MiniGrid-Empty-5x5-v0", "--seed", "0", "--timesteps", "200", "--learning-starts", "100"]
    args += ["--buffer-size", "200", "--eval-freq", "100", "--eval-episodes", "1", "--final-episodes", "2"]
    run_example("minigrid_vs_dqn.py", "--threads", "1", *args, "--output-dir", str(tmp_path))
    folder = tmp_path / "runs" / "MiniGrid-Empty-5x5-v0"
    for algo in ("crar", "dqn"):
        result = json.loads((folder / f"{algo}_seed0.json").read_text())
        assert result["experiment"] == "minigrid" and result["kind"] == algo and result["seed"] == 0
        assert {"argv", "commit", "machine"} <= set(result["meta"]) and "--timesteps" in result["meta"]["argv"]
        assert set(result["final"]) == {algo} and 0.0 <= result["final"][algo] <= 1.0
        assert [row["timesteps"] for row in result["history"]] == [100, 200]
        assert result["history"][-1]["gradient_steps"] > 0
        assert 0 <= result["training"]["episodes_reaching_goal"] <= result["training"]["episodes"]
        assert result["settings"]["observation_shape"] == [3, 40, 40] and result["settings"]["gamma"] == 0.9
        assert result["settings"]["dqn_target_update_interval"] == 1000  # 250 gradient steps at train_freq 4
    # --aggregate reads them: one interval per algorithm, CRAR against DQN, the curves and the figure
    pytest.importorskip("rliable")
    second = dict(result, seed=1, final={"dqn": 0.5})  # a second DQN seed, its scores set by hand
    second["history"] = [dict(row, dqn=0.5) for row in result["history"]]
    (folder / "dqn_seed1.json").write_text(json.dumps(second))
    completed = run_example("minigrid_vs_dqn.py", "--aggregate", str(folder), "--output-dir", str(tmp_path / "summary"))
    summary = json.loads((tmp_path / "summary" / "summary.json").read_text())
    assert set(summary["algos"]) == {"crar", "dqn"} and summary["env_id"] == "MiniGrid-Empty-5x5-v0"
    assert summary["algos"]["crar"]["final_return"]["n"] == 1 and summary["algos"]["dqn"]["seeds"] == [0, 1]
    dqn = summary["algos"]["dqn"]["final_return"]
    assert dqn["values"] == [result["final"]["dqn"], 0.5] and dqn["mean_ci"][0] <= dqn["mean"] <= dqn["mean_ci"][1]
    assert summary["algos"]["dqn"]["curve"]["timesteps"] == [100, 200]
    training = result["training"]
    assert summary["algos"]["dqn"]["training_goal"][0] == f"{training['episodes_reaching_goal']}/{training['episodes']}"
    (comparison,) = summary["comparisons"]
    assert comparison["baseline"] == "dqn" and not comparison["separate"] and "not testable" in comparison["sentence"]
    assert "| dqn | 2 (0, 1) |" in completed.stdout and (tmp_path / "summary" / "returns.png").stat().st_size > 0


def test_example_script_runs_the_zoos_ppo_as_a_yardstick(tmp_path, run_example):
    """``--algo ppo_zoo``: the installed rl_zoo3's own PPO entry (flat observations, 8 environments, VecNormalize)."""
    pytest.importorskip("minigrid")
    pytest.importorskip("rl_zoo3")
    args = ["--env", "MiniGrid-DoorKey-5x5-v0", "--algo", "ppo_zoo", "--seed", "0", "--timesteps", "1024"]
    args += ["--eval-freq", "500", "--eval-episodes", "1", "--final-episodes", "1"]
    run_example("minigrid_vs_dqn.py", "--threads", "1", *args, "--output-dir", str(tmp_path))
    result = json.loads((tmp_path / "runs" / "MiniGrid-DoorKey-5x5-v0" / "ppo_zoo_seed0.json").read_text())
    settings = result["settings"]
    assert result["kind"] == "ppo_zoo" and 0.0 <= result["final"]["ppo_zoo"] <= 1.0
    assert settings["env_wrapper"] == "minigrid.wrappers.FlatObsWrapper" and settings["n_envs"] == 8
    assert settings["normalize"] is True and settings["policy"] == "MlpPolicy" and settings["n_timesteps"] == 1024
    # 8 environments add 8 steps at once: one evaluation at the first step past each multiple of --eval-freq
    assert [row["timesteps"] for row in result["history"]] == [504, 1000]
    assert 0 <= result["training"]["episodes_reaching_goal"] <= result["training"]["episodes"]


def _minigrid_example():
    """examples/minigrid_vs_dqn.py as a module (its folder on sys.path for its ``common`` import)."""
    import importlib.util
    from pathlib import Path

    examples = Path(__file__).resolve().parents[1] / "examples"
    sys.path.insert(0, str(examples))
    try:
        spec = importlib.util.spec_from_file_location("minigrid_vs_dqn", examples / "minigrid_vs_dqn.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(examples))
    return module


def test_zoo_ppo_evaluates_with_the_training_statistics_and_raw_returns():
    pytest.importorskip("minigrid")
    pytest.importorskip("rl_zoo3")
    from stable_baselines3.common.vec_env import VecNormalize

    example = _minigrid_example()
    settings = dict(example.zoo_ppo_settings("MiniGrid-DoorKey-5x5-v0"), n_steps=16, batch_size=32)
    model, env, eval_env = example.make_ppo(settings, "MiniGrid-DoorKey-5x5-v0", seed=0)
    assert isinstance(env, VecNormalize) and env.training and env.norm_reward
    assert isinstance(eval_env, VecNormalize) and not eval_env.training and not eval_env.norm_reward
    model.learn(256)
    assert example.gradient_steps_of(model) == model._n_updates * 4  # 16 steps x 8 envs / batch 32 per epoch
    assert not np.allclose(eval_env.obs_rms.mean, env.obs_rms.mean)
    value = example.mean_return(model, eval_env, n_episodes=1)
    np.testing.assert_array_equal(eval_env.obs_rms.mean, env.obs_rms.mean)  # synchronised before the episodes
    assert 0.0 <= value <= 1.0  # MiniGrid's own reward (the Monitor's, below the normalisation)
    with pytest.raises(SystemExit, match="no entry for MiniGrid-Empty-8x8-v0"):
        example.zoo_ppo_settings("MiniGrid-Empty-8x8-v0")
    with pytest.raises(SystemExit, match="normalize="):
        example.make_ppo({**settings, "normalize": "dict(norm_obs=True)"}, "MiniGrid-DoorKey-5x5-v0", seed=0)


def test_zoo_ppo_refuses_the_flags_it_does_not_take():
    pytest.importorskip("minigrid")
    completed = subprocess.run(
        [sys.executable, "examples/minigrid_vs_dqn.py", "--env", "MiniGrid-DoorKey-5x5-v0", "--algo", "ppo_zoo"]
        + ["--tile-size", "4", "--timesteps", "8"],
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 2 and "--tile-size: not a setting of --algo ppo_zoo" in completed.stderr
