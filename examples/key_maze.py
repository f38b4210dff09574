"""
The paper's key-maze (distribution of labyrinths) experiment, offline (section "Meta-learning" and Fig. 8): 2×10^5
random transitions, then training with no environment step, scored on mazes never seen in training.

- ``crar``: every loss, a structured 3×8×8 abstract state, β = 1 (with the reference code's β = lr/5 a user
  reported that the agent never learned); scored at planning depths D = 0, 1, 3, 6 (all actions at the root, the
  2 best below), and as the pure model-based baseline (same tree, random branches, constant leaf value: no Q);
- ``ddqn``: the same encoder and Q head trained with L_mf alone, acting greedily.

Two scoring protocols:

- the paper's: every ``--eval-freq`` gradient steps (an "epoch") each policy plays ``--eval-steps`` test steps
  (50-step episodes, 90 % planned actions, 10 % random) from the same seeded sequence of held-out mazes; the score of
  an epoch is the mean return of its episodes, and the paper reports a running mean over 10 epochs;
- a low-variance one, at the end: one 50-step episode on each of ``--final-mazes`` fixed held-out mazes (ε = 0.1),
  all mazes played at once (one batched planner call per step).

At the end it also measures, state by state on 20 training and 20 held-out mazes, how often each policy's action
brings the agent closer to a key (:func:`examples.key_maze_diagnostics.diagnose`).

One process per (agent, seed): each writes ``<output-dir>/runs/<kind>_seed<k>.json`` when it ends (with the command
line, the commit at launch and the machine), so seeds can be added run by run; :mod:`examples.key_maze_summary`
computes the statistics over whatever seeds are present::

    python -m examples.key_maze --kind crar --seed 0 --gradient-steps 20000   # one run
    python -m examples.key_maze_summary results/key_maze                      # intervals over the seeds present
    python -m examples.key_maze --quick                                       # 3000 gradient steps, both agents
    python -m examples.key_maze --random-walk --seed 0 1 2 3 4                # a random policy's scores, no training

The default length is the paper's: 250 epochs of 2000 gradient steps.
"""

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from examples import agents
from examples.agents import TEST_SEED
from examples.cli import add_common_arguments, set_threads
from examples.key_maze_diagnostics import diagnose
from examples.records import run_metadata, write_json
from sb3_crar import CRAR
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import KEY_MAZE
from sb3_crar.planning import plan, resolve_branching

DEPTHS = (0, 1, 3, 6)
MODEL_BASED_DEPTH = 3
PAPER_EPOCHS = KEY_MAZE.run["epochs"]  # the paper's settings: sb3_crar.paper
EPOCH = KEY_MAZE.run["epoch_gradient_steps"]
EPISODE_STEPS = KEY_MAZE.run["test_episode_steps"]
DDQN_WEIGHTS = {"reward": 0.0, "discount": 0.0, "transition": 0.0, "random_pairs": 0.0, "successive_pairs": 0.0, "ball": 0.0}


def policies_of(kind: str) -> list[tuple[str, int, bool]]:
    """
    The ``(name, depth, model_based)`` policies scored for an agent kind.

    :param kind: ``"crar"`` or ``"ddqn"``
    :return: the policies
    """
    if kind == "ddqn":
        return [("ddqn", 0, False)]
    return [(f"crar_D{d}", d, False) for d in DEPTHS] + [(f"model_based_D{MODEL_BASED_DEPTH}", MODEL_BASED_DEPTH, True)]


def act(model: CRAR, obs: np.ndarray, depth: int, model_based: bool, generator: th.Generator) -> np.ndarray:
    """
    Planned actions for a batch of observations (greedy in Q at D = 0).

    :param model: the agent
    :param obs: observations ``(n, 1, 48, 48)``
    :param depth: planning depth D
    :param model_based: the pure model-based planner (random branches, no Q)
    :param generator: random generator of the model-based planner's branches
    :return: actions ``(n,)``
    """
    with th.no_grad():
        x = model.policy.encode(th.as_tensor(obs, device=model.device))
        actions, _ = plan(
            model.policy, x, resolve_branching(None, depth, 4), model_based_only=model_based, generator=generator
        )
    return actions.cpu().numpy()


