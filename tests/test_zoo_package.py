"""
The zoo launcher as an installed package uses it: the default hyperparameters are package data (no ``-conf``
needed), and two ``optimize`` workers share one Optuna study through a journal file (``--storage study.log``).
"""

import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

from sb3_crar import CRAR, zoo  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# the tiny settings of tests/test_zoo.py
TINY = ["-n", "100", "-params", "buffer_size:500", "learning_starts:50", "--num-threads", "1", "--seed", "0"]


def zoo_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_crar.zoo", *args]


def test_the_default_hyperparameters_are_package_data():
    resource = resources.files("sb3_crar") / "crar.yml"
    assert resource.is_file()
    assert zoo.default_config() == Path(str(resource))
    flags = zoo.zoo_argv("train", ["--env", "CRAR/Catcher-v0"])
    assert flags[flags.index("-conf") + 1] == str(resource)
    # shipped in the wheel: listed as package data of sb3_crar
    pyproject = (ROOT / "pyproject.toml").read_text()
    package_data = pyproject.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    assert 'sb3_crar = ["crar.yml"]' in package_data
    # one file: zoo_configs/ only points to it
    assert not (ROOT / "zoo_configs" / "crar.yml").exists()
    assert "sb3_crar/crar.yml" in (ROOT / "zoo_configs" / "README.md").read_text()


def test_a_missing_package_file_names_the_fix(monkeypatch):
    monkeypatch.setattr(zoo, "CONFIG_NAME", "missing.yml")
    assert zoo.default_config() is None
    with pytest.raises(FileNotFoundError, match="missing.yml not found in the installed sb3_crar package: pass -conf FILE"):
        zoo.zoo_argv("train", [])


def test_train_without_conf(tmp_path):
    proc = subprocess.run(
        zoo_command("train", "--env", "CRAR/Catcher-v0", "-f", str(tmp_path), "--eval-freq", "-1", *TINY),
        cwd=tmp_path,  # not the repository: nothing found by a relative path
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    model = CRAR.load(tmp_path / "crar" / "CRAR-Catcher-v0_1" / "CRAR-Catcher-v0.zip", buffer_size=1)
    assert model.num_timesteps == 100
    assert (model.lr_decay_factor, model.gamma, model.policy.latent_dim) == (0.9, 0.9, 3)  # the package file's entry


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


def test_sampler_keeps_a_fixed_features_dim():
    study = optuna.create_study(direction="maximize")
    study.set_user_attr("policy_kwargs", str({"features_extractor_kwargs": {"features_dim": 8}, "net_arch": [8]}))
    sampled = []
    study.optimize(lambda trial: sampled.append(zoo.sample_crar_params(trial, 0, 1, {})) or 0.0, n_trials=1)
    policy_kwargs = sampled[0]["policy_kwargs"]
    assert "latent_dim" not in policy_kwargs and "latent_dim" not in study.trials[0].params
    assert CRAR("MlpPolicy", "CartPole-v1", policy_kwargs=policy_kwargs).policy.latent_shape == (8,)
