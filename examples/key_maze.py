"""
The paper's key-maze (distribution of labyrinths) experiment, offline: 2x10^5 random transitions, then training
with no environment step, scored on held-out mazes with several planning depths and two baselines.

- ``crar``: every loss, a structured 3x8x8 abstract state, β = 1 (with the reference code's β = lr/5 a user
  reported that the agent never learned); scored at planning depths D = 0, 1, 3, 6 (all actions at the root, the
  2 best below), and as the pure model-based baseline (same tree, random branches, constant leaf value: no Q);
- ``ddqn``: the same encoder and Q head trained with L_mf alone, acting greedily.

Every ``--eval-freq`` gradient steps ("epoch") each policy plays 200 test steps (50-step episodes, 90 % planned
actions and 10 % random) on a fixed seeded set of test mazes never seen in training; the score of an epoch is the
mean return of its episodes. Results in ``results/key_maze[_quick]/``: ``results.json`` and ``scores.png``.

    python examples/key_maze.py --seeds 0 1 2     # 100k gradient steps per seed (hours on 2 cores)
    python examples/key_maze.py --quick           # 3000 gradient steps, 1 seed
"""

import argparse
import json
import subprocess
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import gymnasium as gym  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from sb3_crar import CRAR  # noqa: E402
from sb3_crar.offline import collect_random_transitions  # noqa: E402
from sb3_crar.planning import plan, resolve_branching  # noqa: E402

TEST_SEED = 10_000
DEPTHS = (0, 1, 3, 6)
MODEL_BASED_DEPTH = 3
DDQN_WEIGHTS = {"reward": 0.0, "discount": 0.0, "transition": 0.0, "random_pairs": 0.0, "successive_pairs": 0.0, "ball": 0.0}


