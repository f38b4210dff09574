"""
Catcher with the paper's settings: online, random behaviour policy, replay memory, 3-D abstract state.

Trains CRAR on ``CRAR/Catcher-v0`` with the paper's settings (``sb3_crar.paper.CATCHER``: the paper's appendix,
"Details on the catcher", and the reference code: RMSprop lr 5e-4 x 0.9 every 2000 gradient steps, batch 32,
discount 0.9, target refresh every 1000 gradient steps, β = 0.2), writes TensorBoard logs, evaluates the
greedy policy (D = 0) and the planning policy (D = 1) during training, and at the end prints the catch rate over
200 episodes. Results go to ``results/catcher.json`` (``results/catcher_quick.json`` with ``--quick``), with two
figures beside it: ``<name>_representation.png``, the 3-D abstract state of every state (the paper's Fig. 6), and
``<name>_losses.png``, every loss term against training steps (the paper's Fig. 5), read from the run's
``progress.csv`` (logged with the TensorBoard events in ``--tensorboard-log``/<name>).

    python -m examples.catcher            # 50k steps, the paper's setting
    python -m examples.catcher --quick    # a minutes-long run

The result file also holds, per true factor of the 200 states (ball row, ball side, paddle column, and the paddle's
distance to the ball's column, which decides the catch), how well it can be read from the abstract state, by an affine
fit (``sb3_crar.metrics.linear_r2``) and by any smooth function (``sb3_crar.metrics.neighbour_r2``, leave-one-out
5-nearest-neighbour regression; the paper's Fig. 6 shows the 3-D abstract state separating them), the abstract states
themselves, and each loss term's mean over the first and the last 10 logged intervals (Fig. 5).
Several seeds go to one folder as ``<folder>/runs/crar_seed<k>.json``; ``--aggregate <folder>`` then writes, over
the seeds present, the mean and IQM of each measure with 95 % stratified-bootstrap intervals (rliable) to
``summary.json`` and ``summary.md``, and the catch rate against steps with its band to ``catch_rate.png``::

    python -m examples.catcher --timesteps 15000 --eval-freq 2500 --threads 1 --seed K \
        --output results/catcher_15k/runs/crar_seedK.json
    python -m examples.catcher --aggregate results/catcher_15k
"""

import argparse
import csv
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from examples.agents import TEST_SEED, make_model
from examples.cli import add_common_arguments, apply_quick, set_threads
from examples.records import experiment_runs, run_metadata, write_json, write_summary
from examples.stats import interval_estimates, mean_band, measured_by_all, measures_table
from sb3_crar import CRAR
from sb3_crar.metrics import encode_observations, linear_r2, neighbour_r2
from sb3_crar.paper import CATCHER
from sb3_crar.plotting import new_figure, save_abstract_state_figure, save_figure

#: Seed of the final evaluation's episodes.
FINAL_EVAL_SEED = 12345
#: The ``--quick`` run.
QUICK = dict(timesteps=3000, eval_freq=1000)
#: The true factors of a catcher state, in the order of ``enumerate_states`` (the ball's column is 0 or 9: its side),
#: then one derived from them: the paddle's distance to the ball's column, which decides the catch (within one cell).
FACTORS = ("ball_row", "ball_side", "paddle_col", "paddle_distance")
#: The factors that make up the state (the others are functions of these).
STATE_FACTORS = FACTORS[:3]
#: Logged intervals averaged at each end of training by :func:`loss_ends`.
LOSS_WINDOW = 10
#: What ``--aggregate`` reports: result key -> words.
MEASURES = {
    "catch_rate_d0": "greedy (D = 0) catch rate",
    "catch_rate_d1": "planning (D = 1) catch rate",
    **{f"r2_{name}": f"R² of {name.replace('_', ' ')}" for name in FACTORS},
    **{f"nn_r2_{name}": f"5-NN R² of {name.replace('_', ' ')}" for name in FACTORS},
    "losses_fallen": "share of loss terms that fell",
    "total_loss_ratio": "total loss, last / first",
}


def catch_rate(model: CRAR, n_episodes: int, depth: int, seed: int) -> float:
    """
    Fraction of caught balls over ``n_episodes`` deterministic episodes at planning depth ``depth``.

    :param model: the trained agent
    :param n_episodes: number of evaluation episodes
    :param depth: planning depth D to act with (0: greedy in Q)
    :param seed: seed of the evaluation environment
    :return: the catch rate in [0, 1]
    """
    train_depth = model.planning_depth
    model.planning_depth = depth
    eval_env = make_vec_env(CATCHER.env_id, n_envs=1, seed=seed)
    rewards, _ = evaluate_policy(model, eval_env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True)
    model.planning_depth = train_depth
    return float(np.mean(np.asarray(rewards) > 0))


