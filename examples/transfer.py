"""
The paper's transfer experiment (appendix "Illustration of transfer learning", Fig. 9), offline.

1. Phase 1: random transitions fill the replay buffer; CRAR trains on them with no environment step and is scored
   every ``--eval-freq`` gradient steps.
2. The switch: every image becomes its negative (``255 - x``), in the replay buffer
   (:func:`sb3_crar.transfer.negate_replay_buffer`) and in the environment (:class:`crar_envs.NegativeImage`).
3. Two arms continue from the same phase-1 agent, each scored right after the switch and every ``--eval-freq``
   gradient steps of training on the negatives:

   - ``without``: training simply goes on; the agent must relearn;
   - ``with``: first the transfer procedure (:func:`sb3_crar.transfer.fit_encoder`): the encoder alone is fitted
     by MSE (learning rate 5e-4) so that 100 distinct negative images of the buffer map to the abstract states the
     phase-1 encoder gave their positive twins (80 for training, 20 held out for validation); the transition,
     reward, discount and Q networks are kept.

The score is, on the key maze, the mean episode return on a fixed seeded set of held-out test mazes (50-step
episodes, 90 % planned and 10 % random actions as in the paper) and, on the catcher, the catch rate (fraction of
episodes with a positive return) of the deterministic policy on a fixed seeded set of test episodes. Both arms
play the same test episodes.

One process per seed: each writes ``<output-dir>/runs/transfer_seed<k>.json`` when it ends (the full command line,
the commit at launch, the machine, every score and the fit's errors) and its figure ``scores_seed<k>.png``.
``--aggregate`` reads every seed present and writes ``summary.json``, ``summary.md`` and ``scores.png``: per arm,
the mean and IQM over seeds with 95 % stratified-bootstrap intervals (rliable, :mod:`examples.stats`) of
the score just before the switch, right after it, at the end, and averaged over the whole arm, the arm "with"
against "without", and both curves with their bands::

    python -m examples.transfer --seed 0 --gradient-steps 14000 --after-steps 4000 --eval-freq 1000 \\
        --eval-episodes 100 --threads 1 --output-dir results/transfer
    python -m examples.transfer --aggregate results/transfer

The paper's setting is the key maze (250 epochs of 2000 gradient steps before the switch, 250 after, on 2x10^5
random transitions; days on 2 CPU cores); the defaults are that setting:

    python -m examples.transfer --env CRAR/KeyMaze-v0 --transitions 200000 --gradient-steps 500000 \\
        --after-steps 500000 --eval-freq 2000

A key-maze agent does not learn within minutes (3000 gradient steps score like a random walk, see
:mod:`examples.key_maze`), so ``--quick`` runs the same experiment on the catcher, where offline training learns
in a few thousand gradient steps (about a quarter of an hour on one CPU thread):

    python -m examples.transfer --quick --threads 1
"""

import argparse
import shlex
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from crar_envs import NegativeImage
from crar_envs.wrappers import negative
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from examples.agents import TEST_SEED, make_model
from examples.cli import add_common_arguments, apply_quick, set_threads
from examples.records import experiment_runs, run_metadata, write_json, write_summary
from examples.stats import compare_means, interval_estimates, interval_text, mean_band, measures_table
from sb3_crar import CRAR
from sb3_crar.offline import collect_random_transitions
from sb3_crar.paper import CATCHER, TRANSFER
from sb3_crar.plotting import new_figure, save_figure
from sb3_crar.transfer import fit_encoder, negate_replay_buffer

KEY_MAZE = TRANSFER.env_id
CATCHER_ID = CATCHER.env_id
#: The transfer procedure of the paper: 100 image pairs, 80 to train on, 20 held out; learning rate 5e-4.
FIT_IMAGES, FIT_TRAIN = TRANSFER.run["fit_images"], TRANSFER.run["fit_train"]
FIT_LEARNING_RATE = TRANSFER.run["fit_learning_rate"]
#: The ``--quick`` run: the catcher.
QUICK = dict(env=CATCHER_ID, transitions=20_000, gradient_steps=3000, after_steps=1000, eval_freq=250, eval_episodes=100)
OUTPUT_DIR = "results/transfer"


