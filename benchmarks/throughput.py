"""
Throughput: environment steps per second of each environment (random actions), and whole-run ``learn()`` throughput
on Catcher with ``train_freq=1`` (CRAR, and DQN for comparison) with the share of its time spent outside the gradient
steps (acting, planning, buffer, logging).
"""

import statistics
import time
from functools import partial
from typing import Any

import gymnasium as gym
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from benchmarks.helpers import BATCH_SIZE, SEED, Budget, table, timed
from benchmarks.step import StepConfig, build_model

ENV_IDS = ["CRAR/SimpleMaze-v0", "CRAR/Catcher-v0", "CRAR/KeyMaze-v0"]


def env_steps_per_second(env_id: str, n_steps: int) -> float:
    """
    Steps per second of an environment under random actions, resetting at episode end.

    :param env_id: environment
    :param n_steps: steps to time
    :return: steps per second
    """
    env = gym.make(env_id)
    env.action_space.seed(SEED)
    env.reset(seed=SEED)
    actions = [env.action_space.sample() for _ in range(n_steps)]
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return n_steps / elapsed


def learn_steps_per_second(model: OffPolicyAlgorithm, budget: Budget) -> tuple[float, float]:
    """
    Whole-run throughput of ``learn()`` after the buffer is filled: ``budget.learn_steps`` environment steps with one
    gradient step each (``train_freq=1``), acting with the model's policy (epsilon-greedy), and the share of that
    time spent outside ``train()`` (acting and planning, the buffer, the environment, logging).

    :param model: the model, with ``learning_starts == budget.learn_starts``
    :param budget: sizes of the run
    :return: environment steps per second, and the fraction of the wall time outside the gradient steps
    """
    model.learn(budget.learn_starts)
    train, in_train = model.train, [0.0]

    def timed_train(gradient_steps: int, batch_size: int = BATCH_SIZE) -> None:
        in_train[0] += timed(partial(train, gradient_steps=gradient_steps, batch_size=batch_size))[0]

    model.train = timed_train  # type: ignore[method-assign]
    start = time.perf_counter()
    model.learn(budget.learn_steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    model.train = train  # type: ignore[method-assign]
    return budget.learn_steps / wall, (wall - in_train[0]) / wall


def bench_throughput(budget: Budget, device: str = "cpu") -> dict[str, Any]:
    """
    Environment steps per second of each environment, and ``learn()`` throughput of CRAR and DQN on Catcher.

    :param budget: sizes of the run
    :param device: the models' device
    :return: the section of the results
    """
    env_rows = []
    for env_id in ENV_IDS:
        env_steps_per_second(env_id, min(100, budget.env_steps))  # warm-up
        rates = [env_steps_per_second(env_id, budget.env_steps) for _ in range(budget.env_rounds)]
        env_rows.append({"env": env_id, "steps_per_s": statistics.median(rates), "samples": rates})
    starts, size = budget.learn_starts, budget.learn_starts + budget.learn_steps
    learn_rows = []
    for algo, setting in [
        ("CRAR", "Catcher, latent_dim 3, planning_depth 1, loss_mode sum"),
        ("DQN", "Catcher, CRAR encoder + Q head, target_update_interval 1000"),
    ]:
        config = StepConfig("CRAR/Catcher-v0", algo, "vector 3", "sum" if algo == "CRAR" else "-")
        model = build_model(config, size, starts, device=device)
        steps_per_s, outside = learn_steps_per_second(model, budget)
        row = {"algo": algo, "setting": setting, "device": str(model.device), "steps_per_s": steps_per_s}
        learn_rows.append({**row, "outside_train_fraction": outside})
    return {
        "env_steps": budget.env_steps,
        "env_rounds": budget.env_rounds,
        "envs": env_rows,
        "learn": {
            "device": device,
            "learning_starts": budget.learn_starts,
            "timed_steps": budget.learn_steps,
            "train_freq": 1,
            "gradient_steps": 1,
            "rows": learn_rows,
        },
    }


def markdown_throughput(section: dict[str, Any]) -> list[str]:
    """
    The throughput section of the report.

    :param section: what :func:`bench_throughput` returned
    :return: Markdown lines
    """
    lines = [
        "## 3. Throughput",
        "",
        f"Environments, random actions, median of {section['env_rounds']} runs of {section['env_steps']} steps:",
        "",
        *table([("env", "l"), ("steps / s", "r")], [[r["env"], f"{r['steps_per_s']:.0f}"] for r in section["envs"]]),
    ]
    learn = section["learn"]
    lines += [
        "",
        f"`learn()`: {learn['timed_steps']} environment steps after `learning_starts={learn['learning_starts']}`, "
        "train_freq 1, one gradient step per environment step, epsilon-greedy acting:",
        "",
    ]
    columns = [("algo", "l"), ("setting", "l"), ("env steps / s", "r"), ("time outside the gradient steps", "r")]
    rows = [
        [r["algo"], r["setting"], f"{r['steps_per_s']:.1f}", f"{100 * r['outside_train_fraction']:.1f} %"]
        for r in learn["rows"]
    ]
    return lines + table(columns, rows)
