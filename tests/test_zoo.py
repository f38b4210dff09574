"""
CRAR through the real rl-baselines3-zoo, via ``python -m sb3_crar.zoo``: train, load, enjoy, a 2-trial Optuna study;
as an installed package uses it: the default hyperparameters are package data (no ``-conf`` needed), and two
``optimize`` workers share one Optuna study through a journal file (``--storage study.log``).
"""

import shutil
import subprocess
import sys
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

from sb3_crar import CRAR, zoo  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "zoo_configs" / "crar.yml"
# A few hundred steps, a tiny memory, one torch thread: each run takes seconds.
TINY = ["-n", "100", "-params", "buffer_size:500", "learning_starts:50", "--num-threads", "1", "--seed", "0"]


def zoo_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_crar.zoo", *args]


def run_zoo(*args: str, cwd: Path) -> str:
    """Run ``python -m sb3_crar.zoo ARGS`` in ``cwd``; fail with its output if it fails."""
    proc = subprocess.run(zoo_command(*args), cwd=cwd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


# -- the launcher's arguments and the Optuna sampler ----------------------------------------------------------------
def test_zoo_argv_defaults():
    flags = zoo.zoo_argv("train", ["--env", "CRAR/Catcher-v0"])
    assert flags[:2] == ["--algo", "crar"]
    assert flags[flags.index("-conf") + 1] == str(CONFIG)
    assert "--optimize-hyperparameters" not in flags
    # the user's own choices are kept
    flags = zoo.zoo_argv("optimize", ["--algo=dqn", "--conf-file", "my.yml", "-optimize"])
    assert flags == ["--algo=dqn", "--conf-file", "my.yml", "-optimize"]
    assert zoo.zoo_argv("optimize", [])[-1] == "--optimize-hyperparameters"
    # enjoy reads the training folder and takes no -conf
    assert zoo.zoo_argv("enjoy", ["--env", "CartPole-v1"]) == ["--algo", "crar", "--env", "CartPole-v1", "-f", "logs"]
    with pytest.raises(ValueError, match="command"):
        zoo.zoo_argv("plot", [])


def test_register():
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    zoo.register()
    assert ALGOS["crar"] is CRAR
    assert HYPERPARAMS_SAMPLER["crar"] is zoo.sample_crar_params
    assert HYPERPARAMS_CONVERTER["crar"] is zoo.convert_crar_params


@pytest.mark.parametrize("structured", [False, True])
def test_sampler_keeps_the_configuration(structured):
    policy_kwargs = {"latent_channels": 3} if structured else {"latent_dim": 3, "net_arch": {"q": [8]}}
    study = optuna.create_study(direction="maximize")
    # what the zoo records before the first trial: the configuration's hyperparameters, as strings
    study.set_user_attr("policy_kwargs", str(policy_kwargs))
    study.set_user_attr("loss_weights", str({"ball": 0.5}))
    sampled = []
    study.optimize(lambda trial: sampled.append(zoo.sample_crar_params(trial, 0, 1, {})) or 0.0, n_trials=1)
    params = sampled[0]
    assert params["loss_weights"]["ball"] == 0.5
    assert {"successive_pairs", "random_pairs"} <= set(params["loss_weights"])
    assert params["policy_kwargs"] is not policy_kwargs and "planning_depth" not in params["policy_kwargs"]
    if structured:
        assert params["policy_kwargs"] == {"latent_channels": 3} and "latent_dim" not in study.trials[0].params
    else:
        assert params["policy_kwargs"]["net_arch"] == {"q": [8]} and 2 <= params["policy_kwargs"]["latent_dim"] <= 8
    assert {"learning_rate", "batch_size", "gamma", "target_update_interval", "planning_depth"} <= set(params)
    # the converter (--trial-id) gives the same CRAR arguments from the stored trial parameters
    assert zoo.convert_crar_params(study.trials[0].params, policy_kwargs, {"ball": 0.5}) == params


def test_the_default_hyperparameters_are_package_data():
    resource = resources.files("sb3_crar.zoo_configs") / "crar.yml"
    assert resource.is_file() and Path(str(resource)) == CONFIG  # the installed resource is the repository's file
    assert zoo.default_config() == Path(str(resource))
    flags = zoo.zoo_argv("train", ["--env", "CRAR/Catcher-v0"])
    assert flags[flags.index("-conf") + 1] == str(resource)
    # shipped in the wheel: the top-level folder mapped as a package of sb3_crar, its YAML as package data
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"sb3_crar.zoo_configs" = "zoo_configs"' in pyproject.split("[tool.setuptools.package-dir]", 1)[1]
    package_data = pyproject.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    assert '"sb3_crar.zoo_configs" = ["*.yml"]' in package_data
    # one file, no second copy (outside the virtual environment and the benchmark's copies of older commits)
    copies = [path for path in ROOT.glob("**/crar.yml") if not {".venv", ".baseline"} & set(path.relative_to(ROOT).parts)]
    assert copies == [CONFIG]


def test_the_wheel_ships_the_hyperparameters(tmp_path):
    source = tmp_path / "source"  # a copy of what the wheel is built from: the build writes beside its sources
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "sb3_crar", "envs", "zoo_configs"):
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy
        copy(ROOT / name, source / name)  # type: ignore[operator]
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("sb3_crar-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        assert archive.read("sb3_crar/zoo_configs/crar.yml") == CONFIG.read_bytes()
    assert "sb3_crar/crar.yml" not in names
    # the PEP 561 markers: type checkers read the installed packages' annotations
    assert {"sb3_crar/py.typed", "crar_envs/py.typed"} <= set(names)


def test_a_missing_package_file_names_the_fix(monkeypatch):
    monkeypatch.setattr(zoo, "CONFIG_NAME", "missing.yml")
    assert zoo.default_config() is None
    with pytest.raises(FileNotFoundError, match=r"missing\.yml not found in the installed sb3_crar package: pass -conf FILE"):
        zoo.zoo_argv("train", [])


def test_sampler_keeps_a_fixed_features_dim(make_crar):
    study = optuna.create_study(direction="maximize")
    study.set_user_attr("policy_kwargs", str({"features_extractor_kwargs": {"features_dim": 8}, "net_arch": [8]}))
    sampled = []
    study.optimize(lambda trial: sampled.append(zoo.sample_crar_params(trial, 0, 1, {})) or 0.0, n_trials=1)
    policy_kwargs = sampled[0]["policy_kwargs"]
    assert "latent_dim" not in policy_kwargs and "latent_dim" not in study.trials[0].params
    assert make_crar(policy_kwargs=policy_kwargs).policy.latent_shape == (8,)


# -- zoo runs in a subprocess (test_train_without_conf in the default run, the longer ones with -m slow) ------------
@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["CRAR/Catcher-v0", "CartPole-v1"])
def test_train_load_enjoy(tmp_path, env_id):
    run_zoo("train", "--env", env_id, "-conf", str(CONFIG), "-f", str(tmp_path), "--eval-freq", "-1", *TINY, cwd=tmp_path)
    name = env_id.replace("/", "-")  # the zoo's folder name for an environment id
    model_path = tmp_path / "crar" / f"{name}_1" / f"{name}.zip"
    assert model_path.is_file()
    model = CRAR.load(model_path, buffer_size=1)
    assert model.num_timesteps == 100 and model._n_updates > 0
    if env_id == "CRAR/Catcher-v0":  # the configuration's paper settings
        assert (model.lr_decay_factor, model.lr_decay_interval, model.gamma) == (0.9, 2000, 0.9)
        assert model.policy.latent_dim == 3 and model.planning_depth == 0
    else:
        assert model.gamma == 0.99 and model.policy.latent_dim == 4
    action, _ = model.predict(model.observation_space.sample(), deterministic=True)
    assert model.action_space.contains(int(np.asarray(action)))

    out = run_zoo("enjoy", "--env", env_id, "-f", str(tmp_path), "--no-render", "-n", "20", "--num-threads", "1", cwd=tmp_path)
    assert f"Loading {model_path}" in out


