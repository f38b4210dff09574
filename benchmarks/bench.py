"""
Side-by-side performance benchmark of sb3-crar, in one process.

Measures, against Stable-Baselines3 baselines where one exists:

1. **Gradient step time** (``benchmarks/step.py``): ``CRAR.train()`` per gradient step (``loss_mode="sum"``, its
   ``stop_gradient_next`` variant, and ``"separate"``) against ``DQN.train()`` with the same encoder module
   (``CRARCnnEncoder``) and the same Q head (dense 20, 50, 20, tanh), batch 32, RMSprop, on Catcher (36x36, 3-D
   abstract state) and KeyMaze (48x48, 3-D abstract state, plus CRAR's structured 3x8x8 abstract state), with
   ``--baseline COMMIT`` against that commit's ``sb3_crar`` too. Each source tree is timed in a worker process of its
   own, the configurations and trees round-robin so that a change of machine load hits them alike; the median over
   rounds is reported, with the FLOPs of one step (``torch.utils.flop_counter``, a count that machine load does not
   disturb) and the efficiency: achieved GFLOP/s over the same worker's 1-thread GEMM rate. Also the cost of the
   non-finite guard.
2. **Planning latency per action**: the batched planner (``policy.encode`` then ``sb3_crar.planning.plan``) at depth
   D = 0, 1, 3, 6 with the default branching (all actions at the root, 2 below) for 1 and 16 observations at once,
   against a plain recursive planner written here (the reference scheme: node by node, one head call per node and
   action, each Q̂^d recomputed from the root).
3. **Throughput**: environment steps per second of each environment (random actions) and whole-run ``learn()``
   throughput on Catcher with ``train_freq=1`` (CRAR, and DQN for comparison), with the share of its time spent outside
   the gradient steps (acting, planning, buffer, logging).
4. **Replay buffer memory** for 2·10^5 key-maze transitions: logical size (``nbytes``) and resident size after
   filling it, with and without ``optimize_memory_usage``; and whether CRAR accepts ``optimize_memory_usage=True``.

Results go to ``<output-dir>/bench.json`` and ``<output-dir>/bench.md`` (a Markdown report whose header gives the
machine, torch version, thread count and the exact command); the report ends with PASS/MISS per target.

Usage::

    python benchmarks/bench.py                 # full run (minutes; run it on a quiet machine)
    python benchmarks/bench.py --quick         # CI-sized run, under a minute
    python benchmarks/bench.py --threads 4 --output-dir /tmp/bench
    python benchmarks/bench.py --baseline ed6c3d9 --profile   # old and new trees side by side, and the time breakdown
"""

import argparse
import gc
import json
import os
import platform
import resource
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from step import StepConfig, bench_gradient_steps, build_model, markdown_table  # benchmarks/ is on sys.path
from torch.utils.flop_counter import FlopCounterMode

from sb3_crar import CRAR
from sb3_crar.planning import plan, resolve_branching
from sb3_crar.policies import CRARPolicy

SEED = 0
BATCH_SIZE = 32
ENV_IDS = ["CRAR/SimpleMaze-v0", "CRAR/Catcher-v0", "CRAR/KeyMaze-v0"]
PLANNING_DEPTHS = [0, 1, 3, 6]
PLANNING_BATCHES = [1, 16]
FULL_BUFFER_TRANSITIONS = 200_000
GIB = 1024**3
T = TypeVar("T")

#: The README's targets, by key. Checked (not asserted) at the end of the report, see :func:`evaluate_targets`.
TARGETS = {
    "speedup": "CRAR gradient step >= 2.5x faster than the baseline commit's (ratio of medians)",
    "efficiency": "CRAR gradient step >= 40 % of the same process's 1-thread GEMM rate (key maze)",
    "step_ratio": "CRAR gradient step <= 1.5x DQN's, reference semantics (ratio of medians)",
    "planning_d3": "planning D=3 <= 2x D=0 per action, single observation, vector abstract state",
    "learn_overhead": "learn() on Catcher, train_freq 1, D=1: time outside the gradient steps <= 10 %",
    "guard_cost": "non-finite guard < 3 % of a gradient step",
    "batched_speedup_d6": "batched planner >= 10x faster than recursive at D=6, single observation",
    "buffer_gib": "replay buffer for 2x10^5 key-maze transitions < 1 GiB",
}


