"""
CRAR against SB3's DQN on MiniGrid, from pixels: the same encoder, the same settings, the same number of steps.

Not an experiment of the paper. Each environment is MiniGrid's fully observable RGB image of the grid
(``crar_envs.minigrid_pixels``: ``RGBImgObsWrapper`` + ``ImgObsWrapper``, channel-first). The settings are the
environment's entry in the zoo's hyperparameter file (``zoo_configs/crar.yml``; ``MiniGrid-Empty-8x8-v0``'s for an
environment without one): CRAR with ``CnnPolicy`` and planning depth 1, and DQN with

- the same encoder: ``CRARCnnEncoder`` with the entry's ``features_extractor_kwargs`` (NatureCNN's strided
  convolutions, ``convs="nature"``) and ``latent_dim`` features,
- CRAR's Q head after it: dense 20, 50, 20 with tanh (or the entry's ``net_arch``),
- CRAR's optimizer (RMSprop, rho 0.9, eps 1e-4), gradient clip 1.0, learning rate, batch, buffer, discount,
  ``train_freq``, ``gradient_steps``, ``learning_starts`` and exploration schedule,
- the same target refresh: CRAR counts ``target_update_interval`` in gradient steps, DQN in environment steps, so
  DQN's is ``target_update_interval * train_freq / gradient_steps``.

``--dqn-q-head linear``, ``--dqn-optimizer sb3``, ``--encoder-activation relu`` and ``--input-range 0 1`` each give
one of SB3's own DQN's choices instead (one linear Q layer; Adam, gradients clipped at 10; ReLU; images in [0, 1]),
to find which of them, if any, makes the difference between the two (beyond the paper).
``--success-fraction F`` gives crar, crar_novelty, dqn and dqn_sb3 alike a :class:`sb3_crar.buffers.SuccessReplayBuffer`:
a share ``F`` of each batch from the transitions of the training episodes that reached the goal (beyond the paper).
``--final-depths 0`` also scores CRAR's final deterministic policy at planning depth 0 (argmax of Q, without the
model), to tell a Q function that was not learned from a model that plans badly on a learned one.

``--algo ppo_zoo`` adds the yardstick the zoo publishes for MiniGrid: SB3's PPO with the installed rl_zoo3's own
``hyperparams/ppo.yml`` entry for the environment (MiniGrid's flat symbolic observation, ``FlatObsWrapper``, not
pixels; 8 environments; observations and rewards normalised as the zoo does), run here on the same evaluation
environments and protocol.

Every agent is scored every ``--eval-freq`` environment steps (mean return of ``--eval-episodes`` deterministic episodes
on an environment seeded apart from training) and at the end over ``--final-episodes`` episodes. One result file
per (algorithm, environment, seed), ``<output-dir>/runs/<env>/<algo>_seed<k>.json``:
``{"experiment", "kind", "seed", "env_id", "meta": {argv, commit, machine, ...}, "settings", "history": [...],
"final": {"<algo>": mean return}, "training": {"episodes", "episodes_reaching_goal"}}`` (the training episodes,
epsilon-greedy or PPO's sampled actions: whether exploration ever found the goal). ``--aggregate`` reads every run
file of one environment's folder and writes ``summary.json``, ``summary.md`` and ``returns.png`` to
``--output-dir``: per algorithm, the final return's mean and IQM over seeds with 95 % stratified-bootstrap intervals
(rliable, :mod:`examples.stats`), CRAR against each other algorithm (probability of improvement, whether
the intervals separate), the training time, and the return curves with their bands::

    python -m examples.minigrid --env MiniGrid-Empty-8x8-v0 --seed 0 1 2          # crar and dqn, 3 seeds, 1e5 steps
    python -m examples.minigrid --aggregate results/minigrid/runs/MiniGrid-Empty-8x8-v0 \\
        --output-dir results/minigrid/Empty-8x8

Needs ``minigrid`` (``pip install "sb3-crar[minigrid]"``) and PyYAML (installed with the ``zoo`` and ``tests``
extras).
"""

import argparse
import dataclasses
import json
import time
from importlib import resources
from pathlib import Path
from typing import Any

import crar_envs
import numpy as np
import torch as th
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, sync_envs_normalization

from examples.cli import add_common_arguments, parse_settings, set_threads
from examples.records import experiment_runs, run_metadata, write_json, write_summary
from examples.stats import compare_means, interval_estimates, interval_text, mean_band
from sb3_crar import CRAR
from sb3_crar.buffers import SuccessReplayBuffer
from sb3_crar.exploration import NoveltyExploration
from sb3_crar.networks import DEFAULT_NET_ARCH, CRARCnnEncoder

