"""
Run CRAR through rl-baselines3-zoo (the ``rl_zoo3`` package), unmodified.

``rl_zoo3`` picks its algorithms from ``rl_zoo3.utils.ALGOS`` and its Optuna samplers from
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``. This launcher adds ``"crar"`` to both (and to
``HYPERPARAMS_CONVERTER``, used by ``--trial-id``), imports :mod:`crar_envs` so that the ``CRAR/...``
environments are registered, then hands the command line to the zoo's own ``train`` or ``enjoy``::

    python -m sb3_crar.zoo train --env CRAR/Catcher-v0 -f logs
    python -m sb3_crar.zoo enjoy --env CRAR/Catcher-v0 -f logs --no-render
    python -m sb3_crar.zoo optimize --env CartPole-v1 --storage crar_cartpole.log --study-name crar-cartpole

Every zoo flag passes through. Only defaults change: ``--algo crar`` when no ``--algo`` is given;
``-conf`` defaults to the repository's hyperparameter file ``zoo_configs/crar.yml``, which the package ships as
``sb3_crar.zoo_configs`` (so an installed wheel has it too; the zoo would look for a ``crar.yml`` inside its own
package); ``enjoy`` reads
``-f logs`` (the zoo's training folder) rather than downloading from the Hugging Face hub; ``optimize`` is
``train`` with ``--optimize-hyperparameters``. A ``--storage`` path ending in ``.log`` is an Optuna journal file,
which several workers on one machine can share (the zoo's own support).
"""

import ast
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import crar_envs  # noqa: F401  (registers the CRAR/... environments)
import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS

from sb3_crar.crar import CRAR

ALGO = "crar"
COMMANDS = ("train", "enjoy", "optimize")
#: The hyperparameter file: ``zoo_configs/crar.yml``, installed as package data of ``sb3_crar.zoo_configs``
#: (``[tool.setuptools.package-dir]`` in pyproject.toml).
CONFIG_PACKAGE = "sb3_crar.zoo_configs"
CONFIG_NAME = "crar.yml"
#: Prefix of the sampled loss weights in the Optuna trial's parameters.
LOSS_WEIGHT_PREFIX = "loss_weight_"


def default_config() -> Path | None:
    """
    The default hyperparameter file: ``crar.yml`` among the ``sb3_crar.zoo_configs`` resources, wherever the package
    is installed (an editable checkout, where it is the repository's ``zoo_configs/crar.yml``, or a wheel).

    :return: its path, or None if the installed package lacks it
    """
    resource = resources.files(CONFIG_PACKAGE) / CONFIG_NAME
    if not resource.is_file():
        return None
    return Path(str(resource))


def _study_defaults(study: optuna.Study | None, key: str) -> dict[str, Any]:
    """
    The dict hyperparameter ``key`` of the configuration, as the zoo stored it (``str(value)``) in the study's
    user attributes before the first trial; empty if missing or not a literal.

    :param study: the study (None: no study)
    :param key: ``policy_kwargs`` or ``loss_weights``
    :return: a fresh dict
    """
    try:
        value = ast.literal_eval(study.user_attrs.get(key, "{}")) if study is not None else {}
    except (ValueError, SyntaxError):
        return {}
    return dict(value) if isinstance(value, dict) else {}


def convert_crar_params(
    sampled_params: dict[str, Any],
    policy_kwargs: dict[str, Any] | None = None,
    loss_weights: dict[str, float] | None = None,
) -> dict[str, Any]:
    """
    Turn an Optuna trial's parameters into CRAR keyword arguments (``HYPERPARAMS_CONVERTER["crar"]``).

    :param sampled_params: the trial's parameters (``loss_weight_<term>``, ``latent_dim``, CRAR arguments)
    :param policy_kwargs: the configuration's ``policy_kwargs``, updated with the sampled ``latent_dim``
    :param loss_weights: the configuration's ``loss_weights``, updated with the sampled weights
    :return: keyword arguments for :class:`~sb3_crar.crar.CRAR`
    """
    hyperparams = dict(sampled_params)
    weights = dict(loss_weights or {})
    for name in [k for k in hyperparams if k.startswith(LOSS_WEIGHT_PREFIX)]:
        weights[name[len(LOSS_WEIGHT_PREFIX) :]] = hyperparams.pop(name)
    if weights:
        hyperparams["loss_weights"] = weights
    kwargs = dict(policy_kwargs or {})  # a fresh dict: the configuration's stays as it is
    if "latent_dim" in hyperparams:
        kwargs["latent_dim"] = hyperparams.pop("latent_dim")
    if kwargs:
        hyperparams["policy_kwargs"] = kwargs
    return hyperparams