@dataclass
class Budget:
    """
    Sizes of the run.

    :param buffer_fill: random transitions put into each replay buffer before timing ``train()``
    :param step_warmup: gradient steps run before timing (at least one ``train(gradient_steps=step_k)`` call)
    :param step_k: gradient steps per timed ``train()`` call
    :param step_rounds: timed calls per configuration (round-robin over configurations)
    :param separate_envs: environments on which ``loss_mode="separate"`` (several times slower) is timed too
    :param plan_repeats: minimum timed calls per planning configuration (batched planner and ``policy.predict``)
    :param plan_min_time_s: cheap planning configurations are repeated until this many seconds are spent
    :param measure_predict: also time ``policy.predict`` (numpy in, numpy out)
    :param recursive_repeats: timed calls per planning configuration (recursive planner)
    :param recursive_max_obs: the recursive planner handles one observation at a time, so its latency per action is
        measured on at most this many of the observations
    :param env_steps: environment steps per timed run (random actions)
    :param env_rounds: timed runs per environment
    :param learn_starts: ``learning_starts`` of the ``learn()`` throughput run
    :param learn_steps: environment steps timed after ``learning_starts`` (one gradient step each)
    :param buffer_transitions: transitions of the buffer whose resident memory is measured
    """

    buffer_fill: int
    step_warmup: int
    step_k: int
    step_rounds: int
    separate_envs: tuple[str, ...]
    plan_repeats: int
    plan_min_time_s: float
    measure_predict: bool
    recursive_repeats: int
    recursive_max_obs: int
    env_steps: int
    env_rounds: int
    learn_starts: int
    learn_steps: int
    buffer_transitions: int


FULL = Budget(
    buffer_fill=1000,
    step_warmup=20,
    step_k=10,
    step_rounds=10,
    separate_envs=("CRAR/Catcher-v0", "CRAR/KeyMaze-v0"),
    plan_repeats=15,
    plan_min_time_s=1.0,
    measure_predict=True,
    recursive_repeats=3,
    recursive_max_obs=16,
    env_steps=5000,
    env_rounds=5,
    learn_starts=500,
    learn_steps=1000,
    buffer_transitions=FULL_BUFFER_TRANSITIONS,
)
QUICK = Budget(
    buffer_fill=300,
    step_warmup=1,
    step_k=1,
    step_rounds=5,
    separate_envs=("CRAR/Catcher-v0",),
    plan_repeats=1,
    plan_min_time_s=0.1,
    measure_predict=False,
    recursive_repeats=1,
    recursive_max_obs=1,
    env_steps=500,
    env_rounds=3,
    learn_starts=100,
    learn_steps=30,
    buffer_transitions=10_000,
)


# -- helpers ------------------------------------------------------------------------------------------------------------
def _read_first(path: str, key: str) -> str | None:
    """
    The value of the first ``key: value`` line of a ``/proc`` file.

    :param path: file to read
    :param key: the key (before the colon)
    :return: the value, or None if the file or key is missing
    """
    try:
        with open(path) as handle:
            for line in handle:
                name, _, value = line.partition(":")
                if name.strip() == key:
                    return value.strip()
    except OSError:
        return None
    return None


def machine_description() -> dict[str, Any]:
    """
    Describe the machine: CPU model, core count, memory, OS, Python, library versions and the load at start.

    :return: a JSON-serialisable description
    """
    mem_total = _read_first("/proc/meminfo", "MemTotal")
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "cpu": _read_first("/proc/cpuinfo", "model name") or platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "memory_total": mem_total,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "numpy": np.__version__,
        "torch_threads": th.get_num_threads(),
        "load_average_at_start": None if load is None else [round(v, 2) for v in load],
    }


def resident_bytes() -> int:
    """
    Current resident set size of this process (``VmRSS`` of ``/proc/self/status``; the peak from
    ``resource.getrusage`` where ``/proc`` is missing).

    :return: bytes
    """
    value = _read_first("/proc/self/status", "VmRSS")
    if value is not None:
        return int(value.split()[0]) * 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024


def timed(fn: Callable[[], T]) -> tuple[float, T]:
    """
    Wall time of one call.

    :param fn: the function to call
    :return: seconds, and what the function returned
    """
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def repeat(fn: Callable[[], Any], n: int, min_time_s: float = 0.0) -> list[float]:
    """
    Wall times of at least ``n`` calls, and more until ``min_time_s`` seconds have been spent (cheap calls get more
    samples).

    :param fn: the function to call
    :param n: minimum number of calls
    :param min_time_s: minimum total time
    :return: seconds of each call
    """
    samples: list[float] = []
    while len(samples) < n or sum(samples) < min_time_s:
        samples.append(timed(fn)[0])
    return samples


def count_flops(fn: Callable[[], T]) -> tuple[int, T]:
    """
    Floating-point operations of one call, by ``torch.utils.flop_counter`` (matrix products and convolutions,
    forward and backward): a count that machine load does not disturb.

    :param fn: the function to call
    :return: the FLOP count, and what the function returned
    """
    with FlopCounterMode(display=False) as counter:
        out = fn()
    return int(counter.get_total_flops()), out