ENVS = ("MiniGrid-Empty-8x8-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-FourRooms-v0", "MiniGrid-KeyCorridorS3R1-v0")
#: ``dqn_sb3``: SB3's DQN with its own ``CnnPolicy`` (NatureCNN, 512 ReLU features, Adam, gradient clip 10) and the
#: entry's shared settings: a reference for what the shared encoder and optimizer cost or buy.
ALGOS = ("crar", "crar_novelty", "dqn", "dqn_sb3", "ppo_zoo")
#: ``crar_novelty``: CRAR with ``exploration="novelty"`` and these settings (:class:`sb3_crar.exploration.NoveltyExploration`;
#: ``--novelty KEY=VALUE`` changes one), beyond the paper.
NOVELTY = {"depth": 3, "episode_fraction": 0.5, "memory_size": 1000, "refresh_interval": 1000}
#: ``--encoder-activation``: the encoder's activation, the paper's tanh or NatureCNN's ReLU.
ACTIVATIONS: dict[str, type[th.nn.Module]] = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU}
#: The random-action probability of the second final score (the deterministic policy's action otherwise).
FINAL_EPSILON = 0.05
#: The zoo entry used for an environment that has none.
FALLBACK_ENTRY = "MiniGrid-Empty-8x8-v0"
#: Added to the run's seed for the evaluation environment.
EVAL_SEED_OFFSET = 10_000
#: The hyperparameters both algorithms take under the same name and meaning.
SHARED = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "gamma",
    "train_freq",
    "gradient_steps",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
)


def zoo_settings(env_id: str) -> dict[str, Any]:
    """
    The environment's entry of the package's zoo file, ``policy_kwargs`` evaluated and the wrapper's ``tile_size``
    taken out.

    :param env_id: a MiniGrid id
    :return: the entry's hyperparameters, with ``tile_size``
    """
    import yaml

    config = yaml.safe_load((resources.files("sb3_crar.zoo_configs") / "crar.yml").read_text())
    entry = dict(config.get(env_id, config[FALLBACK_ENTRY]))
    wrappers = entry.pop("env_wrapper", [])
    entry["tile_size"] = 8
    for wrapper in wrappers:
        if isinstance(wrapper, dict) and "crar_envs.MiniGridPixels" in wrapper:
            entry["tile_size"] = int((wrapper["crar_envs.MiniGridPixels"] or {}).get("tile_size", 8))
    policy_kwargs = entry.get("policy_kwargs", "dict()")
    # the package's own file, in the zoo's format (a "dict(...)" string, which the zoo evaluates too)
    entry["policy_kwargs"] = eval(policy_kwargs, {"dict": dict}) if isinstance(policy_kwargs, str) else dict(policy_kwargs)
    return entry


def zoo_ppo_settings(env_id: str) -> dict[str, Any]:
    """
    The environment's PPO entry in the installed rl_zoo3's ``hyperparams/ppo.yml`` (the zoo's own file).

    :param env_id: a MiniGrid id
    :return: the entry's hyperparameters
    :raises SystemExit: when the zoo has no PPO entry for the environment
    """
    import yaml

    config = yaml.safe_load((resources.files("rl_zoo3") / "hyperparams" / "ppo.yml").read_text())
    if env_id not in config:
        minigrid = sorted(name for name in config if name.startswith("MiniGrid"))
        raise SystemExit(f"--algo ppo_zoo: rl_zoo3's ppo.yml has no entry for {env_id}; it has {minigrid}")
    return dict(config[env_id])