def make_env(env_id: str, seed: int, negative_images: bool = False, test: bool = False) -> VecEnv:
    """
    One environment, its images negated or not.

    :param env_id: ``CRAR/KeyMaze-v0`` or ``CRAR/Catcher-v0``
    :param seed: seed of the environment
    :param negative_images: show the negative images
    :param test: a test environment (key maze: 50-step episodes; for data collection a maze lasts until its keys
        are taken, as in :mod:`examples.key_maze`)
    :return: the vectorized environment
    """
    if env_id == KEY_MAZE:
        env_kwargs = {"max_episode_steps": TRANSFER.run["test_episode_steps"]} if test else TRANSFER.env_kwargs
    else:
        env_kwargs = None
    wrapper = NegativeImage if negative_images else None
    return make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs, wrapper_class=wrapper)


def build_model(env_id: str, seed: int, buffer_size: int, depth: int) -> CRAR:
    """
    CRAR with the paper's settings: on the key maze those of the key maze (``sb3_crar.paper.TRANSFER``: structured
    3x8x8 abstract state, β = 1, constant learning rate), on the catcher those of the catcher
    (``sb3_crar.paper.CATCHER``: 3-D abstract state, learning rate x 0.9 every 2000 gradient steps).

    :param env_id: the environment
    :param seed: seed of the agent and of its data-collection environment
    :param buffer_size: replay buffer size
    :param depth: planning depth D used to act
    :return: the agent
    """
    experiment = TRANSFER if env_id == KEY_MAZE else CATCHER
    return make_model(experiment, seed, buffer_size, env=make_env(env_id, seed), planning_depth=depth)


def score(model: CRAR, env_id: str, negative_images: bool, n_episodes: int) -> float:
    """
    The score on the fixed test episodes: key maze, mean episode return (10 % random actions); catcher, catch rate.

    The global NumPy random state (used by the replay buffer's sampling) is saved and restored, so scoring does not
    change the training that follows.

    :param model: the agent, acting at its ``planning_depth``
    :param env_id: the environment
    :param negative_images: play on negative images
    :param n_episodes: test episodes
    :return: the score
    """
    env = make_env(env_id, TEST_SEED, negative_images, test=True)
    state, exploration = np.random.get_state(), model.exploration_rate
    np.random.seed(TEST_SEED)
    model.action_space.seed(TEST_SEED)
    model.exploration_rate = TRANSFER.run["test_epsilon"] if env_id == KEY_MAZE else 0.0
    try:
        returns, _ = evaluate_policy(
            model, env, n_eval_episodes=n_episodes, deterministic=env_id != KEY_MAZE, return_episode_rewards=True
        )
    finally:
        np.random.set_state(state)
        model.exploration_rate = exploration
        env.close()
    values = np.asarray(returns, dtype=float)
    return float(np.mean(values > 0) if env_id == CATCHER_ID else np.mean(values))


class ScoreCallback(BaseCallback):
    """
    Score the agent every ``eval_freq`` gradient steps (counted over the agent's whole life, ``_n_updates``).

    :param eval_freq: gradient steps between two scores
    :param scorer: the scoring function of the agent
    :param history: receives ``{"gradient_steps": k, "score": s}`` rows
    :param label: printed before each score
    """

    def __init__(self, eval_freq: int, scorer: Callable[[CRAR], float], history: list[dict[str, float]], label: str):
        super().__init__()
        self.eval_freq = eval_freq
        self.scorer = scorer
        self.history = history
        self.label = label

    def _on_step(self) -> bool:
        model = self.model
        assert isinstance(model, CRAR)
        if model._n_updates % self.eval_freq == 0:
            record(model, self.scorer, self.history, self.label)
        return True


def record(model: CRAR, scorer: Callable[[CRAR], float], history: list[dict[str, float]], label: str) -> None:
    """Score the agent now and append ``{"gradient_steps", "score"}`` to ``history``."""
    history.append({"gradient_steps": model._n_updates, "score": scorer(model)})
    print(f"{label}: step {model._n_updates} score {history[-1]['score']:.3f}", flush=True)


def distinct_observations(buffer: ReplayBuffer, n: int, rng: np.random.Generator) -> np.ndarray:
    """
    ``n`` distinct observations drawn uniformly among the distinct observations of the buffer.

    :param buffer: the replay buffer
    :param n: how many
    :param rng: the random generator of the draw
    :return: ``uint8`` array of shape ``(n, *observation_shape)``
    """
    obs_shape = buffer.obs_shape
    stored = buffer.observations[: buffer.size()].reshape(-1, *obs_shape)
    _, first = np.unique(stored.reshape(len(stored), -1), axis=0, return_index=True)
    if len(first) < n:
        raise ValueError(f"--transitions: the buffer holds {len(first)} distinct observations, {n} are needed for the fit")
    return stored[rng.choice(np.sort(first), size=n, replace=False)].copy()


