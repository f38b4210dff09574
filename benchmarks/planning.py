"""
Planning latency per action: the batched planner (``policy.encode`` then :func:`sb3_crar.planning.plan`) at depth
D = 0, 1, 3, 6 with the default branching (all actions at the root, 2 below) for 1 and 16 observations at once,
against the recursive reference planner (:func:`sb3_crar._reference.reference_plan`: node by node, one head call per
node and action, each Q̂^d recomputed from the root), and ``policy.predict``.
"""

from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from benchmarks.helpers import SEED, Budget, count_flops, fmt, median_ms, repeat, table, timed
from sb3_crar import CRAR
from sb3_crar._reference import reference_plan
from sb3_crar.planning import plan, resolve_branching
from sb3_crar.policies import CRARPolicy

PLANNING_DEPTHS = [0, 1, 3, 6]
PLANNING_BATCHES = [1, 16]
#: The timed calls of each configuration are spread over this many rounds, every depth in each round.
PLANNING_ROUNDS = 5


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
    Act with the recursive reference planner: encode, then :func:`sb3_crar._reference.reference_plan`.

    :param policy: the CRAR policy
    :param obs: raw observations (uint8 tensor)
    :param branching: actions expanded per tree level
    :return: Q_plan^D
    """
    return reference_plan(policy, policy.encode(obs), branching)[1]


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


def bench_planning(budget: Budget, device: str = "cpu") -> dict[str, Any]:
    """
    Latency per action of the batched and the recursive planners (and of ``policy.predict``), per depth and batch.

    :param budget: sizes of the run
    :param device: the models' device (the observations are put there before the timed calls)
    :return: the section of the results
    """
    models = [
        ("KeyMaze structured 3x8x8", "CRAR/KeyMaze-v0", dict(latent_channels=3)),
        ("Catcher vector 3", "CRAR/Catcher-v0", dict(latent_dim=3)),
    ]
    rows = []
    for name, env_id, kwargs in models:
        th.manual_seed(SEED)
        model = CRAR("CnnPolicy", env_id, learning_starts=0, buffer_size=10, policy_kwargs=kwargs, seed=SEED, device=device)
        policy = model.policy
        policy.set_training_mode(False)
        all_obs = planning_observations(env_id, max(PLANNING_BATCHES))
        recursive_cache: dict[tuple[int, int], tuple[float, th.Tensor]] = {}
        flops_per_action: dict[int, float] = {}
        for n_obs in sorted(PLANNING_BATCHES):
            obs_np = all_obs[:n_obs]
            obs = th.as_tensor(obs_np, device=policy.device)
            n_rec = min(n_obs, budget.recursive_max_obs)
            # Warm-up, FLOPs and the recursive planner, depth by depth; then the timed calls of every depth
            # interleaved round by round, so that a change of the machine's load reaches all depths alike.
            acts: dict[int, Any] = {}
            q_batched_of: dict[int, th.Tensor] = {}
            for depth in PLANNING_DEPTHS:
                branching = resolve_branching(None, depth, policy.n_actions)
                model.planning_depth = depth
                with th.no_grad():
                    acts[depth] = partial(batched_act, policy, obs, branching)
                    if depth not in flops_per_action:  # counted on the smallest batch: the work is linear in it
                        flops_per_action[depth] = count_flops(acts[depth])[0] / n_obs
                    q_batched_of[depth] = acts[depth]()  # warm-up, and compared with the recursive planner
                    if budget.measure_predict:
                        policy.predict(obs_np, deterministic=True)
                    if (n_rec, depth) not in recursive_cache:
                        act = partial(recursive_act, policy, obs[:n_rec], branching)
                        runs = [timed(act) for _ in range(max(budget.recursive_repeats, 1))]
                        recursive_cache[(n_rec, depth)] = (median_ms([t for t, _ in runs], n_rec), runs[0][1])
            samples: dict[tuple[str, int], list[float]] = {}
            per_round = (max(1, -(-budget.plan_repeats // PLANNING_ROUNDS)), budget.plan_min_time_s / PLANNING_ROUNDS)
            for _ in range(PLANNING_ROUNDS):
                for depth in PLANNING_DEPTHS:
                    model.planning_depth = depth
                    with th.no_grad():
                        samples.setdefault(("batched", depth), []).extend(repeat(acts[depth], *per_round))
                        if budget.measure_predict:
                            predict_fn = partial(policy.predict, obs_np, deterministic=True)
                            samples.setdefault(("predict", depth), []).extend(repeat(predict_fn, *per_round))
            d0: dict[str, float] = {}
            for depth in PLANNING_DEPTHS:
                branching = resolve_branching(None, depth, policy.n_actions)
                q_batched = q_batched_of[depth]
                ms: dict[str, float | None] = {"batched": median_ms(samples[("batched", depth)], n_obs), "predict": None}
                if budget.measure_predict:
                    ms["predict"] = median_ms(samples[("predict", depth)], n_obs)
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
                        "device": str(policy.device),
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
        "device": device,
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
        "rounds": PLANNING_ROUNDS,
        "min_time_s": budget.plan_min_time_s,
        "recursive_repeats": budget.recursive_repeats,
        "rows": rows,
    }


def markdown_planning(section: dict[str, Any]) -> list[str]:
    """
    The planning section of the report.

    :param section: what :func:`bench_planning` returned
    :return: Markdown lines
    """
    lines = [
        "## 2. Planning latency per action (no_grad, branching: all actions at the root, 2 below)",
        "",
        f"Batched: {section['batched']}; predict: {section['predict']}; recursive: {section['recursive']}. "
        f"Median of at least {section['repeats']} call(s) (repeated for at least {section['min_time_s']:g} s; "
        f"spread over {section.get('rounds', 1)} rounds, every depth in each round; "
        f"{section['recursive_repeats']} for the recursive planner), divided by the number of observations. "
        "MFLOP: matrix products and convolutions of the batched planner per action (torch.utils.flop_counter, counted "
        "on one observation: the work is linear in the number of observations).",
        "",
    ]
    columns = [("model", "l"), ("D", "r"), ("obs", "r"), ("batched ms", "r"), ("×D=0", "r"), ("MFLOP", "r")]
    columns += [("FLOP ×D=0", "r"), ("predict ms", "r"), ("×D=0", "r"), ("recursive ms", "r"), ("batched speed-up", "r")]
    columns += [("same Q_plan", "l")]
    rows = [
        [
            r["model"],
            str(r["depth"]),
            str(r["n_obs"]),
            f"{r['batched_ms_per_action']:.3f}",
            f"{r['batched_ratio_to_d0']:.2f}",
            f"{r['mflop_per_action']:.2f}",
            f"{r['flop_ratio_to_d0']:.1f}",
            fmt(r["predict_ms_per_action"], 3),
            fmt(r["predict_ratio_to_d0"]),
            f"{r['recursive_ms_per_action']:.3f}",
            f"{r['speedup_batched_vs_recursive']:.1f}×",
            "yes" if r["q_plan_agree"] else "NO",
        ]
        for r in section["rows"]
    ]
    return lines + table(columns, rows)