def make_ppo(settings: dict[str, Any], env_id: str, seed: int) -> tuple[PPO, VecEnv, VecEnv]:
    """
    SB3's PPO as the zoo builds it from its entry: the entry's wrapper, ``n_envs`` environments, ``VecNormalize`` when
    the entry normalises (the discount its gamma; the evaluation environment normalises observations only, with the
    training statistics, synchronised before each evaluation).

    :param settings: from :func:`zoo_ppo_settings` (``n_timesteps`` possibly changed by the command line)
    :param env_id: a MiniGrid id
    :param seed: the run's seed
    :return: the model, its training environment and the evaluation environment
    """
    import importlib

    for key, kind in (("env_wrapper", str), ("normalize", bool), ("learning_rate", float), ("clip_range", float)):
        if key in settings and not isinstance(settings[key], kind):
            # the zoo also takes wrapper lists, normalisation kwargs and "lin_..." schedules; no MiniGrid entry uses them
            raise SystemExit(
                f"--algo ppo_zoo: {key}={settings[key]!r} in rl_zoo3's ppo.yml is not supported here (a {kind.__name__} is)"
            )
    if "policy_kwargs" in settings:
        raise SystemExit("--algo ppo_zoo: an entry with policy_kwargs is not supported here")
    module, _, name = str(settings["env_wrapper"]).rpartition(".")
    wrapper = getattr(importlib.import_module(module), name)
    not_ppo_arguments = ("env_wrapper", "normalize", "n_envs", "n_timesteps", "policy")
    hyperparams = {k: v for k, v in settings.items() if k not in not_ppo_arguments}
    env = make_vec_env(env_id, n_envs=int(settings.get("n_envs", 1)), seed=seed, wrapper_class=wrapper)
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + EVAL_SEED_OFFSET, wrapper_class=wrapper)
    if settings.get("normalize"):
        env = VecNormalize(env, gamma=settings.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    return PPO(settings["policy"], env, seed=seed, **hyperparams), env, eval_env


def make_env(env_id: str, tile_size: int, seed: int) -> VecEnv:
    """
    :param env_id: a MiniGrid id
    :param tile_size: pixels per grid cell
    :param seed: seed of the first reset
    :return: one MiniGrid environment with channel-first image observations, in a VecEnv (with a Monitor)
    """
    return make_vec_env(lambda: crar_envs.minigrid_pixels(env_id, tile_size=tile_size), n_envs=1, seed=seed)


def make_model(algo: str, settings: dict[str, Any], env: VecEnv, seed: int) -> BaseAlgorithm:
    """
    CRAR with the zoo entry's settings, SB3's DQN with the same encoder, Q head, optimizer and settings, or (``dqn_sb3``)
    SB3's DQN with its default CnnPolicy and the same settings otherwise.

    :param algo: one of :data:`ALGOS`
    :param settings: from :func:`zoo_settings` (and the command line)
    :param env: the training environment
    :param seed: the run's seed
    :return: the model
    """
    shared = {name: settings[name] for name in SHARED if name in settings}
    if settings.get("success_fraction") is not None:  # beyond the paper: successful episodes replayed more often
        shared |= dict(
            replay_buffer_class=SuccessReplayBuffer, replay_buffer_kwargs={"success_fraction": settings["success_fraction"]}
        )
    policy_kwargs = dict(settings["policy_kwargs"])
    if algo in ("crar", "crar_novelty"):
        novelty = {"exploration": "novelty", "exploration_kwargs": settings["novelty"]} if algo == "crar_novelty" else {}
        return CRAR(
            "CnnPolicy",
            env,
            target_update_interval=settings["target_update_interval"],
            planning_depth=settings["planning_depth"],
            policy_kwargs=policy_kwargs,
            seed=seed,
            **novelty,
            **shared,
        )
    if algo == "dqn_sb3":
        return DQN("CnnPolicy", env, target_update_interval=dqn_target_update_interval(settings), seed=seed, **shared)
    net_arch = policy_kwargs.get("net_arch")
    q_hidden = net_arch if isinstance(net_arch, list) else (net_arch or {}).get("q", DEFAULT_NET_ARCH["q"])
    if settings.get("dqn_q_head", "crar") == "linear":
        q_hidden = []  # one linear layer from the features to the Q-values, as SB3's DQN
    if settings.get("dqn_optimizer", "crar") == "sb3":  # SB3's DQN defaults: Adam, gradients clipped at 10
        optimizer: dict[str, Any] = dict(max_grad_norm=10.0, optimizer_class=th.optim.Adam, optimizer_kwargs={})
    else:
        optimizer = dict(max_grad_norm=1.0, optimizer_class=th.optim.RMSprop, optimizer_kwargs=dict(alpha=0.9, eps=1e-4))
    encoder_kwargs = {
        **policy_kwargs.get("features_extractor_kwargs", {}),
        "latent_dim": policy_kwargs.get("latent_dim", 3),
    }
    encoder_kwargs.pop("features_dim", None)
    return DQN(
        "CnnPolicy",
        env,
        target_update_interval=dqn_target_update_interval(settings),
        max_grad_norm=optimizer["max_grad_norm"],
        policy_kwargs=dict(
            features_extractor_class=CRARCnnEncoder,
            features_extractor_kwargs=encoder_kwargs,
            net_arch=q_hidden,
            activation_fn=th.nn.Tanh,
            optimizer_class=optimizer["optimizer_class"],
            optimizer_kwargs=optimizer["optimizer_kwargs"],
        ),
        seed=seed,
        **shared,
    )


def dqn_target_update_interval(settings: dict[str, Any]) -> int:
    """
    DQN's ``target_update_interval`` (environment steps) for CRAR's (gradient steps).

    :param settings: with ``target_update_interval``, ``train_freq`` and ``gradient_steps``
    :return: environment steps between two refreshes of DQN's target network
    """
    train_freq, gradient_steps = int(settings.get("train_freq", 1)), int(settings.get("gradient_steps", 1))
    return max(1, round(settings["target_update_interval"] * train_freq / max(gradient_steps, 1)))


def gradient_steps_of(model: BaseAlgorithm) -> int:
    """
    :param model: the agent
    :return: its optimizer steps so far (PPO's ``_n_updates`` counts epochs: each is one step per minibatch)
    """
    if isinstance(model, PPO):
        minibatches = -(-model.n_steps * model.n_envs // model.batch_size)
        return int(model._n_updates) * minibatches
    return int(model._n_updates)


class EpsilonGreedy:
    """
    An agent's deterministic policy with a uniformly random action with probability ``epsilon`` (the same for every
    algorithm, PPO's included), for :func:`stable_baselines3.common.evaluation.evaluate_policy`.

    :param model: the agent
    :param epsilon: the random-action probability
    :param seed: the seed of the random actions
    """

    def __init__(self, model: BaseAlgorithm, epsilon: float, seed: int):
        self.model, self.epsilon, self.rng = model, epsilon, np.random.default_rng(seed)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> Any:
        actions, state = self.model.predict(observation, state, episode_start, deterministic=True)
        actions = np.array(actions, copy=True)
        random = self.rng.random(actions.shape) < self.epsilon
        n_actions = int(self.model.action_space.n)  # type: ignore[attr-defined]
        actions[random] = self.rng.integers(n_actions, size=int(random.sum()))
        return actions, state


def mean_return(model: BaseAlgorithm, env: VecEnv, n_episodes: int, epsilon: float = 0.0, seed: int = 0) -> float:
    """
    :param model: the agent
    :param env: the evaluation environment (a ``VecNormalize`` one first takes the training environment's statistics)
    :param n_episodes: number of episodes
    :param epsilon: probability of a uniformly random action instead of the deterministic policy's (0: deterministic)
    :param seed: the seed of the random actions
    :return: the mean return (unnormalised)
    """
    training_env = model.get_env()
    if isinstance(env, VecNormalize) and training_env is not None:
        sync_envs_normalization(training_env, env)
    agent: Any = model if epsilon == 0 else EpsilonGreedy(model, epsilon, seed)
    returns, _ = evaluate_policy(agent, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True)
    return float(np.mean(returns))


class ReturnCallback(BaseCallback):
    """
    The mean return of deterministic episodes every ``eval_freq`` environment steps.

    :param algo: the algorithm's name, the history's key
    :param eval_env: the evaluation environment
    :param eval_freq: environment steps between two evaluations
    :param n_episodes: episodes per evaluation
    :param history: receives ``{"timesteps", "gradient_steps", "<algo>", "seconds"}`` rows
    """

    def __init__(self, algo: str, eval_env: VecEnv, eval_freq: int, n_episodes: int, history: list[dict[str, Any]]):
        super().__init__()
        self.algo, self.eval_env, self.eval_freq, self.n_episodes, self.history = (
            algo,
            eval_env,
            eval_freq,
            n_episodes,
            history,
        )
        self.start = time.perf_counter()
        self.next_eval = eval_freq

    def _on_step(self) -> bool:
        # at the first step at or past each multiple of eval_freq (several environments add several steps at once)
        if self.eval_freq > 0 and self.num_timesteps >= self.next_eval:
            self.next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
            value = mean_return(self.model, self.eval_env, self.n_episodes)
            row = {
                "timesteps": self.num_timesteps,
                "gradient_steps": gradient_steps_of(self.model),
                self.algo: value,
                "seconds": round(time.perf_counter() - self.start, 1),
            }
            self.history.append(row)
            print(f"{self.algo} step {self.num_timesteps} ({row['seconds']:.0f} s) mean return {value:.3f}", flush=True)
        return True


def agent_settings(algo: str, env_id: str, args: argparse.Namespace) -> dict[str, Any]:
    """
    The settings of one CRAR or DQN run (not ``ppo_zoo``): the zoo's entry for ``env_id`` with the command line's
    changes (length, buffer, tile size, the encoder flags, the dqn flags, crar_novelty's ``--novelty``, the replay
    buffer's ``--success-fraction``).

    :param algo: ``crar``, ``crar_novelty``, ``dqn`` or ``dqn_sb3``
    :param env_id: a MiniGrid id with an entry in ``zoo_configs/crar.yml``
    :param args: the command-line settings (:func:`build_parser`)
    :return: the settings, as :func:`make_model` takes them
    """
    settings = zoo_settings(env_id)
    if args.timesteps is not None:
        settings["n_timesteps"] = args.timesteps
    for name in ("buffer_size", "learning_starts"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    if args.tile_size is not None:
        settings["tile_size"] = args.tile_size
    if args.latent_dim is not None:
        settings["policy_kwargs"] = {**settings["policy_kwargs"], "latent_dim": args.latent_dim}
    given = {  # the encoder flags given, as CRARCnnEncoder's arguments
        "net_arch": args.encoder_net_arch,
        "activation_fn": None if args.encoder_activation is None else ACTIVATIONS[args.encoder_activation],
        "input_range": None if args.input_range is None else tuple(args.input_range),
    }
    if changes := {key: value for key, value in given.items() if value is not None}:
        extractor = {**settings["policy_kwargs"].get("features_extractor_kwargs", {}), **changes}
        settings["policy_kwargs"] = {**settings["policy_kwargs"], "features_extractor_kwargs": extractor}
    if algo == "dqn":
        settings["dqn_q_head"], settings["dqn_optimizer"] = args.dqn_q_head, args.dqn_optimizer
    if args.success_fraction is not None:
        settings["success_fraction"] = args.success_fraction
    if algo == "crar_novelty":
        # every setting of the option, the defaults included, so that the record does not depend on them
        settings["novelty"] = dataclasses.asdict(NoveltyExploration.from_kwargs({**NOVELTY, **args.novelty}))
    return settings


def run(algo: str, env_id: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """
    Train one agent, score it, write its result file.

    :param algo: one of :data:`ALGOS`
    :param env_id: a MiniGrid id
    :param seed: the run's seed
    :param args: the command-line settings
    :return: the result
    """
    meta = run_metadata()
    model: BaseAlgorithm
    if algo == "ppo_zoo":
        settings = zoo_ppo_settings(env_id)
        if args.timesteps is not None:
            settings["n_timesteps"] = args.timesteps
        model, env, eval_env = make_ppo(settings, env_id, seed)
        recorded = {**settings, "observation_shape": list(env.observation_space.shape or ())}
    else:
        settings = agent_settings(algo, env_id, args)
        env = make_env(env_id, settings["tile_size"], seed)
        eval_env = make_env(env_id, settings["tile_size"], seed + EVAL_SEED_OFFSET)
        model = make_model(algo, settings, env, seed)
        if isinstance(model, CRAR) and args.final_depths:  # each depth checked against the action space before training
            for depth in args.final_depths:
                model.planning_depth = depth
            model.planning_depth = settings["planning_depth"]
        recorded = {
            **{k: v for k, v in settings.items() if k != "policy_kwargs"},
            "policy_kwargs": repr(settings["policy_kwargs"]),
            "observation_shape": list(env.observation_space.shape or ()),
            "dqn_target_update_interval": dqn_target_update_interval(settings),
        }
    timesteps = int(settings["n_timesteps"])
    history: list[dict[str, Any]] = []
    start = time.perf_counter()
    model.learn(timesteps, callback=ReturnCallback(algo, eval_env, args.eval_freq, args.eval_episodes, history))
    train_seconds = time.perf_counter() - start
    # the training episodes (epsilon-greedy, or PPO's sampled actions), from the Monitors: did exploration ever reach
    # the goal?
    episode_returns = np.concatenate([np.asarray(r, dtype=float) for r in env.env_method("get_episode_rewards")])
    training = {"episodes": len(episode_returns), "episodes_reaching_goal": int(np.sum(episode_returns > 0))}
    explorer = getattr(model, "_explorer", None)
    if explorer is not None:  # crar_novelty: the episodes begun after learning_starts, and those that explored
        training |= {
            "episodes_after_learning_starts": explorer.episodes_started,
            "novelty_episodes": explorer.episodes_explored,
        }
    final = {algo: mean_return(model, eval_env, args.final_episodes)}
    final_epsilon = {algo: mean_return(model, eval_env, args.final_episodes, FINAL_EPSILON, seed)}
    by_depth: dict[str, float] = {}
    if args.final_depths and isinstance(model, CRAR):  # after the two scores above, which they leave as they were
        trained_depth = model.planning_depth
        for depth in args.final_depths:
            model.planning_depth = depth
            by_depth[str(depth)] = mean_return(model, eval_env, args.final_episodes)
        model.planning_depth = trained_depth
    meta["wall_seconds"] = round(time.perf_counter() - start, 1)
    result = {
        "experiment": "minigrid",
        "kind": algo,
        "seed": seed,
        "env_id": env_id,
        "meta": meta,
        "settings": {
            **recorded,
            "env_id": env_id,
            "eval_freq": args.eval_freq,
            "eval_episodes": args.eval_episodes,
            "final_episodes": args.final_episodes,
        },
        "history": history,
        "final": final,
        "final_epsilon": {"epsilon": FINAL_EPSILON, **final_epsilon},
        **({"final_by_depth": by_depth} if by_depth else {}),
        "training": training,
        "speed": {"train_seconds": round(train_seconds, 1), "steps_per_second": round(timesteps / train_seconds, 2)},
    }
    write_json(args.output_dir / "runs" / env_id / f"{algo}_seed{seed}.json", result)
    print(
        f"{algo} {env_id} seed {seed}: final mean return {final[algo]:.3f} (epsilon {FINAL_EPSILON}: "
        f"{final_epsilon[algo]:.3f}; {train_seconds:.0f} s; "
        f"{training['episodes_reaching_goal']} of {training['episodes']} training episodes reached the goal)"
        + "".join(f"; planning depth {depth}: {value:.3f}" for depth, value in by_depth.items()),
        flush=True,
    )
    return result


ALGO_LABELS = {
    "crar": "CRAR",
    "crar_novelty": "CRAR, novelty exploration",
    "dqn": "DQN, CRAR's encoder",
    "dqn_sb3": "DQN, SB3's CnnPolicy",
    "ppo_zoo": "PPO, the zoo's settings (flat symbolic obs)",
}


#: The settings that one agent's seeds in one folder must share, with the value a file without the key ran.
AGENT_SETTINGS: dict[str, Any] = {
    "policy_kwargs": None,
    "tile_size": None,
    "buffer_size": None,
    "learning_starts": None,
    "novelty": None,
    "dqn_q_head": "crar",
    "dqn_optimizer": "crar",
    "success_fraction": None,
}


def aggregate_runs(folder: Path, output_dir: Path, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """
    Statistics over the seeds present in one environment's folder of run files: per algorithm, the final return's
    mean and IQM with 95 % stratified-bootstrap intervals (rliable) and the training time; CRAR against each other
    algorithm (probability of improvement, whether the mean intervals separate); per evaluation, the mean return with
    its interval (:func:`examples.stats.mean_band`). ``crar_novelty``, where present, is compared with every agent
    but CRAR too.

    :param folder: ``<output-dir>/runs/<env>``
    :param output_dir: where ``summary.json``, ``summary.md`` and ``returns.png`` go
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: the summary
    """
    runs = experiment_runs(folder, "minigrid")

    def setting(run: dict[str, Any], key: str) -> str:
        value = run["settings"].get(key)
        return str(int(float(value))) if key == "n_timesteps" else str(value)  # 1e5 from the zoo file == 100000

    settings = {key: sorted({setting(run, key) for run in runs}) for key in ("env_id", "n_timesteps", "eval_freq")}
    if any(len(values) > 1 for values in settings.values()):
        raise SystemExit(f"{folder} mixes runs of different settings: {settings}")
    # one agent's seeds pooled under one label must share its settings: a --latent-dim or --dqn-q-head run written
    # beside the default ones is refused, not averaged with them (files from before the dqn_* flags ran their default)
    for kind in sorted({run["kind"] for run in runs}):
        of_kind = [run["settings"] for run in runs if run["kind"] == kind]
        mixed = {
            key: values
            for key in AGENT_SETTINGS
            if len(values := sorted({json.dumps(s.get(key, AGENT_SETTINGS[key]), sort_keys=True) for s in of_kind})) > 1
        }
        if mixed:
            raise SystemExit(f"{folder} mixes runs of {kind} with different settings: {mixed}")
    summary: dict[str, Any] = {
        "env_id": runs[0]["env_id"],
        "timesteps": int(float(runs[0]["settings"]["n_timesteps"])),
        "final_episodes": runs[0]["settings"]["final_episodes"],
        "runs": [{"file": run["file"], "argv": run["meta"]["argv"], "commit": run["meta"]["commit"]} for run in runs],
        "algos": {},
        "comparisons": [],
    }
    for algo in ALGOS:
        mine = [run for run in runs if run["kind"] == algo]
        if not mine:
            continue
        entry: dict[str, Any] = {
            "seeds": [int(run["seed"]) for run in mine],
            "final_return": interval_estimates([run["final"][algo] for run in mine], reps, seed),
            "train_seconds": [run["speed"]["train_seconds"] for run in mine],
            # the final score with FINAL_EPSILON random actions (None for runs that predate it)
            "final_return_epsilon": (
                interval_estimates([run["final_epsilon"][algo] for run in mine], reps, seed)
                if all("final_epsilon" in run for run in mine)
                else None
            ),
            # per seed, "reached / episodes" of the training episodes (None for runs that predate the count)
            "training_goal": [
                f"{run['training']['episodes_reaching_goal']}/{run['training']['episodes']}" if "training" in run else None
                for run in mine
            ],
            # the share of the training episodes that reached the goal, over seeds (None for runs that predate it)
            "training_goal_share": (
                interval_estimates(
                    [run["training"]["episodes_reaching_goal"] / run["training"]["episodes"] for run in mine], reps, seed
                )
                if all("training" in run for run in mine)
                else None
            ),
        }
        steps = [row["timesteps"] for row in mine[0]["history"]]
        if steps and all([row["timesteps"] for row in run["history"]] == steps for run in mine):
            curves = np.array([[row[algo] for row in run["history"]] for run in mine])
            entry["curve"] = {"timesteps": steps, **mean_band(curves, reps, seed)}
        summary["algos"][algo] = entry
    # CRAR against each other agent, and CRAR with novelty exploration against each other agent
    for reference in (algo for algo in ("crar", "crar_novelty") if algo in summary["algos"]):
        ours = summary["algos"][reference]
        skip = {"crar", "crar_novelty"} if reference == "crar" else {reference}
        for other in (algo for algo in summary["algos"] if algo not in skip):
            a, b = ours["final_return"], summary["algos"][other]["final_return"]
            row = compare_means(reference, a, other, b, "final return", reps, seed, digits=3)
            row["train_time_ratio"] = float(np.mean(ours["train_seconds"]) / np.mean(summary["algos"][other]["train_seconds"]))
            row["sentence"] += f"; training time {reference} / {other} {row['train_time_ratio']:.2f}"
            summary["comparisons"].append(row)
    write_summary(output_dir, summary, summary_markdown(summary))
    plot_returns(summary, output_dir / "returns.png")
    return summary


def summary_markdown(summary: dict[str, Any]) -> str:
    """
    :param summary: from :func:`aggregate_runs`
    :return: a Markdown table (final return per algorithm, mean and IQM with 95 % intervals) and the comparisons
    """
    lines = [
        f"{summary['env_id']}, {summary['timesteps']} environment steps: mean return of {summary['final_episodes']} "
        "deterministic episodes after training, mean and IQM over seeds with 95 % stratified-bootstrap intervals.",
        "",
        f"| algorithm | seeds | final return: mean | IQM | with epsilon {FINAL_EPSILON}: mean | training time (s), mean "
        "| training episodes reaching the goal | their share: mean |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for algo, entry in summary["algos"].items():
        est, noisy, share = entry["final_return"], entry.get("final_return_epsilon"), entry.get("training_goal_share")
        reached = ", ".join("-" if count is None else count for count in entry.get("training_goal", []))
        shared = "-" if share is None else interval_text(share, "mean", 3)
        lines.append(
            f"| {algo} | {len(entry['seeds'])} ({', '.join(map(str, entry['seeds']))}) | {interval_text(est, 'mean', 3)} | "
            f"{interval_text(est, 'iqm', 3)} | {'-' if noisy is None else interval_text(noisy, 'mean', 3)} | "
            f"{np.mean(entry['train_seconds']):.0f} | {reached} | {shared} |"
        )
    lines += ["", *[f"- {row['sentence']}" for row in summary["comparisons"]], ""]
    return "\n".join(lines)


def plot_returns(summary: dict[str, Any], path: Path) -> Path:
    """
    The evaluation return against environment steps: per algorithm, the mean over seeds with its 95 % band.

    :param summary: from :func:`aggregate_runs`
    :param path: the PNG
    :return: the path
    """
    from sb3_crar.plotting import new_figure, save_figure

    fig = new_figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for algo, entry in summary["algos"].items():
        if "curve" not in entry:
            continue
        curve = entry["curve"]
        ci = np.array(curve["ci"])
        label = f"{ALGO_LABELS.get(algo, algo)} ({len(entry['seeds'])} seeds)"
        (line,) = ax.plot(curve["timesteps"], curve["mean"], marker=".", label=label)
        ax.fill_between(curve["timesteps"], ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean return, deterministic episodes")
    ax.set_title(f"{summary['env_id']} (mean over seeds, 95% CI)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    """
    The command line of this script.

    :return: the parser (its ``--novelty`` values still ``KEY=VALUE`` strings: :func:`main` parses them)
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", nargs="+", default=[ENVS[0]], help=f"MiniGrid ids (default {ENVS[0]}; the zoo has {ENVS})")
    parser.add_argument("--algo", nargs="+", choices=ALGOS, default=["crar", "dqn"], help="agents to train")
    parser.add_argument("--seed", type=int, nargs="+", default=[0, 1, 2], help="seeds (one result file per algo, env, seed)")
    parser.add_argument("--timesteps", type=int, default=None, help="environment steps (default: the zoo's n_timesteps)")
    parser.add_argument("--buffer-size", type=int, default=None, help="replay buffer size (default: the zoo's)")
    parser.add_argument("--learning-starts", type=int, default=None, help="random steps before training (default: the zoo's)")
    parser.add_argument("--tile-size", type=int, default=None, help="pixels per grid cell (default: the zoo's, 8)")
    parser.add_argument(
        "--latent-dim",
        type=int,
        default=None,
        help="features of the abstract state of crar, crar_novelty and dqn (default: the zoo's, 8)",
    )
    parser.add_argument(
        "--encoder-net-arch",
        type=int,
        nargs="+",
        default=None,
        metavar="UNITS",
        help="hidden layers of the encoder between its convolutions and the abstract state, for crar, crar_novelty and "
        "dqn (default: the appendix's 200 100 50 10, tanh)",
    )
    parser.add_argument(
        "--encoder-activation",
        choices=sorted(ACTIVATIONS),
        default=None,
        help="the encoder's activation, for crar, crar_novelty and dqn (default: the paper's tanh; relu as SB3's NatureCNN)",
    )
    parser.add_argument(
        "--input-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("LOW", "HIGH"),
        help="the interval the encoder maps the [0, 1] images to, for crar, crar_novelty and dqn (default: the paper's "
        "-1 1; 0 1 as SB3's NatureCNN)",
    )
    parser.add_argument(
        "--dqn-q-head",
        choices=("crar", "linear"),
        default="crar",
        help="dqn's Q head: CRAR's (dense 20, 50, 20, tanh, or the entry's net_arch; the default) or one linear layer "
        "(SB3's DQN)",
    )
    parser.add_argument(
        "--dqn-optimizer",
        choices=("crar", "sb3"),
        default="crar",
        help="dqn's optimizer: CRAR's (RMSprop, rho 0.9, eps 1e-4, gradients clipped at 1.0; the default) or SB3's "
        "DQN's (Adam, clipped at 10)",
    )
    parser.add_argument(
        "--success-fraction",
        type=float,
        default=None,
        help="share of each batch drawn from the transitions of the training episodes that reached the goal "
        "(sb3_crar.buffers.SuccessReplayBuffer, beyond the paper; default: none, SB3's uniform replay buffer)",
    )
    parser.add_argument(
        "--final-depths",
        type=int,
        nargs="+",
        default=[],
        metavar="D",
        help="crar and crar_novelty: also score the final model's deterministic policy at these planning depths "
        "(0: argmax of Q, without the model), recorded as final_by_depth",
    )
    parser.add_argument("--eval-freq", type=int, default=10_000, help="environment steps between evaluations (0: none)")
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation")
    parser.add_argument("--final-episodes", type=int, default=100, help="episodes of the final score")
    parser.add_argument(
        "--novelty",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=f"crar_novelty's exploration_kwargs changed from {NOVELTY} (e.g. episode_fraction=0.25)",
    )
    parser.add_argument(
        "--aggregate", type=Path, default=None, help="only aggregate the run files of this folder (one environment)"
    )
    add_common_arguments(parser, "results/minigrid")
    return parser


def check_encoder_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """
    Refuse an encoder or DQN flag out of its range or given to an agent that builds its own.

    :param parser: the parser, whose ``error`` exits with the message
    :param args: the parsed command line
    """
    if args.latent_dim is not None and args.latent_dim < 1:
        parser.error(f"--latent-dim: features of the abstract state, an integer >= 1, got {args.latent_dim}")
    if args.encoder_net_arch is not None and min(args.encoder_net_arch) < 1:
        parser.error(f"--encoder-net-arch: hidden layer sizes, integers >= 1, got {args.encoder_net_arch}")
    if args.input_range is not None and not (
        np.isfinite(args.input_range).all() and args.input_range[0] < args.input_range[1]
    ):
        parser.error(f"--input-range: LOW HIGH, finite numbers with LOW < HIGH, got {args.input_range}")
    others = [algo for algo in args.algo if algo in ("dqn_sb3", "ppo_zoo")]  # they build their own encoders
    for flag in ("latent_dim", "encoder_net_arch", "encoder_activation", "input_range"):
        if getattr(args, flag) is not None and others:
            name = "--" + flag.replace("_", "-")
            parser.error(f"{name}: a setting of crar, crar_novelty and dqn only, not of {', '.join(others)}")
    not_dqn = [algo for algo in args.algo if algo != "dqn"]
    for flag in ("dqn_q_head", "dqn_optimizer"):
        if getattr(args, flag) != "crar" and not_dqn:
            name = "--" + flag.replace("_", "-")
            parser.error(f"{name}: a setting of dqn only, not of {', '.join(not_dqn)}")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """
    Refuse, before anything trains, a flag out of its range or given to an agent it does not apply to.

    :param parser: the parser, whose ``error`` exits with the message
    :param args: the parsed command line
    """
    check_encoder_arguments(parser, args)
    if args.final_depths:
        if min(args.final_depths) < 0:
            parser.error(f"--final-depths: planning depths, integers >= 0, got {args.final_depths}")
        if not_crar := [algo for algo in args.algo if algo not in ("crar", "crar_novelty")]:
            parser.error(f"--final-depths: a setting of crar and crar_novelty only, not of {', '.join(not_crar)}")
    if args.success_fraction is not None:
        if not 0 <= args.success_fraction <= 1:
            parser.error(f"--success-fraction: a share of the batch, in [0, 1], got {args.success_fraction}")
        if "ppo_zoo" in args.algo:
            parser.error(
                "--success-fraction: a setting of the replay buffers of crar, crar_novelty, dqn and dqn_sb3, not ppo_zoo"
            )
    if "ppo_zoo" in args.algo:
        for env_id in args.env:
            zoo_ppo_settings(env_id)  # every environment has an entry, before anything trains
        ignored = [flag for flag in ("buffer_size", "learning_starts", "tile_size") if getattr(args, flag) is not None]
        if ignored and set(args.algo) == {"ppo_zoo"}:
            flags = ", ".join("--" + flag.replace("_", "-") for flag in ignored)
            parser.error(f"{flags}: not a setting of --algo ppo_zoo (the zoo's PPO entry sets its own)")


def main() -> None:
    parser = build_parser()
    args = parser.parse_args()
    args.output_dir = Path(args.output_dir)
    args.novelty = parse_settings(parser, "--novelty", args.novelty)
    if args.aggregate is not None:
        print(summary_markdown(aggregate_runs(args.aggregate, args.output_dir)))
        return
    check_arguments(parser, args)
    set_threads(args.threads)
    for env_id in args.env:
        for seed in args.seed:
            for algo in args.algo:
                run(algo, env_id, seed, args)


if __name__ == "__main__":
    main()