#: The curves of a run: phase 1 on the original images, then the two arms on the negatives.
CURVES = {
    "phase1": ("phase 1, original images", "black"),
    "without": ("without transfer", "C3"),
    "with": ("with transfer (encoder fitted)", "C0"),
}
#: The measures of an arm, over seeds: its score right after the switch (for "with": after the fit), at the end, and
#: averaged over every score of the arm (the area under its curve, per gradient step).
MEASURES = {"after_switch": "right after the switch", "end": "at the end", "mean": "mean over the arm"}


def rows_steps(rows: list[dict[str, float]]) -> list[int]:
    """:return: the gradient steps of a curve's rows"""
    return [int(row["gradient_steps"]) for row in rows]


def run_summary(phase1: list[dict[str, float]], arms: dict[str, list[dict[str, float]]]) -> dict[str, float]:
    """
    The numbers of one run that the aggregation compares over seeds.

    :param phase1: phase 1's scores
    :param arms: each arm's scores, the first one right after the switch
    :return: ``before_switch`` (phase 1's last score) and ``<arm>_<measure>`` for each measure of :data:`MEASURES`
    """
    summary = {"before_switch": float(phase1[-1]["score"])}
    for name, rows in arms.items():
        scores = [float(row["score"]) for row in rows]
        summary.update({f"{name}_after_switch": scores[0], f"{name}_end": scores[-1], f"{name}_mean": float(np.mean(scores))})
    return summary


Curve = tuple[list[int], list[float], list[list[float]] | None]


