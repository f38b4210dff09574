"""
The paper's simple-maze experiment: 5000 random transitions, no reward, a 2-D abstract state.

Collects 10 episodes of 500 random steps starting at the doorway, then trains offline (no environment step) for
each variant and measures how well the 2-D abstract states keep the maze's layout:

- ``crar``: every loss (the reward, discount and Q losses are trivial here: r = 0 everywhere);
- ``interpretability``: plus L_interpr with v(a0) = [1, 0] (action 0 moves the first feature up), α_interpr = α/2;
- ``no_Ld``: without the representation loss L_d (L_d1, L'_d1, L_d2 weights 0): the paper reports a collapse;
- ``autoencoder``: without L_d but with an auto-encoder (reconstruction) loss in its place (a decoder from the
  abstract state back to the image): the paper's appendix reports that this does not keep the states apart either.

For each variant: trustworthiness of the abstract states against the true grid coordinates, the accuracy of the
predicted transitions (nearest encoded state = the true next state), the spread (collapse measure), and a figure.
Results in ``results/simple_maze[_quick]/``.

    python examples/simple_maze.py            # 100k gradient steps per variant, the paper's length
    python examples/simple_maze.py --quick    # 3000 gradient steps per variant
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_crar import CRAR
from sb3_crar.metrics import encode_observations, predicted_next_states, spread, transition_accuracy, trustworthiness
from sb3_crar.offline import collect_random_transitions
from sb3_crar.plotting import save_abstract_state_figure

NO_LD = {"random_pairs": 0.0, "successive_pairs": 0.0, "ball": 0.0}
VARIANTS: dict[str, dict] = {
    "crar": {},
    "interpretability": {"interpretability_directions": {0: [1.0, 0.0]}, "loss_weights": {"interpretability": 0.5}},
    "no_Ld": {"loss_weights": NO_LD},
    "autoencoder": {"loss_weights": {**NO_LD, "reconstruction": 1.0}},
}


def make_model(seed: int, buffer_size: int, **kwargs: Any) -> CRAR:
    """
    CRAR with the paper's simple-maze settings (appendix): a 2-D abstract state, learning rate 5e-4 decreased by 10 %
    every 2000 gradient steps, batch 32, on ``CRAR/SimpleMaze-v0`` (500-step episodes from the doorway).

    :param seed: seed of the agent and of its environment
    :param buffer_size: replay buffer size (the dataset's number of transitions)
    :param kwargs: further CRAR arguments (e.g. ``loss_weights``)
    :return: the agent
    """
    env = make_vec_env("CRAR/SimpleMaze-v0", n_envs=1, seed=seed, env_kwargs=dict(max_episode_steps=500))
    return CRAR(
        "CnnPolicy",
        env,
        buffer_size=buffer_size,
        learning_rate=5e-4,
        lr_decay_factor=0.9,
        lr_decay_interval=2000,
        batch_size=32,
        policy_kwargs=dict(latent_dim=2),
        seed=seed,
        **kwargs,
    )


def true_transitions(env: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """
    Every reachable state and, for each action, the index of its true next state.

    :param env: the unwrapped SimpleMazeEnv
    :return: observations ``(N, 1, 48, 48)``, true coordinates ``(N, 2)``, next-state indices ``(N, n_actions)``,
        region labels
    """
    observations, states = env.enumerate_states()
    index = {tuple(s): i for i, s in enumerate(states.tolist())}
    next_index = np.zeros((len(states), env.action_space.n), dtype=int)
    for i, state in enumerate(states.tolist()):
        for action in range(env.action_space.n):
            env.set_state(tuple(state))
            _, _, _, _, info = env.step(action)
            next_index[i, action] = index[tuple(info["agent_pos"])]
    labels = [env.region(r, c) for r, c in states.tolist()]
    return observations, states, next_index, labels


def evaluate(model: CRAR, observations: np.ndarray, states: np.ndarray, next_index: np.ndarray) -> dict[str, float]:
    x = encode_observations(model.policy, observations)
    predicted = np.concatenate([predicted_next_states(model.policy, observations, a) for a in range(next_index.shape[1])])
    return {
        "trustworthiness": trustworthiness(x, states),
        "transition_accuracy": transition_accuracy(predicted, x, next_index.T.reshape(-1)),
        "spread": spread(x),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gradient-steps", type=int, default=100_000)
    parser.add_argument("--transitions", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument(
        "--stop-gradient-next", action="store_true", help="e(s') without gradient in L_tau and L'_d1 (beyond the paper)"
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--quick", action="store_true", help="3000 gradient steps per variant")
    parser.add_argument("--output-dir", default=None)
    args = parser.parse_args()
    if args.quick:
        args.gradient_steps = 3000
    out = Path(args.output_dir or ("results/simple_maze_quick" if args.quick else "results/simple_maze"))
    out.mkdir(parents=True, exist_ok=True)
    if args.threads > 0:
        th.set_num_threads(args.threads)

    results: dict = {
        "command": "python examples/simple_maze.py"
        + (" --quick" if args.quick else f" --gradient-steps {args.gradient_steps}"),
        "argv": [Path(sys.executable).name, *sys.argv],
        "seed": args.seed,
        "stop_gradient_next": args.stop_gradient_next,
        "transitions": args.transitions,
        "gradient_steps": args.gradient_steps,
        "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip(),
        "variants": {},
    }
    dataset = out / "dataset.pkl"
    for name in args.variants:
        extra = VARIANTS[name]
        model = make_model(args.seed, args.transitions, stop_gradient_next=args.stop_gradient_next, **extra)
        env = model.get_env()
        if dataset.exists():
            model.load_replay_buffer(dataset)
        else:
            collect_random_transitions(model, args.transitions)
            model.save_replay_buffer(dataset)
        assert isinstance(env, DummyVecEnv)
        maze = env.envs[0].unwrapped
        observations, states, next_index, labels = true_transitions(maze)
        start = time.perf_counter()
        model.learn_offline(args.gradient_steps)
        seconds = time.perf_counter() - start
        metrics = evaluate(model, observations, states, next_index)
        figure = save_abstract_state_figure(
            out / f"{name}.png", model.policy, observations, labels, title=f"simple maze, {name}, {args.gradient_steps} steps"
        )
        results["variants"][name] = {**metrics, "train_wall_seconds": round(seconds, 1), "figure": str(figure)}
        print(name, {k: round(v, 3) for k, v in metrics.items()}, f"{seconds:.0f} s", flush=True)
    dataset.unlink()
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