def median_ms(samples: list[float], per: int = 1) -> float:
    """
    Median of timings, in milliseconds per unit.

    :param samples: timings in seconds
    :param per: number of units (gradient steps, actions, ...) each timing covers
    :return: milliseconds per unit
    """
    return 1000.0 * statistics.median(samples) / per


def silence(model: OffPolicyAlgorithm) -> None:
    """
    Give the model a logger that writes nothing, so that ``train()`` can be called outside ``learn()``.

    :param model: the algorithm
    """
    model.set_logger(configure(None, [""]))


# -- 1. gradient step time: benchmarks/step.py ---------------------------------------------------------------------------
def bench_steps(budget: Budget, baseline: str | None, threads: int, breakdown: bool) -> dict[str, Any]:
    """
    The gradient-step section (:func:`step.bench_gradient_steps`): each source tree in a worker process of its own.

    :param budget: sizes of the run
    :param baseline: a commit to compare with (None: this checkout only)
    :param threads: torch threads of each worker
    :param breakdown: also profile where a step's time goes
    :return: the section of the results
    """
    return bench_gradient_steps(
        buffer_fill=budget.buffer_fill,
        k=budget.step_k,
        warmup=budget.step_warmup,
        rounds=budget.step_rounds,
        separate_envs=budget.separate_envs,
        threads=threads,
        baseline=baseline,
        breakdown_steps=10 * budget.step_k if breakdown else 0,
    )


def guard_cost(steps: dict[str, Any], repeats: int = 2000) -> dict[str, Any]:
    """
    Cost of the non-finite guard (``CRAR._check_finite``, one check over every loss term of a step) against the
    catcher's gradient step.

    :param steps: the gradient-step section
    :param repeats: checks timed
    :return: microseconds per check and the fraction of a step
    """
    model = CRAR("CnnPolicy", "CRAR/Catcher-v0", buffer_size=64, learning_starts=64, seed=SEED, device="cpu")
    model.learn(64)
    terms = model.compute_losses(model.replay_buffer.sample(BATCH_SIZE))  # type: ignore[union-attr]
    terms = {term: value.detach() for term, value in terms.items()}
    model._check_finite(terms)
    seconds = min(timed(partial(model._check_finite, terms))[0] for _ in range(repeats))
    row = next(r for r in steps["rows"] if r["label"] == "CRAR Catcher-v0 vector 3 sum")
    return {"us_per_check": 1e6 * seconds, "fraction_of_step": 1000.0 * seconds / row["ms_per_step"], "terms": len(terms)}


# -- 2. planning latency ------------------------------------------------------------------------------------------------
def recursive_q_hat(
    policy: CRARPolicy, x: th.Tensor, actions: list[int], d: int, level: int, branching: list[int]
) -> th.Tensor:
    """
    Q̂^d(x, a) for the given actions at one node, node by node (the reference scheme)::

        Q̂^0(x, a) = Q(x, a)
        Q̂^d(x, a) = ρ(x, a) + g(x, a) · max_{a' ∈ A*(x')} Q̂^{d-1}(x', a'),   x' = x + τ(x, a)

    with A*(x') the ``branching[level + 1]`` best actions by Q(x', ·). Every head is called on one node and one
    action at a time.

    :param policy: the CRAR policy
    :param x: one abstract state, shape ``(1, *latent_shape)``
    :param actions: the actions to evaluate at this node
    :param d: the depth of Q̂
    :param level: the tree level of the node (0: the root)
    :param branching: actions expanded per tree level, root first
    :return: Q̂^d(x, a) for each action, shape ``(len(actions),)``
    """
    if d == 0:
        return policy.q_values(x)[0, actions]
    values = []
    for action in actions:
        a = th.tensor([action])
        x_next = policy.next_state(x, a)
        q_next = policy.q_values(x_next)[0]
        if d == 1:  # max over the b best actions of Q̂^0 = Q is the max of Q
            future = q_next.max()
        else:
            best = q_next.topk(branching[level + 1]).indices.tolist()
            future = recursive_q_hat(policy, x_next, best, d - 1, level + 1, branching).max()
        values.append(policy.reward(x, a)[0] + policy.discount(x, a)[0] * future)
    return th.stack(values)


