"""
MiniGrid from pixels (needs minigrid): the wrapper, the zoo entries, and the zoo's PPO as :mod:`examples.minigrid` builds
it (the script itself runs in ``tests/test_examples.py``).
"""

import json
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import crar_envs
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from torch import nn

from examples import minigrid as minigrid_example
from sb3_crar import CRAR
from sb3_crar.buffers import SuccessReplayBuffer

ZOO_ENVS = ("MiniGrid-Empty-8x8-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-FourRooms-v0", "MiniGrid-KeyCorridorS3R1-v0")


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
    config = yaml.safe_load((resources.files("sb3_crar.zoo_configs") / "crar.yml").read_text())
    for env_id in ZOO_ENVS:
        entry = config[env_id]
        assert entry["policy"] == "CnnPolicy" and entry["planning_depth"] == 1 and entry["gamma"] == 0.9
        policy_kwargs = eval(entry["policy_kwargs"], {"dict": dict})  # the zoo evaluates the string too
        assert policy_kwargs["features_extractor_kwargs"]["convs"] == "nature"
        wrapper = rl_zoo3_utils.get_wrapper_class(entry)  # how the zoo reads env_wrapper
        env = wrapper(gym.make(env_id))
        assert env.observation_space.shape[0] == 3 and env.observation_space.dtype == np.uint8
        model = CRAR("CnnPolicy", env, buffer_size=10, policy_kwargs=policy_kwargs)  # the images fit the convolutions
        strides = [conv.stride for conv in model.policy.encoder.trunk if isinstance(conv, nn.Conv2d)]
        assert strides == [(4, 4), (2, 2), (1, 1)]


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


def test_zoo_ppo_evaluates_with_the_training_statistics_and_raw_returns():
    pytest.importorskip("minigrid")
    pytest.importorskip("rl_zoo3")
    from stable_baselines3.common.vec_env import VecNormalize

    settings = dict(minigrid_example.zoo_ppo_settings("MiniGrid-DoorKey-5x5-v0"), n_steps=16, batch_size=32)
    model, env, eval_env = minigrid_example.make_ppo(settings, "MiniGrid-DoorKey-5x5-v0", seed=0)
    assert isinstance(env, VecNormalize) and env.training and env.norm_reward
    assert isinstance(eval_env, VecNormalize) and not eval_env.training and not eval_env.norm_reward
    model.learn(256)
    assert minigrid_example.gradient_steps_of(model) == model._n_updates * 4  # 16 steps x 8 envs / batch 32 per epoch
    assert not np.allclose(eval_env.obs_rms.mean, env.obs_rms.mean)
    value = minigrid_example.mean_return(model, eval_env, n_episodes=1)
    np.testing.assert_array_equal(eval_env.obs_rms.mean, env.obs_rms.mean)  # synchronised before the episodes
    assert 0.0 <= value <= 1.0  # MiniGrid's own reward (the Monitor's, below the normalisation)
    with pytest.raises(SystemExit, match="no entry for MiniGrid-Empty-8x8-v0"):
        minigrid_example.zoo_ppo_settings("MiniGrid-Empty-8x8-v0")
    with pytest.raises(SystemExit, match="normalize="):
        minigrid_example.make_ppo({**settings, "normalize": "dict(norm_obs=True)"}, "MiniGrid-DoorKey-5x5-v0", seed=0)


@pytest.mark.parametrize("algo", ["crar", "dqn"])
def test_the_encoder_settings_reach_crar_and_dqn_alike(algo):
    """``--latent-dim`` and ``--encoder-net-arch`` (the settings as :mod:`examples.minigrid` makes them from its command
    line) build the same encoder for CRAR and for DQN: the trunk's features, the given hidden layers, the abstract
    state."""
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    settings = flag_settings(algo, "--latent-dim", "12", "--encoder-net-arch", "32")
    env = minigrid_example.make_env("MiniGrid-DoorKey-5x5-v0", settings["tile_size"], 0)
    policy = minigrid_example.make_model(algo, settings, env, 0).policy
    encoder = policy.encoder if algo == "crar" else policy.q_net.features_extractor
    sizes = [(layer.in_features, layer.out_features) for layer in encoder.head.modules() if isinstance(layer, nn.Linear)]
    assert sizes == [(64, 32), (32, 12)]  # NatureCNN's trunk gives 64 features on 40x40 images