def sample_crar_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for CRAR hyperparameters (``HYPERPARAMS_SAMPLER["crar"]``). The configuration's ``policy_kwargs`` and
    ``loss_weights`` are kept and only the sampled entries change; ``latent_dim`` is not sampled for a structured
    abstract state (``latent_channels`` set), which ignores it, nor when ``features_extractor_kwargs`` fixes the
    number of features (``features_dim``), which a different ``latent_dim`` would contradict.

    :param trial: the Optuna trial
    :param n_actions: size of a continuous action space (unused: CRAR has discrete actions)
    :param n_envs: number of environments (unused)
    :param additional_args: the zoo's extra information (unused)
    :return: keyword arguments for :class:`~sb3_crar.crar.CRAR`
    """
    study = getattr(trial, "study", None)
    policy_kwargs = _study_defaults(study, "policy_kwargs")
    params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 5e-5, 2e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 128]),
        "gamma": trial.suggest_categorical("gamma", [0.8, 0.9, 0.95, 0.98, 0.99]),
        "target_update_interval": trial.suggest_categorical("target_update_interval", [100, 500, 1000, 2000, 5000]),
        "planning_depth": trial.suggest_int("planning_depth", 0, 3),
    }
    for term, low, high in (("successive_pairs", 0.01, 1.0), ("random_pairs", 0.1, 2.0)):
        name = LOSS_WEIGHT_PREFIX + term
        params[name] = trial.suggest_float(name, low, high, log=True)
    extractor_kwargs = policy_kwargs.get("features_extractor_kwargs") or {}
    fixed = isinstance(extractor_kwargs, dict) and ("features_dim" in extractor_kwargs or "latent_dim" in extractor_kwargs)
    if policy_kwargs.get("latent_channels") is None and not fixed:
        params["latent_dim"] = trial.suggest_int("latent_dim", 2, 8)
    return convert_crar_params(params, policy_kwargs, _study_defaults(study, "loss_weights"))


def load_trial(
    manager: Any, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True
) -> dict[str, Any]:
    """
    The zoo's ``ExperimentManager.load_trial`` (what ``train --trial-id`` and ``--storage`` without a trial read), for
    CRAR with the configuration kept: the zoo converts a trial's sampled parameters alone, and the ``policy_kwargs``
    and ``loss_weights`` it gets then replace the configuration's whole dicts (a MiniGrid entry would lose its
    ``features_extractor_kwargs``, so the final run would build another network than its trials). Here the sampled
    entries update the configuration's, recorded in the study, as they did in the trial (:func:`sample_crar_params`).
    Other algorithms and ``convert=False`` get the zoo's own.

    :param manager: the zoo's ``ExperimentManager``
    :param storage: the study's storage (a ``.log`` journal file or a database URL)
    :param study_name: the study
    :param trial_id: the trial's number (None: the best trial)
    :param convert: whether to convert the parameters into the algorithm's arguments
    :return: the algorithm's arguments (or the raw parameters when not converting)
    """
    if manager.algo != ALGO or not convert:
        return _ZOO_LOAD_TRIAL(manager, storage, study_name, trial_id, convert)
    params = _ZOO_LOAD_TRIAL(manager, storage, study_name, trial_id, convert=False)
    backend = JournalStorage(JournalFileBackend(storage)) if storage.endswith(".log") else storage  # as the zoo opens it
    study = optuna.load_study(storage=backend, study_name=study_name)
    return convert_crar_params(params, _study_defaults(study, "policy_kwargs"), _study_defaults(study, "loss_weights"))


#: The zoo's own ``ExperimentManager.load_trial``, which :func:`load_trial` calls (the original even when this module
#: is imported again after :func:`register` replaced it).
_ZOO_LOAD_TRIAL = getattr(ExperimentManager.load_trial, "zoo_load_trial", ExperimentManager.load_trial)
load_trial.zoo_load_trial = _ZOO_LOAD_TRIAL  # type: ignore[attr-defined]


def register() -> None:
    """Add ``"crar"`` to the zoo's algorithms, samplers and converters, and :func:`load_trial` to it (idempotent)."""
    ALGOS[ALGO] = CRAR
    HYPERPARAMS_SAMPLER[ALGO] = sample_crar_params
    HYPERPARAMS_CONVERTER[ALGO] = convert_crar_params
    ExperimentManager.load_trial = load_trial  # type: ignore[method-assign, assignment]


def _has_flag(flags: list[str], *names: str) -> bool:
    return any(flag == name or flag.startswith(f"{name}=") for flag in flags for name in names)


def zoo_argv(command: str, flags: list[str]) -> list[str]:
    """
    The zoo's command line for ``command``: ``flags`` with this launcher's defaults added where missing.

    :param command: ``train``, ``enjoy`` or ``optimize``
    :param flags: the user's zoo flags
    :return: the flags to give to ``rl_zoo3.train.train`` or ``rl_zoo3.enjoy.enjoy``
    """
    if command not in COMMANDS:
        raise ValueError(f"command: expected one of {COMMANDS}, got {command!r}")
    flags = list(flags)
    if not _has_flag(flags, "--algo"):
        flags = ["--algo", ALGO, *flags]
    if command == "enjoy":
        if not _has_flag(flags, "-f", "--folder"):
            flags += ["-f", "logs"]
        return flags
    if not _has_flag(flags, "-conf", "--conf-file", "--conf"):
        config = default_config()
        if config is None:
            raise FileNotFoundError(f"{CONFIG_NAME} not found in the installed sb3_crar package: pass -conf FILE")
        flags += ["-conf", str(config)]
    if command == "optimize" and not _has_flag(flags, "-optimize", "--optimize-hyperparameters"):
        flags.append("--optimize-hyperparameters")
    return flags


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_crar.zoo train|enjoy|optimize [zoo flags...]``.

    :param argv: the arguments after the program name (default: ``sys.argv[1:]``)
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        print(__doc__)
        raise SystemExit(0 if argv and argv[0] in ("-h", "--help") else 2)
    command, flags = argv[0], argv[1:]
    register()
    sys.argv = [f"python -m sb3_crar.zoo {command}", *zoo_argv(command, flags)]
    if command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        enjoy()
    else:
        from rl_zoo3.train import train

        train()


if __name__ == "__main__":
    main()