def recursive_plan(policy: CRARPolicy, x: th.Tensor, branching: list[int]) -> tuple[th.Tensor, th.Tensor]:
    """
    Plan from each abstract state separately: Q_plan^D = Σ_{d=0..D} Q̂^d, each Q̂^d computed by its own recursion from
    the root (:func:`recursive_q_hat`); actions not expanded at the root get ``-inf``.

    :param policy: the CRAR policy
    :param x: root abstract states, shape ``(batch, *latent_shape)``
    :param branching: actions expanded per tree level, root first (its length is the depth D)
    :return: the chosen actions ``(batch,)`` and Q_plan^D ``(batch, n_actions)``
    """
    q_plans = []
    for i in range(x.shape[0]):
        node = x[i : i + 1]
        q_root = policy.q_values(node)[0]
        q_plan = th.full_like(q_root, -th.inf)
        root_actions = q_root.topk(branching[0]).indices.tolist() if branching else list(range(q_root.shape[0]))
        total = th.zeros(len(root_actions))
        for d in range(len(branching) + 1):
            total = total + recursive_q_hat(policy, node, root_actions, d, 0, branching)
        q_plan[root_actions] = total
        q_plans.append(q_plan)
    stacked = th.stack(q_plans)
    return stacked.argmax(dim=1), stacked


def batched_act(policy: CRARPolicy, obs: th.Tensor, branching: list[int]) -> th.Tensor:
    """
    Act with the library's planner: encode, then :func:`sb3_crar.planning.plan` (greedy in Q at D = 0).

    :param policy: the CRAR policy
    :param obs: raw observations (uint8 tensor)
    :param branching: actions expanded per tree level
    :return: Q_plan^D
    """
    x = policy.encode(obs)
    if not branching:
        return policy.q_values(x)
    return plan(policy, x, branching)[1]


def recursive_act(policy: CRARPolicy, obs: th.Tensor, branching: list[int]) -> th.Tensor:
    """
    Act with the recursive planner: encode, then :func:`recursive_plan`.

    :param policy: the CRAR policy
    :param obs: raw observations (uint8 tensor)
    :param branching: actions expanded per tree level
    :return: Q_plan^D
    """
    return recursive_plan(policy, policy.encode(obs), branching)[1]


def planning_observations(env_id: str, n: int) -> np.ndarray:
    """
    ``n`` observations of an environment, from a random walk (seeded).

    :param env_id: environment
    :param n: number of observations
    :return: uint8 array ``(n, C, H, W)``
    """
    env = gym.make(env_id)
    env.action_space.seed(SEED)
    obs, _ = env.reset(seed=SEED)
    frames = []
    for _ in range(n):
        frames.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.stack(frames)