@pytest.mark.slow
def test_optimize_sqlite(tmp_path):
    pytest.importorskip("pandas")  # the zoo writes its study report with pandas
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    run_zoo(
        "optimize",
        "--env",
        "CartPole-v1",
        "-f",
        str(tmp_path),
        *TINY,
        "--storage",
        storage,
        "--study-name",
        "s",
        "--n-trials",
        "2",
        "--n-jobs",
        "1",
        "--eval-episodes",
        "2",
        "--no-optim-plots",
        cwd=tmp_path,
    )
    study = optuna.load_study(study_name="s", storage=storage)
    assert len(study.trials) == 2
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    assert "loss_weight_successive_pairs" in study.trials[0].params
    assert list((tmp_path / "crar").glob("report_CartPole-v1_2-trials-*.csv"))


def test_train_without_conf(tmp_path):
    # in tmp_path, not the repository: nothing found by a relative path
    run_zoo("train", "--env", "CRAR/Catcher-v0", "-f", str(tmp_path), "--eval-freq", "-1", *TINY, cwd=tmp_path)
    model = CRAR.load(tmp_path / "crar" / "CRAR-Catcher-v0_1" / "CRAR-Catcher-v0.zip", buffer_size=1)
    assert model.num_timesteps == 100
    assert (model.lr_decay_factor, model.gamma, model.policy.latent_dim) == (0.9, 0.9, 3)  # the package file's entry


