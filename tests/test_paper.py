"""The paper's settings (sb3_crar.paper): the zoo's hyperparameter file and CRAR's defaults agree with them."""

import ast
import inspect
from pathlib import Path
from typing import Any

import pytest
import torch as th
import yaml
from stable_baselines3.common.env_util import make_vec_env

from sb3_crar import CRAR
from sb3_crar.losses import DEFAULT_LOSS_WEIGHTS
from sb3_crar.paper import CATCHER, EXPERIMENTS, KEY_MAZE, RMSPROP_EPS, RMSPROP_RHO, SIMPLE_MAZE

ROOT = Path(__file__).resolve().parents[1]
#: The experiments with an entry in the zoo's hyperparameter file.
ZOO_EXPERIMENTS = [CATCHER, SIMPLE_MAZE, KEY_MAZE]


def zoo_config() -> dict[str, Any]:
    """The zoo's hyperparameter file, found as ``python -m sb3_crar.zoo`` finds it (else where it may be)."""
    try:
        from sb3_crar.zoo import default_config

        path = default_config()
    except ImportError:  # the zoo extra is not installed
        path = None
    candidates = [path] if path is not None else [ROOT / "sb3_crar" / "crar.yml", ROOT / "zoo_configs" / "crar.yml"]
    found = next((p for p in candidates if p.is_file()), None)
    if found is None:
        pytest.skip(f"no crar.yml (looked in {candidates})")
    return yaml.safe_load(found.read_text())


def policy_kwargs_of(text: str) -> dict[str, Any]:
    """The zoo's ``"dict(latent_dim=3)"`` as a dictionary, without evaluating code."""
    call = ast.parse(text, mode="eval").body
    assert isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "dict" and not call.args
    return {keyword.arg: ast.literal_eval(keyword.value) for keyword in call.keywords if keyword.arg is not None}


def effective(key: str, value: Any) -> Any:
    """What CRAR makes of a keyword argument: the loss weights merged with the defaults."""
    return {**DEFAULT_LOSS_WEIGHTS, **value} if key == "loss_weights" else value


def differences() -> list[tuple[str, str, Any, Any]]:
    """Every CRAR keyword argument of an experiment that the zoo's entry sets (or defaults) to another value."""
    config = zoo_config()
    defaults = {name: p.default for name, p in inspect.signature(CRAR.__init__).parameters.items()}
    found = []
    for experiment in ZOO_EXPERIMENTS:
        entry = dict(config[experiment.env_id])
        if "policy_kwargs" in entry:
            entry["policy_kwargs"] = policy_kwargs_of(entry["policy_kwargs"])
        for key, value in experiment.crar.items():
            zoo_value = entry.get(key, {} if key in ("loss_weights", "policy_kwargs") else defaults[key])
            if effective(key, zoo_value) != effective(key, value):
                found.append((experiment.env_id, key, value, zoo_value))
    return found


def test_the_zoo_config_agrees_with_the_paper_except_where_it_follows_the_reference_code():
    by_experiment = {e.env_id: e for e in ZOO_EXPERIMENTS}
    for env_id, key, value, zoo_value in differences():
        reference = by_experiment[env_id].reference_code
        assert key in reference and reference[key] == zoo_value, f"{env_id} {key}: paper {value!r}, crar.yml {zoo_value!r}"


def test_the_zoo_config_is_the_papers_setting():
    """Every CRAR argument of the presets, simple maze's learning-rate interval included (the appendix: x 0.9 every
    2000 gradient steps; the reference code's 5000 is recorded in the preset, not used)."""
    assert differences() == []


def test_crar_defaults_are_the_reference_codes_optimizer(make_crar):
    model = make_crar(buffer_size=10, seed=0)
    optimizer = model.policy.optimizer
    assert isinstance(optimizer, th.optim.RMSprop)
    assert optimizer.defaults["alpha"] == RMSPROP_RHO and optimizer.defaults["eps"] == RMSPROP_EPS
    for key in ("learning_rate", "batch_size", "gamma", "target_update_interval", "max_grad_norm"):
        assert getattr(model, key) == KEY_MAZE.crar[key], key


def test_crar_kwargs_are_copies_and_update_dictionaries():
    kwargs = KEY_MAZE.crar_kwargs(loss_weights={"mf": 0.5}, planning_depth=2)
    assert kwargs["loss_weights"] == {"successive_pairs": 1.0, "mf": 0.5} and kwargs["planning_depth"] == 2
    kwargs["policy_kwargs"]["latent_channels"] = 7
    assert KEY_MAZE.crar["policy_kwargs"] == {"latent_channels": 3} and KEY_MAZE.crar["loss_weights"] == {
        "successive_pairs": 1.0
    }
    assert SIMPLE_MAZE.crar_kwargs(loss_weights={"successive_pairs": 0.0})["loss_weights"] == {"successive_pairs": 0.0}


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_every_experiment_builds_an_agent(name):
    experiment = EXPERIMENTS[name]
    assert experiment.name == name
    env = make_vec_env(experiment.env_id, n_envs=1, seed=0, env_kwargs=experiment.env_kwargs)
    model = CRAR("CnnPolicy", env, buffer_size=10, seed=0, **experiment.crar_kwargs())
    assert model.lr_decay_factor == experiment.crar["lr_decay_factor"]
    assert model.loss_weights["successive_pairs"] == experiment.crar["loss_weights"]["successive_pairs"]