def bench_planning(budget: Budget) -> dict[str, Any]:
    """
    Latency per action of the batched and the recursive planners (and of ``policy.predict``), per depth and batch.

    :param budget: sizes of the run
    :return: the section of the results
    """
    models = [
        ("KeyMaze structured 3x8x8", "CRAR/KeyMaze-v0", dict(latent_channels=3)),
        ("Catcher vector 3", "CRAR/Catcher-v0", dict(latent_dim=3)),
    ]
    rows = []
    for name, env_id, kwargs in models:
        th.manual_seed(SEED)
        model = CRAR("CnnPolicy", env_id, learning_starts=0, buffer_size=10, policy_kwargs=kwargs, seed=SEED, device="cpu")
        policy = model.policy
        policy.set_training_mode(False)
        all_obs = planning_observations(env_id, max(PLANNING_BATCHES))
        recursive_cache: dict[tuple[int, int], tuple[float, th.Tensor]] = {}
        flops_per_action: dict[int, float] = {}
        for n_obs in sorted(PLANNING_BATCHES):
            obs_np = all_obs[:n_obs]
            obs = th.as_tensor(obs_np)
            n_rec = min(n_obs, budget.recursive_max_obs)
            d0: dict[str, float] = {}
            for depth in PLANNING_DEPTHS:
                branching = resolve_branching(None, depth, policy.n_actions)
                model.planning_depth = depth
                with th.no_grad():
                    if depth not in flops_per_action:  # counted on the smallest batch: the work is linear in it
                        flops_per_action[depth] = count_flops(partial(batched_act, policy, obs, branching))[0] / n_obs
                    q_batched = batched_act(policy, obs, branching)  # warm-up, and compared with the recursive planner
                    batched = repeat(partial(batched_act, policy, obs, branching), budget.plan_repeats, budget.plan_min_time_s)
                    ms: dict[str, float | None] = {"batched": median_ms(batched, n_obs), "predict": None}
                    if budget.measure_predict:
                        policy.predict(obs_np, deterministic=True)
                        predict_fn = partial(policy.predict, obs_np, deterministic=True)
                        predict = repeat(predict_fn, budget.plan_repeats, budget.plan_min_time_s)
                        ms["predict"] = median_ms(predict, n_obs)
                    if (n_rec, depth) not in recursive_cache:
                        act = partial(recursive_act, policy, obs[:n_rec], branching)
                        runs = [timed(act) for _ in range(max(budget.recursive_repeats, 1))]
                        recursive_cache[(n_rec, depth)] = (median_ms([t for t, _ in runs], n_rec), runs[0][1])
                ms_recursive, q_recursive = recursive_cache[(n_rec, depth)]
                agree = bool(th.allclose(q_batched[:n_rec], q_recursive, atol=1e-4, rtol=1e-4))
                if depth == 0:
                    d0 = {key: value for key, value in ms.items() if value is not None}
                ms_batched, ms_predict = ms["batched"], ms["predict"]
                assert ms_batched is not None
                rows.append(
                    {
                        "model": name,
                        "env": env_id,
                        "depth": depth,
                        "branching": branching,
                        "n_obs": n_obs,
                        "batched_ms_per_action": ms_batched,
                        "batched_ratio_to_d0": ms_batched / d0["batched"],
                        "mflop_per_action": flops_per_action[depth] / 1e6,
                        "flop_ratio_to_d0": flops_per_action[depth] / flops_per_action[0],
                        "predict_ms_per_action": ms_predict,
                        "predict_ratio_to_d0": None if ms_predict is None else ms_predict / d0["predict"],
                        "recursive_ms_per_action": ms_recursive,
                        "recursive_measured_obs": n_rec,
                        "speedup_batched_vs_recursive": ms_recursive / ms_batched,
                        "q_plan_agree": agree,
                    }
                )
    return {
        "batched": "policy.encode + sb3_crar.planning.plan on a uint8 tensor",
        "predict": (
            "policy.predict(numpy obs, deterministic=True): batched planner plus SB3's numpy/tensor conversions"
            if budget.measure_predict
            else "not measured in quick mode"
        ),
        "recursive": (
            "policy.encode + node-by-node recursion, each Q̂^d from the root (reference scheme), one observation at a time, "
            f"timed on the first min(obs, {budget.recursive_max_obs}) observations"
        ),
        "repeats": budget.plan_repeats,
        "min_time_s": budget.plan_min_time_s,
        "recursive_repeats": budget.recursive_repeats,
        "rows": rows,
    }


# -- 3. throughput ------------------------------------------------------------------------------------------------------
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