@pytest.mark.slow
def test_two_workers_share_one_journal_file_study(tmp_path):
    pytest.importorskip("pandas")  # the zoo writes its study report with pandas
    storage = tmp_path / "study.log"
    worker = zoo_command(
        "optimize",
        *("--env", "CartPole-v1", "-f", str(tmp_path), *TINY),
        *("--storage", str(storage), "--study-name", "s", "--n-trials", "1", "--n-jobs", "1"),
        *("--eval-episodes", "2", "--no-optim-plots"),
    )
    workers = [
        subprocess.Popen(worker, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)
    ]
    outputs = [proc.communicate(timeout=300)[0] for proc in workers]
    for proc, output in zip(workers, outputs, strict=True):
        assert proc.returncode == 0, output[-3000:]
    study = optuna.load_study(
        study_name="s", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    # one trial from each worker, both complete, in the one study
    assert len(study.trials) == 2 and sorted(t.number for t in study.trials) == [0, 1]
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    assert all("loss_weight_successive_pairs" in t.params for t in study.trials)


def test_train_with_a_trial_keeps_the_configuration_the_trial_ran_with(tmp_path):
    """``train --trial-id``: the sampled entries update the configuration's ``policy_kwargs`` and ``loss_weights``."""
    from types import SimpleNamespace

    from optuna.distributions import FloatDistribution, IntDistribution
    from rl_zoo3.exp_manager import ExperimentManager

    zoo.register()
    storage = str(tmp_path / "study.log")
    study = optuna.create_study(
        study_name="s", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    )
    configuration = {"latent_dim": 3, "features_extractor_kwargs": {"convs": "nature"}}
    study.set_user_attr("policy_kwargs", str(configuration))  # as the zoo records the configuration
    study.set_user_attr("loss_weights", str({"ball": 0.5}))
    params = {"learning_rate": 1e-3, "latent_dim": 5, "loss_weight_successive_pairs": 0.3}
    distributions = {
        "learning_rate": FloatDistribution(1e-5, 1e-2, log=True),
        "latent_dim": IntDistribution(2, 8),
        "loss_weight_successive_pairs": FloatDistribution(0.01, 1.0, log=True),
    }
    study.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=1.0))
    loaded = ExperimentManager.load_trial(SimpleNamespace(algo="crar"), storage, "s", trial_id=0)
    assert loaded == {
        "learning_rate": 1e-3,
        "policy_kwargs": {"latent_dim": 5, "features_extractor_kwargs": {"convs": "nature"}},
        "loss_weights": {"ball": 0.5, "successive_pairs": 0.3},
    }
    # the raw parameters, and another algorithm's trials, as the zoo gives them
    assert ExperimentManager.load_trial(SimpleNamespace(algo="crar"), storage, "s", 0, convert=False) == params
    assert ExperimentManager.load_trial(SimpleNamespace(algo="dqn"), storage, "s", 0, convert=False) == params