class CatchRateCallback(BaseCallback):
    """
    Log the catch rate (D = 0 and D = 1) every ``eval_freq`` environment steps, to stdout and TensorBoard.

    :param eval_freq: evaluation interval in environment steps
    :param n_episodes: episodes per evaluation
    :param history: list that receives ``(timestep, rate_d0, rate_d1)``
    """

    def __init__(self, eval_freq: int, n_episodes: int, history: list):
        super().__init__()
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.history = history

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            model = self.model
            assert isinstance(model, CRAR)
            rates = [catch_rate(model, self.n_episodes, depth, seed=TEST_SEED + self.n_calls) for depth in (0, 1)]
            self.history.append((self.num_timesteps, *rates))
            self.logger.record("eval/catch_rate_d0", rates[0])
            self.logger.record("eval/catch_rate_d1", rates[1])
            print(f"step {self.num_timesteps}: catch rate D=0 {rates[0]:.3f}, D=1 {rates[1]:.3f}", flush=True)
        return True


def read_losses(progress_csv: Path) -> dict[str, np.ndarray]:
    """
    Every logged loss term (``train/*_loss``) and the total (``train/loss``) of a run, against environment steps.

    :param progress_csv: the run's ``progress.csv`` (SB3's CSV logger)
    :return: term (without ``train/``) -> ``(n_logged, 2)`` array of (environment step, value)
    """
    with open(progress_csv, newline="") as file:
        rows = list(csv.DictReader(file))
    columns = sorted(c for c in rows[0] if c.startswith("train/") and c.endswith("loss")) if rows else []
    losses = {}
    for column in columns:
        points = np.array([(float(r["time/total_timesteps"]), float(r[column])) for r in rows if r.get(column)])
        if len(points):
            losses[column.removeprefix("train/")] = points
    return losses


def loss_ends(losses: dict[str, np.ndarray], window: int = LOSS_WINDOW) -> dict[str, dict[str, float]]:
    """
    Each loss term's mean over the first and over the last ``window`` logged intervals (the numbers behind "all
    losses fall together", the paper's Fig. 5).

    :param losses: from :func:`read_losses`
    :param window: logged intervals averaged at each end
    :return: term -> ``{"first": ..., "last": ...}``
    """
    return {
        term: {"first": float(points[:window, 1].mean()), "last": float(points[-window:, 1].mean())}
        for term, points in losses.items()
    }