def flag_settings(algo: str, *flags: str) -> dict:
    """The settings of one DoorKey-5x5 run of ``algo`` as :mod:`examples.minigrid` makes them from ``flags``."""
    parser = minigrid_example.build_parser()
    args = parser.parse_args(["--env", "MiniGrid-DoorKey-5x5-v0", "--buffer-size", "10", *flags])
    args.novelty = minigrid_example.parse_settings(parser, "--novelty", args.novelty)  # as main() does
    return minigrid_example.agent_settings(algo, "MiniGrid-DoorKey-5x5-v0", args)


@pytest.mark.parametrize(
    "flags, variant",
    [
        ((), ""),
        (("--dqn-q-head", "linear"), "dqn_q_head"),
        (("--dqn-optimizer", "sb3"), "dqn_optimizer"),
        (("--encoder-activation", "relu"), "activation_fn"),
        (("--input-range", "0", "1"), "input_range"),
    ],
)
def test_the_dqn_variants_change_one_thing_each(flags, variant):
    """DQN on the shared encoder with one of SB3's DQN's choices at a time, from the command line: a linear Q head, Adam
    with gradients clipped at 10, ReLU, images in [0, 1]; everything else as CRAR's."""
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    settings = flag_settings("dqn", *flags)
    env = minigrid_example.make_env("MiniGrid-DoorKey-5x5-v0", settings["tile_size"], 0)
    model = minigrid_example.make_model("dqn", settings, env, 0)
    q_head = [layer.out_features for layer in model.policy.q_net.q_net.modules() if isinstance(layer, nn.Linear)]
    assert q_head == ([7] if variant == "dqn_q_head" else [20, 50, 20, 7])
    optimizer = model.policy.optimizer
    if variant == "dqn_optimizer":
        assert type(optimizer) is th.optim.Adam and model.max_grad_norm == 10
    else:
        assert type(optimizer) is th.optim.RMSprop and optimizer.defaults["alpha"] == 0.9 and model.max_grad_norm == 1
    encoder = model.policy.q_net.features_extractor
    activations = {type(m) for m in encoder.modules() if isinstance(m, (nn.Tanh, nn.ReLU))}
    assert activations == ({nn.ReLU} if variant == "activation_fn" else {nn.Tanh})
    assert (encoder.input_scale, encoder.input_shift) == ((1.0, 0.0) if variant == "input_range" else (2.0, -1.0))


@pytest.mark.parametrize("algo", ["crar", "crar_novelty", "dqn", "dqn_sb3"])
def test_success_fraction_gives_every_agent_the_success_replay_buffer(algo):
    pytest.importorskip("minigrid")
    pytest.importorskip("yaml")
    settings = flag_settings(algo, "--success-fraction", "0.25")
    assert settings["success_fraction"] == 0.25 and "success_fraction" not in flag_settings(algo)
    env = minigrid_example.make_env("MiniGrid-DoorKey-5x5-v0", settings["tile_size"], 0)
    model = minigrid_example.make_model(algo, settings, env, 0)
    assert isinstance(model.replay_buffer, SuccessReplayBuffer) and model.replay_buffer.success_fraction == 0.25
    plain = minigrid_example.make_model(algo, flag_settings(algo), env, 0)
    assert type(plain.replay_buffer) is ReplayBuffer


def test_aggregation_refuses_one_agent_whose_seeds_differ_in_settings(tmp_path):
    source = Path(__file__).resolve().parents[1] / "results" / "minigrid" / "runs" / "MiniGrid-DoorKey-5x5-v0"
    folder = tmp_path / "runs" / "MiniGrid-DoorKey-5x5-v0"
    folder.mkdir(parents=True)
    runs = {seed: json.loads((source / f"dqn_seed{seed}.json").read_text()) for seed in (0, 1)}
    assert all("dqn_q_head" not in run["settings"] for run in runs.values())  # files from before the dqn_* flags
    runs[1]["settings"]["dqn_q_head"] = "crar"  # a file that records the default: the same runs
    for seed, run in runs.items():
        (folder / f"dqn_seed{seed}.json").write_text(json.dumps(run))
    summary = minigrid_example.aggregate_runs(folder, tmp_path / "same", reps=20)
    assert summary["algos"]["dqn"]["seeds"] == [0, 1]
    for key, value in (("dqn_q_head", "linear"), ("policy_kwargs", "{'latent_dim': 64}")):
        changed = json.loads(json.dumps(runs[1]))
        changed["settings"][key] = value
        (folder / "dqn_seed1.json").write_text(json.dumps(changed))
        with pytest.raises(SystemExit, match=f"mixes runs of dqn with different settings: {{'{key}'"):
            minigrid_example.aggregate_runs(folder, tmp_path / key, reps=20)