def plot_curves(curves: dict[str, Curve], env_id: str, switch: int, title: str, path: Path) -> Path:
    """
    Score against gradient steps: phase 1, then both arms from the switch on, each with its band when given.

    :param curves: name (a key of :data:`CURVES`) -> (gradient steps, scores, ``[low, high]`` per step or None)
    :param env_id: the environment (for the y label)
    :param switch: the gradient step of the switch to negative images
    :param title: the title
    :param path: the PNG
    :return: the path
    """
    fig = new_figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for name, (steps, scores, band) in curves.items():
        label, color = CURVES[name]
        ax.plot(steps, scores, marker=".", label=label, color=color)
        if band is not None:
            ax.fill_between(steps, [b[0] for b in band], [b[1] for b in band], color=color, alpha=0.2)
    ax.axvline(switch, color="grey", linestyle="--", label="switch to negative images")
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("catch rate" if env_id == CATCHER_ID else "score (mean return, held-out mazes)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def aggregate_runs(folder: Path, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Statistics over the seeds present in ``<folder>/runs/`` (runs of one environment and one set of lengths): per
    arm and measure, the mean and IQM with their 95 % stratified-bootstrap intervals (rliable); "with" against
    "without" per measure (probability of improvement, whether the mean intervals separate); per evaluation, the
    mean score of each curve with its interval (:func:`examples.stats.mean_band`).

    :param folder: the experiment's folder
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the summary (also written to ``summary.json`` and ``summary.md``; the figure to ``scores.png``)
    """
    runs = experiment_runs(folder, "transfer")
    settings = {key: sorted({run[key] for run in runs}) for key in ("env", "transitions", "gradient_steps", "after_steps")}
    if any(len(values) > 1 for values in settings.values()):
        raise SystemExit(f"{folder}/runs mixes runs of different settings: {settings}")
    summary: dict[str, Any] = {
        **{key: values[0] for key, values in settings.items()},
        "seeds": [int(run["seed"]) for run in runs],
        "score": runs[0]["score"],
        "runs": [{"file": run["file"], "argv": run["argv"], "commit": run["commit"]} for run in runs],
        "before_switch": interval_estimates([run["summary"]["before_switch"] for run in runs], reps, seed),
        "arms": {},
        "comparisons": [],
        "curves": {},
    }
    for arm in ("without", "with"):
        values = {m: [run["summary"][f"{arm}_{m}"] for run in runs] for m in MEASURES}
        summary["arms"][arm] = {m: interval_estimates(v, reps, seed) for m, v in values.items()}
    for measure, title in MEASURES.items():
        a, b = summary["arms"]["with"][measure], summary["arms"]["without"][measure]
        summary["comparisons"].append({"measure": measure, **compare_means("with", a, "without", b, title, reps, seed)})
    for name in CURVES:
        rows = [run["phase1"] if name == "phase1" else run["arms"][name] for run in runs]
        steps = rows_steps(rows[0])
        if any(rows_steps(r) != steps for r in rows):
            raise SystemExit(f"{folder}/runs: the runs scored the {name} curve at different gradient steps")
        band = mean_band(np.array([[row["score"] for row in r] for r in rows]), reps, seed)
        summary["curves"][name] = {"gradient_steps": steps, **band}
    write_summary(folder, summary, summary_markdown(summary))
    curves = {name: (c["gradient_steps"], c["mean"], c["ci"]) for name, c in summary["curves"].items()}
    title = (
        f"{summary['env']}: transfer to negative images\n{len(runs)} seed(s), mean and 95% CI; "
        f"{summary['gradient_steps']} + {summary['after_steps']} gradient steps"
    )
    plot_curves(curves, summary["env"], summary["gradient_steps"], title, folder / "scores.png")
    return summary


def summary_markdown(summary: dict[str, Any]) -> str:
    """
    :param summary: from :func:`aggregate_runs`
    :return: a Markdown table (mean and IQM with 95 % intervals per arm and measure) and the comparisons
    """
    before = summary["before_switch"]
    lines = [
        f"Transfer on {summary['env']}, seeds {summary['seeds']}, {summary['gradient_steps']} gradient steps on the "
        f"original images then {summary['after_steps']} per arm on their negatives; score: {summary['score']}. Mean and "
        "IQM over seeds with 95 % stratified-bootstrap intervals.",
        "",
        f"Just before the switch: mean {interval_text(before, 'mean')}, IQM {interval_text(before)}.",
        "",
        *measures_table(summary["arms"], MEASURES, "arm"),
    ]
    lines += ["", *[f"- {row['sentence']}" for row in summary["comparisons"]], ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aggregate", type=Path, default=None, help="only aggregate the run files in this folder")
    parser.add_argument("--env", choices=[KEY_MAZE, CATCHER_ID], default=KEY_MAZE)
    parser.add_argument(
        "--transitions", type=int, default=TRANSFER.run["transitions"], help="random transitions in the replay buffer"
    )
    parser.add_argument(
        "--gradient-steps", type=int, default=TRANSFER.run["gradient_steps"], help="gradient steps before the switch"
    )
    parser.add_argument(
        "--after-steps", type=int, default=TRANSFER.run["after_steps"], help="gradient steps on negative images, per arm"
    )
    parser.add_argument("--eval-freq", type=int, default=TRANSFER.run["eval_freq"], help="gradient steps between two scores")
    parser.add_argument("--eval-episodes", type=int, default=None, help="episodes per score (20 key maze, 100 catcher)")
    parser.add_argument("--depth", type=int, default=0, help="planning depth D the agent acts with (0: greedy)")
    parser.add_argument("--fit-epochs", type=int, default=200, help="passes over the 80 training images of the fit")
    parser.add_argument("--seed", type=int, default=0)
    add_common_arguments(parser, OUTPUT_DIR, threads=0, quick=f"the catcher: {QUICK}")
    args = parser.parse_args()
    if args.aggregate is not None:
        print(summary_markdown(aggregate_runs(args.aggregate)))
        return
    apply_quick(args, QUICK, OUTPUT_DIR)
    if args.eval_episodes is None:
        args.eval_episodes = 20 if args.env == KEY_MAZE else 100
    set_threads(args.threads)
    meta = run_metadata()
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    wall: dict[str, float] = {}

    def scorer(negative_images: bool) -> Callable[[CRAR], float]:
        return lambda agent: score(agent, args.env, negative_images, args.eval_episodes)

    # phase 1: the original images
    model = build_model(args.env, args.seed, args.transitions, args.depth)
    collect_random_transitions(model, args.transitions)
    buffer = model.replay_buffer
    assert buffer is not None
    # the images of the transfer procedure, drawn now so that too small a buffer fails before any training
    positives = distinct_observations(buffer, FIT_IMAGES, np.random.default_rng(args.seed))
    phase1: list[dict[str, float]] = []
    record(model, scorer(False), phase1, "phase 1")
    model.learn_offline(args.gradient_steps, callback=ScoreCallback(args.eval_freq, scorer(False), phase1, "phase 1"))
    if phase1[-1]["gradient_steps"] != model._n_updates:
        record(model, scorer(False), phase1, "phase 1")
    wall["phase1"] = time.perf_counter() - start

    # the pairs of the transfer procedure: the positives' abstract states under the phase-1 encoder, their negatives
    with th.no_grad():
        targets = model.policy.encode(th.as_tensor(positives, device=model.device)).cpu().numpy()
    negatives = negative(positives, model.observation_space)  # type: ignore[arg-type]

    # the switch, then the two arms from the same phase-1 agent (each load reseeds the RNGs identically)
    negate_replay_buffer(buffer)
    arms: dict[str, list[dict[str, float]]] = {}
    fit: dict[str, Any] = {"n_images": FIT_IMAGES, "n_train": FIT_TRAIN, "learning_rate": FIT_LEARNING_RATE}
    # the MSE of predicting every target by their mean: the scale against which the fit's MSEs read
    fit["targets_variance"] = float(targets.reshape(FIT_IMAGES, -1).var(axis=0).mean())
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "phase1.zip")
        for arm_name in ("without", "with"):
            arm_start = time.perf_counter()
            arm = CRAR.load(Path(tmp) / "phase1.zip", env=make_env(args.env, args.seed, negative_images=True))
            arm.replay_buffer = buffer
            if arm_name == "with":
                fit_start = time.perf_counter()
                fit.update(
                    fit_encoder(
                        arm.policy,
                        negatives,
                        targets,
                        n_train=FIT_TRAIN,
                        learning_rate=FIT_LEARNING_RATE,
                        epochs=args.fit_epochs,
                        seed=args.seed,
                    )
                )
                fit["wall_seconds"] = round(time.perf_counter() - fit_start, 1)
                print("fit: " + ", ".join(f"{k} {v:.4g}" for k, v in fit.items() if "mse" in k), flush=True)
            history: list[dict[str, float]] = []
            record(arm, scorer(True), history, arm_name)
            callback = ScoreCallback(args.eval_freq, scorer(True), history, arm_name)
            arm.learn_offline(args.after_steps, callback=callback, reset_num_timesteps=False)
            if history[-1]["gradient_steps"] != arm._n_updates:
                record(arm, scorer(True), history, arm_name)
            arms[arm_name] = history
            wall[arm_name] = time.perf_counter() - arm_start
    wall["total"] = time.perf_counter() - start

    metric = (
        f"mean episode return on held-out test mazes ({args.eval_episodes} episodes, 10 % random actions)"
        if args.env == KEY_MAZE
        else f"catch rate over {args.eval_episodes} deterministic test episodes"
    )
    results = {
        "experiment": "transfer",
        "kind": "transfer",
        "command": shlex.join(meta["argv"]),
        **meta,
        "env": args.env,
        "seed": args.seed,
        "transitions": args.transitions,
        "gradient_steps": args.gradient_steps,
        "after_steps": args.after_steps,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "planning_depth": args.depth,
        "score": metric,
        "fit": {**fit, "epochs": args.fit_epochs},
        "phase1": phase1,
        "arms": arms,
        "summary": run_summary(phase1, arms),
        "wall_seconds": {k: round(v, 1) for k, v in wall.items()},
    }
    write_json(out / "runs" / f"transfer_seed{args.seed}.json", results)

    curves: dict[str, Curve] = {"phase1": (rows_steps(phase1), [row["score"] for row in phase1], None)}
    curves.update({name: (rows_steps(rows), [row["score"] for row in rows], None) for name, rows in arms.items()})
    title = f"{args.env}: transfer to negative images ({args.transitions} random transitions, seed {args.seed})"
    plot_curves(curves, args.env, args.gradient_steps, title, out / f"scores_seed{args.seed}.png")
    for name, rows in arms.items():
        print(f"{name}: right after the switch {rows[0]['score']:.3f}, at the end {rows[-1]['score']:.3f}")
    print(f"total wall time {wall['total']:.0f} s; results in {out / 'runs'}")


if __name__ == "__main__":
    main()