def score(model: CRAR | None, depth: int, model_based: bool, n_steps: int = 200, epsilon: float = 0.1, seed: int = 0) -> float:
    """
    The paper's protocol: the mean episode return over ``n_steps`` test steps on the held-out mazes (the same maze
    sequence at every call).

    :param model: the agent, or None for a uniformly random policy (every action random)
    :param depth: planning depth D
    :param model_based: act with the pure model-based planner (random branches, no Q)
    :param n_steps: test steps
    :param epsilon: probability of a random action
    :param seed: seed of the random actions and branches
    :return: the mean return of the episodes played (the last one may be cut by ``n_steps``)
    """
    env = gym.make("CRAR/KeyMaze-v0", max_episode_steps=EPISODE_STEPS)
    rng = np.random.default_rng(seed)
    generator = th.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=TEST_SEED)
    returns, episode_return = [], 0.0
    for _ in range(n_steps):
        random_action = rng.random() < epsilon
        if model is None or random_action:
            action = int(rng.integers(4))
        else:
            action = int(act(model, obs[None], depth, model_based, generator)[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        episode_return += float(reward)
        if terminated or truncated:
            returns.append(episode_return)
            episode_return = 0.0
            obs, _ = env.reset()
    if not returns or episode_return != 0.0:
        returns.append(episode_return)
    return float(np.mean(returns))


def score_mazes(
    model: CRAR | None, depth: int, model_based: bool, n_mazes: int = 100, epsilon: float = 0.1, seed: int = 0
) -> float:
    """
    The low-variance protocol: the mean return of one 50-step episode on each of ``n_mazes`` fixed held-out mazes
    (maze ``i`` is the first maze of ``reset(seed=TEST_SEED + i)``), the mazes played side by side.

    :param model: the agent, or None for a uniformly random policy (every action random)
    :param depth: planning depth D
    :param model_based: act with the pure model-based planner
    :param n_mazes: number of mazes
    :param epsilon: probability of a random action
    :param seed: seed of the random actions and branches
    :return: the mean return
    """
    envs = [gym.make("CRAR/KeyMaze-v0", max_episode_steps=EPISODE_STEPS) for _ in range(n_mazes)]
    obs = np.stack([env.reset(seed=TEST_SEED + i)[0] for i, env in enumerate(envs)])
    rng = np.random.default_rng(seed)
    generator = th.Generator().manual_seed(seed)
    returns = np.zeros(n_mazes)
    active = np.ones(n_mazes, dtype=bool)
    while active.any():
        index = np.flatnonzero(active)
        actions = np.zeros(len(index), dtype=np.int64)
        if model is not None:
            actions = act(model, obs[index], depth, model_based, generator)
        random = (rng.random(len(index)) < epsilon) | (model is None)
        actions[random] = rng.integers(4, size=int(random.sum()))
        for i, action in zip(index, actions, strict=True):
            obs[i], reward, terminated, truncated, _ = envs[i].step(int(action))
            returns[i] += float(reward)
            active[i] = not (terminated or truncated)
    return float(returns.mean())


class ScoreCallback(BaseCallback):
    """
    Score the agent with the paper's protocol every ``eval_freq`` gradient steps, with each policy.

    :param eval_freq: gradient steps between two scores
    :param policies: the ``(name, depth, model_based)`` policies to score
    :param history: receives ``{"gradient_steps": k, name: score, ...}`` rows
    :param n_steps: test steps per score
    """

    def __init__(self, eval_freq: int, policies: list[tuple[str, int, bool]], history: list[dict], n_steps: int = 200):
        super().__init__()
        self.eval_freq = eval_freq
        self.n_steps = n_steps
        self.policies = policies
        self.history = history
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            model = self.model
            assert isinstance(model, CRAR)
            row: dict = {"gradient_steps": self.n_calls}
            for name, depth, model_based in self.policies:
                row[name] = score(model, depth, model_based, n_steps=self.n_steps, seed=self.n_calls)
                self.logger.record(f"eval/score_{name}", row[name])
            self.history.append(row)
            elapsed = time.perf_counter() - self.start
            scores = " ".join(f"{k}={v:.2f}" for k, v in row.items() if k != "gradient_steps")
            print(f"step {self.n_calls} ({elapsed:.0f} s) {scores}", flush=True)
        return True


def make_model(kind: str, seed: int, buffer_size: int) -> CRAR:
    """
    The CRAR agent or the DDQN-only baseline, with the paper's key-maze settings (``sb3_crar.paper.KEY_MAZE``).

    :param kind: ``"crar"`` or ``"ddqn"``
    :param seed: the run's seed
    :param buffer_size: replay buffer size (the number of random transitions)
    :return: the agent, its buffer empty
    """
    loss_weights = {} if kind == "crar" else DDQN_WEIGHTS  # updates the paper's weights (β = 1)
    return agents.make_model(KEY_MAZE, seed, buffer_size, planning_depth=0, loss_weights=loss_weights)


def run(kind: str, seed: int, args: argparse.Namespace) -> dict:
    """
    Collect the data, train one agent, score it; write its result file.

    :param kind: ``"crar"`` or ``"ddqn"``
    :param seed: the run's seed
    :param args: the command-line settings
    :return: the result
    """
    meta = run_metadata()
    start = time.perf_counter()
    model = make_model(kind, seed, args.transitions)
    collect_random_transitions(model, args.transitions)  # a new maze only once all its keys are taken
    policies = policies_of(kind)
    history: list[dict] = []
    model.learn_offline(args.gradient_steps, callback=ScoreCallback(args.eval_freq, policies, history, args.eval_steps))
    final = {name: score_mazes(model, depth, mb, n_mazes=args.final_mazes, seed=seed) for name, depth, mb in policies}
    diagnostics = {
        "training_mazes": diagnose(model, seed, args.diagnostic_mazes, with_model=kind == "crar"),
        "held_out_mazes": diagnose(model, TEST_SEED, args.diagnostic_mazes, with_model=kind == "crar"),
    }
    meta["wall_seconds"] = round(time.perf_counter() - start, 1)
    result = {
        "experiment": "key_maze",
        "kind": kind,
        "seed": seed,
        "meta": meta,
        "settings": {
            "gradient_steps": args.gradient_steps,
            "eval_freq": args.eval_freq,
            "eval_steps": args.eval_steps,
            "final_mazes": args.final_mazes,
            "diagnostic_mazes": args.diagnostic_mazes,
            "transitions": args.transitions,
            "paper_epochs": PAPER_EPOCHS,
            "fraction_of_paper": args.gradient_steps / (PAPER_EPOCHS * EPOCH),
        },
        "history": history,
        "final": final,
        "diagnostics": diagnostics,
    }
    write_json(args.output_dir / "runs" / f"{kind}_seed{seed}.json", result)
    if args.save_agents:
        model.save(args.output_dir / "agents" / f"{kind}_seed{seed}.zip")
    print(f"{kind} seed {seed}: final {final} ({meta['wall_seconds']:.0f} s)", flush=True)
    return result


def random_walk(seeds: list[int], n_mazes: int, n_steps: int, epochs: int) -> dict[str, Any]:
    """
    The scores of a uniformly random policy under both protocols, the floor against which the agents' scores read:
    per seed, the low-variance protocol on the same ``n_mazes`` held-out mazes as the agents, and the paper's protocol
    averaged over ``epochs`` scores of ``n_steps`` test steps (the 10-epoch running mean's window), epoch ``k`` of seed
    ``s`` drawing its actions with seed ``s * epochs + k`` (every score replays the same maze sequence, as the agents'
    scores do; only the actions differ).

    :param seeds: seeds of the random actions
    :param n_mazes: held-out mazes of the low-variance protocol
    :param n_steps: test steps of one paper-protocol score
    :param epochs: paper-protocol scores averaged per seed
    :return: ``{"final_score": [per seed], "paper_score": [per seed], ...}``
    """
    final = [score_mazes(None, 0, False, n_mazes=n_mazes, epsilon=1.0, seed=seed) for seed in seeds]
    paper = [
        float(np.mean([score(None, 0, False, n_steps=n_steps, epsilon=1.0, seed=seed * epochs + k) for k in range(epochs)]))
        for seed in seeds
    ]
    return {
        "seeds": seeds,
        "final_mazes": n_mazes,
        "eval_steps": n_steps,
        "epochs": epochs,
        "final_score": final,
        "paper_score": paper,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kind", nargs="+", choices=["crar", "ddqn"], default=["crar", "ddqn"], help="agents to train")
    parser.add_argument("--seed", type=int, nargs="+", default=[0], help="seeds (one result file per agent and seed)")
    parser.add_argument("--gradient-steps", type=int, default=PAPER_EPOCHS * EPOCH, help="default: the paper's 250 epochs")
    parser.add_argument(
        "--transitions", type=int, default=KEY_MAZE.run["transitions"], help="random transitions (the paper: 2x10^5)"
    )
    parser.add_argument("--eval-freq", type=int, default=EPOCH, help="gradient steps per epoch (the paper: 2000)")
    parser.add_argument(
        "--eval-steps", type=int, default=KEY_MAZE.run["test_steps"], help="test steps per epoch score (the paper: 200)"
    )
    parser.add_argument("--final-mazes", type=int, default=100, help="held-out mazes of the low-variance protocol")
    parser.add_argument("--diagnostic-mazes", type=int, default=20, help="mazes per set of the per-state diagnostic")
    parser.add_argument("--save-agents", action="store_true", help="also save each trained agent (<output-dir>/agents/)")
    parser.add_argument("--quick", action="store_true", help="3000 gradient steps scored every 1000, 20 final mazes")
    parser.add_argument(
        "--random-walk",
        action="store_true",
        help="only score a uniformly random policy under both protocols (no training), one score per --seed, "
        "written to <output-dir>/random_walk.json",
    )
    add_common_arguments(parser, "results/key_maze")
    args = parser.parse_args()
    set_threads(args.threads)
    if args.random_walk:
        start, meta = time.perf_counter(), run_metadata()
        walk = random_walk(args.seed, args.final_mazes, args.eval_steps, epochs=10)
        meta["wall_seconds"] = round(time.perf_counter() - start, 1)
        write_json(args.output_dir / "random_walk.json", {"experiment": "key_maze_random_walk", "meta": meta, **walk})
        print(f"random walk: final {np.mean(walk['final_score']):.2f}, paper {np.mean(walk['paper_score']):.2f}")
        return
    if args.quick:
        args.gradient_steps, args.eval_freq, args.final_mazes = 3000, 1000, 20
        if args.output_dir == Path("results/key_maze"):
            args.output_dir = Path("results/key_maze_quick")
    for seed in args.seed:
        for kind in args.kind:
            run(kind, seed, args)


if __name__ == "__main__":
    main()