def score(model: CRAR, depth: int, model_based: bool, n_steps: int = 200, epsilon: float = 0.1, seed: int = 0) -> float:
    """
    Mean episode return over ``n_steps`` test steps on the held-out mazes (the same mazes at every call).

    :param model: the agent
    :param depth: planning depth D
    :param model_based: act with the pure model-based planner (random branches, no Q)
    :param n_steps: test steps
    :param epsilon: probability of a random action
    :param seed: seed of the random actions and branches
    :return: the mean return of the episodes played (the last one may be cut by ``n_steps``)
    """
    env = gym.make("CRAR/KeyMaze-v0", max_episode_steps=50)
    assert isinstance(env.action_space, gym.spaces.Discrete)
    rng = np.random.default_rng(seed)
    generator = th.Generator().manual_seed(seed)
    branching = resolve_branching(None, depth, int(env.action_space.n))
    obs, _ = env.reset(seed=TEST_SEED)
    returns, episode_return = [], 0.0
    for _ in range(n_steps):
        if rng.random() < epsilon:
            action = int(rng.integers(env.action_space.n))
        else:
            with th.no_grad():
                x = model.policy.encode(th.as_tensor(obs[None], device=model.device))
                actions, _ = plan(model.policy, x, branching, model_based_only=model_based, generator=generator)
            action = int(actions[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        episode_return += float(reward)
        if terminated or truncated:
            returns.append(episode_return)
            episode_return = 0.0
            obs, _ = env.reset()
    if not returns or episode_return != 0.0:
        returns.append(episode_return)
    return float(np.mean(returns))


class ScoreCallback(BaseCallback):
    """
    Score the agent every ``eval_freq`` gradient steps with each ``(name, depth, model_based)`` policy.

    :param eval_freq: gradient steps between two scores
    :param policies: the policies to score
    :param history: receives ``{"gradient_steps": k, name: score, ...}`` rows
    :param n_steps: test steps per score
    """

    def __init__(self, eval_freq: int, policies: list[tuple[str, int, bool]], history: list[dict], n_steps: int = 200):
        super().__init__()
        self.eval_freq = eval_freq
        self.n_steps = n_steps
        self.policies = policies
        self.history = history

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            model = self.model
            assert isinstance(model, CRAR)
            row: dict = {"gradient_steps": self.n_calls}
            for name, depth, model_based in self.policies:
                row[name] = score(model, depth, model_based, n_steps=self.n_steps, seed=self.n_calls)
                self.logger.record(f"eval/score_{name}", row[name])
            self.history.append(row)
            print(" ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
        return True


def make_model(kind: str, seed: int, buffer_size: int) -> CRAR:
    """The CRAR agent or the DDQN-only baseline, with the paper's key-maze settings."""
    return CRAR(
        "CnnPolicy",
        make_vec_env("CRAR/KeyMaze-v0", n_envs=1, seed=seed, env_kwargs=dict(max_episode_steps=None)),
        buffer_size=buffer_size,
        learning_rate=5e-4,
        batch_size=32,
        gamma=0.9,
        target_update_interval=1000,
        loss_weights={"successive_pairs": 1.0} if kind == "crar" else DDQN_WEIGHTS,
        planning_depth=0,
        policy_kwargs=dict(latent_channels=3),
        seed=seed,
    )


def running_mean(values: list[float], window: int = 10) -> list[float]:
    return [float(np.mean(values[max(0, i - window + 1) : i + 1])) for i in range(len(values))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gradient-steps", type=int, default=100_000)
    parser.add_argument("--transitions", type=int, default=200_000)
    parser.add_argument("--eval-freq", type=int, default=2000)
    parser.add_argument("--eval-steps", type=int, default=200, help="test steps per score (the paper: 200)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--quick", action="store_true", help="3000 gradient steps, scored every 1000")
    parser.add_argument("--output-dir", default=None)
    args = parser.parse_args()
    if args.quick:
        args.gradient_steps, args.eval_freq = 3000, 1000
    if args.threads > 0:
        th.set_num_threads(args.threads)
    out = Path(args.output_dir or ("results/key_maze_quick" if args.quick else "results/key_maze"))
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    crar_policies = [(f"crar_D{d}", d, False) for d in DEPTHS] + [
        (f"model_based_D{MODEL_BASED_DEPTH}", MODEL_BASED_DEPTH, True)
    ]
    runs: dict = {}
    for seed in args.seeds:
        for kind, policies in (("crar", crar_policies), ("ddqn", [("ddqn", 0, False)])):
            model = make_model(kind, seed, args.transitions)
            start = time.perf_counter()
            collect_random_transitions(model, args.transitions)  # a new maze only once all its keys are taken
            history: list[dict] = []
            model.learn_offline(
                args.gradient_steps, callback=ScoreCallback(args.eval_freq, policies, history, args.eval_steps)
            )
            runs[f"{kind}_seed{seed}"] = {"history": history, "wall_seconds": round(time.perf_counter() - start, 1)}
            model.save(out / f"{kind}_seed{seed}.zip")  # the trained agent, e.g. for examples/transfer.py
    names = [name for name, _, _ in crar_policies] + ["ddqn"]
    summary = {}
    for name in names:
        curves = [[row[name] for row in run["history"]] for run in runs.values() if name in run["history"][0]]
        smoothed = np.array([running_mean(c) for c in curves])
        summary[name] = {"final_running_mean": float(smoothed[:, -1].mean()), "std_over_seeds": float(smoothed[:, -1].std())}
    results = {
        "command": "python examples/key_maze.py"
        + (" --quick" if args.quick else f" --gradient-steps {args.gradient_steps} --seeds {' '.join(map(str, args.seeds))}"),
        "seeds": args.seeds,
        "transitions": args.transitions,
        "gradient_steps": args.gradient_steps,
        "eval_freq": args.eval_freq,
        "eval_steps": args.eval_steps,
        "commit": commit,
        "summary": summary,
        "runs": runs,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, name in enumerate(names):
        curves = [running_mean([row[name] for row in run["history"]]) for run in runs.values() if name in run["history"][0]]
        steps = [row["gradient_steps"] for row in next(r for r in runs.values() if name in r["history"][0])["history"]]
        mean, std = np.mean(curves, axis=0), np.std(curves, axis=0)
        ax.plot(steps, mean, label=name, color=f"C{i}")
        ax.fill_between(steps, mean - std, mean + std, color=f"C{i}", alpha=0.2)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("score on held-out mazes (running mean over 10 epochs)")
    ax.set_title(f"key maze, {len(args.seeds)} seed(s), {args.transitions} random transitions")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "scores.png", dpi=110)
    for name, row in summary.items():
        print(f"{name}: {row['final_running_mean']:.3f} ± {row['std_over_seeds']:.3f}")


if __name__ == "__main__":
    main()