def save_loss_figure(progress_csv: Path, path: Path, title: str) -> Path:
    """
    Every logged loss term (``train/*_loss``) and the total against environment steps, symlog scale (the paper's Fig. 5).

    :param progress_csv: the run's ``progress.csv`` (SB3's CSV logger)
    :param path: the PNG to write
    :param title: the figure's title
    :return: ``path``
    """
    fig = new_figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for term, points in read_losses(progress_csv).items():
        label = "total (weighted sum)" if term == "loss" else term
        ax.plot(points[:, 0], points[:, 1], label=label, lw=1)
    ax.set_yscale("symlog", linthresh=1e-4)  # log scale that still shows the exact zeros of L_d2
    ax.set_xlabel("environment steps (= gradient steps)")
    ax.set_ylabel("loss (mean over the logging interval)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return save_figure(fig, path)


def catcher_factors(states: np.ndarray) -> np.ndarray:
    """
    :param states: true states of ``enumerate_states``: ball row, ball column (0 or 9), paddle column
    :return: the factors of :data:`FACTORS`, ``(N, 4)``: ball row, ball side (0 left, 1 right), paddle column, and
        the paddle's distance to the ball's column
    """
    distance = np.abs(states[:, 2] - states[:, 1])
    return np.stack([states[:, 0], states[:, 1] > 0, states[:, 2], distance], axis=1).astype(float)


def neighbour_r2_references(seed: int = 0) -> dict[str, dict[str, float]]:
    """
    What :func:`sb3_crar.metrics.neighbour_r2` gives on the catcher's 200 states for two made-up 3-D abstract states:
    the state's three factors (:data:`STATE_FACTORS`) themselves, standardised (the best this measure can give on this
    grid of states), and random normal vectors (none of the factors).

    :param seed: seed of the random vectors
    :return: reference -> factor -> R²
    """
    env = gym.make(CATCHER.env_id)
    _, states = env.unwrapped.enumerate_states()  # type: ignore[attr-defined]
    env.close()
    factors = catcher_factors(states)
    true = factors[:, : len(STATE_FACTORS)]
    embeddings = {
        "true_factors": (true - true.mean(axis=0)) / true.std(axis=0),
        "random": np.random.default_rng(seed).normal(size=true.shape),
    }
    return {name: dict(zip(FACTORS, neighbour_r2(x, factors), strict=True)) for name, x in embeddings.items()}


def run_measures(run: dict[str, Any]) -> dict[str, float]:
    """
    The measures of one run file that ``--aggregate`` reports (:data:`MEASURES`); a factor added after the run was
    made (``paddle_distance``) is missing from it.

    :param run: a result file of this script
    :return: measure -> value
    """
    terms = {term: ends for term, ends in run["losses"].items() if term != "loss"}
    fallen = [ends["last"] < ends["first"] or ends["last"] == ends["first"] == 0.0 for ends in terms.values()]
    total = run["losses"]["loss"]
    return {
        "catch_rate_d0": run["catch_rate_d0"],
        "catch_rate_d1": run["catch_rate_d1"],
        **{f"r2_{name}": run["linear_r2"][name] for name in FACTORS if name in run["linear_r2"]},
        **{f"nn_r2_{name}": run["neighbour_r2"][name] for name in FACTORS if name in run["neighbour_r2"]},
        "losses_fallen": float(np.mean(fallen)),
        "total_loss_ratio": total["last"] / total["first"],
    }


def aggregate_runs(folder: Path, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Statistics over the seeds present in ``<folder>/runs/``: the mean and IQM of each measure with their 95 %
    stratified-bootstrap intervals (rliable), and the catch rate at each evaluation with its band
    (:func:`examples.stats.mean_band`, at the evaluations every run has).

    :param folder: the experiment's folder
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the summary (also written to ``summary.json`` and ``summary.md``; the figure to ``catch_rate.png``)
    """
    runs = experiment_runs(folder, "catcher")
    lengths = {(int(run["timesteps"]), run["loss_mode"], bool(run["stop_gradient_next"])) for run in runs}
    if len(lengths) != 1:
        raise SystemExit(f"--aggregate: the runs differ in (timesteps, loss_mode, stop_gradient_next): {sorted(lengths)}")
    values = [run_measures(run) for run in runs]
    measures = {m: MEASURES[m] for m in measured_by_all(list(MEASURES), values)}
    steps = sorted(set.intersection(*({entry["timestep"] for entry in run["history"]} for run in runs)))
    curves = {}
    for depth in (0, 1):
        key = f"catch_rate_d{depth}"
        table = np.array([[e[key] for e in run["history"] if e["timestep"] in steps] for run in runs])
        curves[key] = mean_band(table, reps, seed) if steps else {"mean": [], "ci": []}
    summary: dict[str, Any] = {
        "seeds": [int(run["seed"]) for run in runs],
        "timesteps": runs[0]["timesteps"],
        "runs": [{"file": run["file"], "argv": run["argv"], "commit": run["commit"]} for run in runs],
        "measures": {m: interval_estimates([v[m] for v in values], reps, seed) for m in measures},
        "neighbour_r2_references": neighbour_r2_references(seed),
        "curves": {"timesteps": steps, **curves},
    }
    references = summary["neighbour_r2_references"]
    lines = [
        f"Catcher, seeds {summary['seeds']}, {summary['timesteps']} steps: mean and IQM over seeds with 95 % "
        "stratified-bootstrap intervals (rliable).",
        "",
        *measures_table({"CRAR": summary["measures"]}, measures, "agent", digits=3),
        "",
        "Per seed:",
        "",
        "| seed | " + " | ".join(measures.values()) + " |",
        "|---|" + "---:|" * len(measures),
        *(
            f"| {s} | " + " | ".join(f"{v[m]:.3f}" for m in measures) + " |"
            for s, v in zip(summary["seeds"], values, strict=True)
        ),
        "",
        "5-NN R² of made-up abstract states, for reference: "
        + "; ".join(
            f"{words}: " + ", ".join(f"{name.replace('_', ' ')} {references[key][name]:.3f}" for name in FACTORS)
            for key, words in (("true_factors", "the true factors, standardised"), ("random", "random vectors"))
        )
        + ".",
        "",
    ]
    summary["markdown"] = "\n".join(lines)
    write_summary(folder, summary, summary["markdown"])
    if steps:
        plot_catch_rate(summary, folder / "catch_rate.png")
    return summary


def plot_catch_rate(summary: dict[str, Any], path: Path) -> Path:
    """
    The catch rate (50 episodes an evaluation) against environment steps: D = 0 and D = 1, the mean over seeds with
    its 95 % band.

    :param summary: from :func:`aggregate_runs`
    :param path: the PNG
    :return: the path
    """
    fig = new_figure(figsize=(6, 4))
    ax = fig.subplots()
    steps = np.array(summary["curves"]["timesteps"])
    for depth in (0, 1):
        curve = summary["curves"][f"catch_rate_d{depth}"]
        ci = np.array(curve["ci"])
        (line,) = ax.plot(steps, curve["mean"], marker="o", label=f"D = {depth}")
        ax.fill_between(steps, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("environment steps (= gradient steps)")
    ax.set_ylabel("catch rate")
    ax.set_title(f"catcher, {len(summary['seeds'])} seeds (mean, 95% CI)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    return save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aggregate", type=Path, default=None, help="only aggregate the run files in this folder")
    parser.add_argument("--timesteps", type=int, default=CATCHER.run["timesteps"], help="environment steps (= gradient steps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--loss-mode", choices=["sum", "separate"], default="sum")
    parser.add_argument(
        "--stop-gradient-next", action="store_true", help="e(s') without gradient in L_tau and L'_d1 (beyond the paper)"
    )
    parser.add_argument("--eval-freq", type=int, default=5000, help="steps between catch-rate evaluations")
    parser.add_argument("--eval-episodes", type=int, default=200, help="episodes of the final evaluation")
    add_common_arguments(parser, threads=0, quick=f"a minutes-long run ({QUICK['timesteps']} steps)")
    parser.add_argument("--tensorboard-log", default="runs/catcher")
    parser.add_argument("--output", default=None, help="results JSON (default: results/catcher[_quick].json)")
    args = parser.parse_args()
    if args.aggregate is not None:
        print(aggregate_runs(args.aggregate)["markdown"])
        return
    apply_quick(args, QUICK)
    if args.output is None:
        args.output = "results/catcher_quick.json" if args.quick else "results/catcher.json"

    set_threads(args.threads)
    meta = run_metadata()
    model = make_model(
        CATCHER,
        args.seed,
        max(args.timesteps, 1000),
        env=CATCHER.env_id,
        learning_starts=100,
        loss_mode=args.loss_mode,
        stop_gradient_next=args.stop_gradient_next,
        planning_depth=0,
        verbose=0,
    )
    name = Path(args.output).stem
    log_dir = Path(args.tensorboard_log) / name
    model.set_logger(configure(str(log_dir), ["csv", "tensorboard"]))
    history: list = []
    start = time.perf_counter()
    model.learn(args.timesteps, callback=CatchRateCallback(args.eval_freq, 50, history), tb_log_name="CRAR")
    train_seconds = time.perf_counter() - start
    final = {f"catch_rate_d{d}": catch_rate(model, args.eval_episodes, d, seed=FINAL_EVAL_SEED) for d in (0, 1)}
    env = model.get_env()
    assert isinstance(env, DummyVecEnv)
    observations, states = env.envs[0].unwrapped.enumerate_states()  # type: ignore[attr-defined]
    labels = ["ball left" if col == 0 else "ball right" for col in states[:, 1]]
    factors = catcher_factors(states)
    abstract_states = encode_observations(model.policy, observations)
    r2 = dict(zip(FACTORS, linear_r2(abstract_states, factors), strict=True))
    nn_r2 = dict(zip(FACTORS, neighbour_r2(abstract_states, factors), strict=True))
    figures = {
        "representation": str(
            save_abstract_state_figure(
                Path(args.output).with_name(f"{name}_representation.png"),
                model.policy,
                observations,
                labels,
                title=f"catcher, 3-D abstract states after {args.timesteps} steps",
            )
        ),
        "losses": str(
            save_loss_figure(
                log_dir / "progress.csv",
                Path(args.output).with_name(f"{name}_losses.png"),
                f"catcher, losses, seed {args.seed}",
            )
        ),
    }
    result = {
        **meta,
        "experiment": "catcher",
        "seed": args.seed,
        "timesteps": args.timesteps,
        "gradient_steps": model._n_updates,
        "loss_mode": args.loss_mode,
        "stop_gradient_next": args.stop_gradient_next,
        "eval_episodes": args.eval_episodes,
        **final,
        "history": [{"timestep": t, "catch_rate_d0": a, "catch_rate_d1": b} for t, a, b in history],
        "linear_r2": r2,
        "neighbour_r2": nn_r2,
        # the abstract state of each of the 200 states (in the order of ``enumerate_states``), so that a measure
        # added later can be computed from the result file
        "abstract_states": np.round(abstract_states.astype(np.float64), 6).tolist(),
        "losses": loss_ends(read_losses(log_dir / "progress.csv")),
        "train_wall_seconds": round(train_seconds, 1),
        "figures": figures,
    }
    write_json(Path(args.output), result)
    print(f"greedy (D=0) catch rate over {args.eval_episodes} episodes: {final['catch_rate_d0']:.3f}")
    print(f"planning (D=1) catch rate over {args.eval_episodes} episodes: {final['catch_rate_d1']:.3f}")
    print("R² of an affine fit from the abstract state: " + ", ".join(f"{k} {v:.3f}" for k, v in r2.items()))
    print("R² of 5-nearest-neighbour regression: " + ", ".join(f"{k} {v:.3f}" for k, v in nn_r2.items()))
    print(f"training wall time: {train_seconds:.0f} s for {args.timesteps} steps; results in {args.output}")


if __name__ == "__main__":
    main()