def bench_throughput(budget: Budget) -> dict[str, Any]:
    """
    Environment steps per second of each environment, and ``learn()`` throughput of CRAR and DQN on Catcher.

    :param budget: sizes of the run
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
        model = build_model(StepConfig("CRAR/Catcher-v0", algo, "vector 3", "sum" if algo == "CRAR" else "-"), size, starts)
        steps_per_s, outside = learn_steps_per_second(model, budget)
        learn_rows.append({"algo": algo, "setting": setting, "steps_per_s": steps_per_s, "outside_train_fraction": outside})
    return {
        "env_steps": budget.env_steps,
        "env_rounds": budget.env_rounds,
        "envs": env_rows,
        "learn": {
            "learning_starts": budget.learn_starts,
            "timed_steps": budget.learn_steps,
            "train_freq": 1,
            "gradient_steps": 1,
            "rows": learn_rows,
        },
    }


# -- 4. replay buffer memory --------------------------------------------------------------------------------------------
def buffer_arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    """
    The numpy arrays of a replay buffer.

    :param buffer: the buffer
    :return: name -> array
    """
    return {name: value for name, value in vars(buffer).items() if isinstance(value, np.ndarray)}


def buffer_memory(n_transitions: int, optimize_memory_usage: bool) -> dict[str, Any]:
    """
    Logical (``nbytes``) and resident size of a key-maze replay buffer of ``n_transitions`` transitions, the resident
    size measured after filling every array with random data in chunks.

    :param n_transitions: buffer size
    :param optimize_memory_usage: SB3's memory-efficient variant (next observations not stored)
    :return: the measurements, in bytes
    """
    obs_space = spaces.Box(0, 255, (1, 48, 48), np.uint8)
    chunk = 5000
    rng = np.random.default_rng(SEED)
    # random data made before the baseline, so that no temporary array inflates the resident size
    scratch: dict[np.dtype, np.ndarray] = {
        np.dtype(np.uint8): rng.integers(0, 256, size=(chunk, 1, *obs_space.shape), dtype=np.uint8),
        np.dtype(np.int64): rng.integers(0, 4, size=(chunk, 1, 1), dtype=np.int64),
        np.dtype(np.float32): rng.random((chunk, 1), dtype=np.float32),
    }
    gc.collect()
    before = resident_bytes()
    buffer = ReplayBuffer(
        n_transitions,
        obs_space,
        spaces.Discrete(4),
        device="cpu",
        n_envs=1,
        optimize_memory_usage=optimize_memory_usage,
        handle_timeout_termination=not optimize_memory_usage,
    )
    arrays = buffer_arrays(buffer)
    allocated = resident_bytes()
    for array in arrays.values():
        source = scratch[array.dtype].reshape(chunk, *array.shape[1:])
        for start in range(0, array.shape[0], chunk):
            part = array[start : start + chunk]
            part[...] = source[: part.shape[0]]
    filled = resident_bytes()
    result = {
        "transitions": n_transitions,
        "optimize_memory_usage": optimize_memory_usage,
        "arrays_nbytes": {name: int(array.nbytes) for name, array in arrays.items()},
        "nbytes": int(sum(array.nbytes for array in arrays.values())),
        "resident_after_construction": allocated - before,
        "resident_after_fill": filled - before,
    }
    del buffer, arrays, scratch
    gc.collect()
    return result


def crar_accepts_optimize_memory_usage() -> dict[str, Any]:
    """
    Try CRAR with ``optimize_memory_usage=True`` (and ``handle_timeout_termination=False``) and a tiny ``learn()``.

    :return: ``{"accepted": bool, "error": str | None}``
    """
    try:
        model = CRAR(
            "CnnPolicy",
            "CRAR/KeyMaze-v0",
            buffer_size=50,
            learning_starts=20,
            batch_size=4,
            optimize_memory_usage=True,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
            policy_kwargs=dict(latent_channels=3),
            seed=SEED,
            device="cpu",
        )
        model.learn(22)
        ok = bool(getattr(model.replay_buffer, "optimize_memory_usage", False)) and model._n_updates > 0
        return {"accepted": ok, "error": None if ok else "buffer not in optimize_memory_usage mode or no update"}
    except Exception as error:  # noqa: BLE001  (any failure is the answer)
        return {"accepted": False, "error": f"{type(error).__name__}: {error}"}


def bench_memory(budget: Budget) -> dict[str, Any]:
    """
    Replay buffer memory for 2·10^5 key-maze transitions (measured on ``budget.buffer_transitions`` and scaled
    linearly when smaller), with and without ``optimize_memory_usage``.

    :param budget: sizes of the run
    :return: the section of the results
    """
    scale = FULL_BUFFER_TRANSITIONS / budget.buffer_transitions
    rows = []
    for optimize in [False, True]:
        measured = buffer_memory(budget.buffer_transitions, optimize)
        rows.append(
            {
                **measured,
                "extrapolated": scale != 1.0,
                "nbytes_200k": int(measured["nbytes"] * scale),
                "resident_200k": int(measured["resident_after_fill"] * scale),
            }
        )
    return {
        "target_transitions": FULL_BUFFER_TRANSITIONS,
        "measured_transitions": budget.buffer_transitions,
        "note": (
            "measured at the full size"
            if scale == 1.0
            else f"measured on {budget.buffer_transitions} transitions and scaled x{scale:g} to {FULL_BUFFER_TRANSITIONS}"
        ),
        "rows": rows,
        "crar_optimize_memory_usage": crar_accepts_optimize_memory_usage(),
    }


# -- report -------------------------------------------------------------------------------------------------------------
def evaluate_targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """
    Check the README's targets (reported, not asserted), one entry per environment or model.

    :param results: every section
    :return: one entry per check with its value, threshold and verdict
    """
    checks: list[tuple[str, float, str, float, str]] = []
    crar_rows = [r for r in results["gradient_step"]["rows"] if r["algo"] == "CRAR" and r["loss_mode"] == "sum"]
    reference = [r for r in crar_rows if not r["options"]]
    for r in reference:
        if r["speedup_vs_baseline"] is not None:
            how = f"{r['env']}, {r['latent']}, vs {results['gradient_step']['baseline_commit']}"
            checks.append(("speedup", r["speedup_vs_baseline"], ">=", 2.5, how))
    for r in reference:
        if r["env"] == "CRAR/KeyMaze-v0":
            checks.append(("efficiency", r["efficiency"], ">=", 0.40, f"{r['env']}, {r['latent']}"))
    for r in reference:
        if r["latent"].startswith("vector"):
            checks.append(("step_ratio", r["ratio_to_dqn"], "<=", 1.5, f"{r['env']}, same encoder and Q head"))
    for r in results["planning"]["rows"]:
        if r["n_obs"] == 1 and r["depth"] == 3 and "vector" in r["model"]:
            checks.append(("planning_d3", r["batched_ratio_to_d0"], "<=", 2.0, f"{r['model']}, encode + plan"))
            if r["predict_ratio_to_d0"] is not None:
                checks.append(("planning_d3", r["predict_ratio_to_d0"], "<=", 2.0, f"{r['model']}, policy.predict"))
    crar_learn = next(r for r in results["throughput"]["learn"]["rows"] if r["algo"] == "CRAR")
    checks.append(("learn_overhead", crar_learn["outside_train_fraction"], "<=", 0.10, crar_learn["setting"]))
    guard = results["guard"]
    checks.append(("guard_cost", guard["fraction_of_step"], "<", 0.03, f"{guard['us_per_check']:.0f} µs per check, Catcher"))
    for r in results["planning"]["rows"]:
        if r["n_obs"] == 1 and r["depth"] == 6:
            checks.append(("batched_speedup_d6", r["speedup_batched_vs_recursive"], ">=", 10.0, r["model"]))
    plain = next(r for r in results["memory"]["rows"] if not r["optimize_memory_usage"])
    buffer_gib = max(plain["nbytes_200k"], plain["resident_200k"]) / GIB
    checks.append(("buffer_gib", buffer_gib, "<", 1.0, "max of nbytes and resident, optimize_memory_usage=False"))
    out = []
    for key, value, op, threshold, how in checks:
        passed = value <= threshold if op == "<=" else value >= threshold if op == ">=" else value < threshold
        entry = {"target": key, "description": TARGETS[key], "value": value, "op": op, "threshold": threshold, "how": how}
        out.append({**entry, "pass": bool(passed)})
    return out


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(results: dict[str, Any]) -> str:
    """
    The Markdown report.

    :param results: every section plus ``meta`` and ``targets``
    :return: the report
    """
    meta = results["meta"]
    machine = meta["machine"]
    lines = [
        "# sb3-crar benchmark" + (" (quick mode)" if meta["quick"] else ""),
        "",
        f"- Command: `{meta['command']}`",
        f"- Machine: {machine['cpu']}, {machine['cpu_count']} logical CPUs, {machine['memory_total']} RAM, "
        f"{machine['platform']}, load average at start {machine['load_average_at_start']}",
        f"- Python {machine['python']}, torch {machine['torch']}, stable-baselines3 {machine['stable_baselines3']}, "
        f"numpy {machine['numpy']}",
        f"- torch threads: {machine['torch_threads']}; device: cpu; seed {SEED}; wall time {meta['wall_time_s']:.1f} s",
        "",
        "## 1. Gradient step time (batch 32)",
        "",
        *markdown_table(results["gradient_step"]),
        "",
        f"Non-finite guard (`CRAR._check_finite`, one `isfinite` over the {results['guard']['terms']} loss terms): "
        f"{results['guard']['us_per_check']:.1f} µs per gradient step, {100 * results['guard']['fraction_of_step']:.2f} % "
        "of the catcher's step.",
    ]
    plan_section = results["planning"]
    lines += [
        "",
        "## 2. Planning latency per action (no_grad, branching: all actions at the root, 2 below)",
        "",
        f"Batched: {plan_section['batched']}; predict: {plan_section['predict']}; recursive: {plan_section['recursive']}. "
        f"Median of at least {plan_section['repeats']} call(s) (repeated for at least {plan_section['min_time_s']:g} s; "
        f"{plan_section['recursive_repeats']} for the recursive planner), divided by the number of observations. "
        "MFLOP: matrix products and convolutions of the batched planner per action (torch.utils.flop_counter, counted "
        "on one observation: the work is linear in the number of observations).",
        "",
        "| model | D | obs | batched ms | ×D=0 | MFLOP | FLOP ×D=0 | predict ms | ×D=0 | recursive ms | batched speed-up "
        "| same Q_plan |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in plan_section["rows"]:
        lines.append(
            f"| {r['model']} | {r['depth']} | {r['n_obs']} | {r['batched_ms_per_action']:.3f} | "
            f"{r['batched_ratio_to_d0']:.2f} | {r['mflop_per_action']:.2f} | {r['flop_ratio_to_d0']:.1f} | "
            f"{_fmt(r['predict_ms_per_action'], 3)} | {_fmt(r['predict_ratio_to_d0'])} | "
            f"{r['recursive_ms_per_action']:.3f} | {r['speedup_batched_vs_recursive']:.1f}× | "
            f"{'yes' if r['q_plan_agree'] else 'NO'} |"
        )
    thr = results["throughput"]
    lines += [
        "",
        "## 3. Throughput",
        "",
        f"Environments, random actions, median of {thr['env_rounds']} runs of {thr['env_steps']} steps:",
        "",
        "| env | steps / s |",
        "|---|---:|",
    ]
    lines += [f"| {r['env']} | {r['steps_per_s']:.0f} |" for r in thr["envs"]]
    learn = thr["learn"]
    lines += [
        "",
        f"`learn()`: {learn['timed_steps']} environment steps after `learning_starts={learn['learning_starts']}`, "
        "train_freq 1, one gradient step per environment step, epsilon-greedy acting:",
        "",
        "| algo | setting | env steps / s | time outside the gradient steps |",
        "|---|---|---:|---:|",
    ]
    lines += [
        f"| {r['algo']} | {r['setting']} | {r['steps_per_s']:.1f} | {100 * r['outside_train_fraction']:.1f} % |"
        for r in learn["rows"]
    ]
    mem = results["memory"]
    lines += [
        "",
        f"## 4. Replay buffer for {mem['target_transitions']} key-maze transitions (obs 1x48x48 uint8)",
        "",
        f"SB3 `ReplayBuffer`, {mem['note']}. Resident: RSS increase after filling every array with random data.",
        "",
        "| optimize_memory_usage | nbytes (GiB) | resident after construction (MiB, measured) | resident after fill (GiB) |",
        "|---|---:|---:|---:|",
    ]
    for r in mem["rows"]:
        lines.append(
            f"| {r['optimize_memory_usage']} | {r['nbytes_200k'] / GIB:.3f} | "
            f"{r['resident_after_construction'] / 2**20:.1f} | {r['resident_200k'] / GIB:.3f} |"
        )
    accepts = mem["crar_optimize_memory_usage"]
    lines += [
        "",
        "CRAR with `optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)`: "
        + ("accepted (tiny learn ran)." if accepts["accepted"] else f"NOT accepted: {accepts['error']}"),
        "",
        "## Targets",
        "",
        "Reported, not asserted."
        + (
            " Quick mode takes few samples, so its timings are noisy (more so on a loaded machine): quote a full run."
            if meta["quick"]
            else ""
        ),
        "",
        "| target | checked on | value | threshold | verdict |",
        "|---|---|---:|---:|---|",
    ]
    for t in results["targets"]:
        lines.append(
            f"| {t['description']} | {t['how']} | {t['value']:.3f} | {t['op']} {t['threshold']:g} | "
            f"{'PASS' if t['pass'] else 'MISS'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """
    Run every benchmark and write ``bench.json`` and ``bench.md``.

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: the results
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="CI-sized run (under a minute)")
    parser.add_argument(
        "--output-dir",
        type=Path,
        default=Path(__file__).resolve().parent / "results",
        help="where to write the results (default: benchmarks/results)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--profile", action="store_true", help="add where a step's time goes (torch.profiler)")
    parser.add_argument("--baseline", help="a commit of this repository to time side by side, e.g. ed6c3d9")
    args = parser.parse_args(argv)
    argv_used = sys.argv[1:] if argv is None else argv

    start = time.perf_counter()
    th.set_num_threads(args.threads)
    th.manual_seed(SEED)
    np.random.seed(SEED)
    budget = QUICK if args.quick else FULL
    results: dict[str, Any] = {
        "meta": {
            "command": shlex.join(["python", sys.argv[0] if argv is None else "benchmarks/bench.py", *argv_used]),
            "python_executable": sys.executable,
            "quick": args.quick,
            "threads": args.threads,
            "seed": SEED,
            "budget": budget.__dict__,
            "machine": machine_description(),
        }
    }
    sections: list[tuple[str, Callable[[Budget], dict[str, Any]]]] = [
        ("memory", bench_memory),
        ("gradient_step", partial(bench_steps, baseline=args.baseline, threads=args.threads, breakdown=args.profile)),
        ("guard", lambda _: guard_cost(results["gradient_step"])),
        ("planning", bench_planning),
        ("throughput", bench_throughput),
    ]
    for name, bench in sections:
        section_start = time.perf_counter()
        results[name] = bench(budget)
        results[name]["wall_time_s"] = time.perf_counter() - section_start
        print(f"[bench] {name}: {results[name]['wall_time_s']:.1f} s", flush=True)
    results["targets"] = evaluate_targets(results)
    results["meta"]["wall_time_s"] = time.perf_counter() - start

    args.output_dir.mkdir(parents=True, exist_ok=True)
    (args.output_dir / "bench.json").write_text(json.dumps(results, indent=2) + "\n")
    report = markdown(results)
    (args.output_dir / "bench.md").write_text(report)
    print(report)
    return results


if __name__ == "__main__":
    main()
