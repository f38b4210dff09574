"""
Tuning across machines on a real database: a PostgreSQL server of its own (the distribution's binaries, a data
directory and a Unix socket in a temporary folder, no TCP port), the study created once with Optuna's command line,
two ``python -m sb3_crar.zoo optimize`` workers on it at the same time, then ``train --trial-id`` with one trial's
hyperparameters: the recipe of docs/usage.md (rl-baselines3-zoo), on one machine.

Without a PostgreSQL server (binaries ``initdb``/``pg_ctl``, found on ``PATH`` or under ``/usr/lib/postgresql/*/bin``)
or its Python driver (``psycopg2``, in the ``tests`` extra), the test is skipped, unless ``SB3_CRAR_REQUIRE_POSTGRES=1``
(set by ``.ci/run``, which installs the server) makes it fail instead. PostgreSQL refuses to run as root: as root, the
server runs as the ``postgres`` system user (``runuser``), which the distribution's package creates.
"""

import importlib.util
import os
import pwd
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import NoReturn

import pytest

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")
yaml = pytest.importorskip("yaml")  # installed with the zoo

from sb3_crar import CRAR, zoo  # noqa: E402

#: Set (to anything but ``0``) to make a missing server or driver fail the test rather than skip it.
REQUIRE_VARIABLE = "SB3_CRAR_REQUIRE_POSTGRES"
#: Where Debian and Ubuntu install the server binaries, one folder per major version.
POSTGRES_ROOTS = (Path("/usr/lib/postgresql"),)
#: The system user that runs the server when the tests run as root.
SERVER_USER = "postgres"
DATABASE = "crar"
STUDY = "crar-cartpole"
#: As tests/test_zoo.py's TINY (100 steps, a tiny memory, one torch thread), without the seed: each worker gets its own.
TINY = ["-n", "100", "-params", "buffer_size:500", "learning_starts:50", "--num-threads", "1"]
#: Trials asked of each worker.
TRIALS_PER_WORKER = 2


def unavailable(reason: str) -> NoReturn:
    """
    Skip the test for ``reason``, or fail it when :data:`REQUIRE_VARIABLE` is set (CI must not skip it silently).

    :param reason: what is missing and how to get it
    """
    if os.environ.get(REQUIRE_VARIABLE, "") not in ("", "0"):
        pytest.fail(f"{reason} ({REQUIRE_VARIABLE} is set)", pytrace=False)
    pytest.skip(reason)


def find_postgres_bin() -> Path | None:
    """
    The folder of the PostgreSQL server binaries: that of ``pg_ctl`` on ``PATH``, else the newest version under
    :data:`POSTGRES_ROOTS`.

    :return: the folder holding ``initdb``, ``pg_ctl`` and ``createdb``, or None if there is none
    """
    on_path = shutil.which("pg_ctl")
    if on_path and shutil.which("initdb"):
        return Path(on_path).resolve().parent
    found = [path.parent for root in POSTGRES_ROOTS for path in root.glob("*/bin/pg_ctl")]
    found = [folder for folder in found if (folder / "initdb").is_file()]
    found.sort(key=lambda folder: [int(part) for part in re.findall(r"\d+", folder.parent.name)] or [0])
    return found[-1] if found else None


def as_server_user(command: list[str]) -> list[str]:
    """
    ``command`` as the user that runs the server: as is, or through ``runuser -u postgres --`` when running as root.

    :param command: a server command (``initdb``, ``pg_ctl``, ...)
    :return: the command line to run
    """
    return ["runuser", "-u", SERVER_USER, "--", *command] if os.geteuid() == 0 else command


def run_checked(command: list[str], cwd: Path, what: str, timeout: float = 180) -> None:
    """
    Run ``command``; fail with its output if it fails.

    :param command: the command line
    :param cwd: its working directory (one the server user can enter)
    :param what: what it does, for the failure message
    :param timeout: seconds
    """
    proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{what}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """
    A PostgreSQL server of this test's own, with an empty database: ``initdb`` in a new temporary folder, ``pg_ctl
    start`` listening only on a Unix socket in that folder (no TCP port, nothing to collide with), ``createdb``; after
    the test, passed or failed, ``pg_ctl stop`` and the folder removed.

    :return: the database's URL for Optuna (SQLAlchemy), ``postgresql+psycopg2://postgres@/crar?host=<socket folder>``:
        the driver named, as a plain ``postgresql://`` means psycopg 3 from SQLAlchemy 2.1 on, psycopg2 before
    """
    bin_dir = find_postgres_bin()
    if bin_dir is None:
        roots = ", ".join(f"{root}/*/bin" for root in POSTGRES_ROOTS)
        unavailable(f"no PostgreSQL server binaries (pg_ctl, initdb on PATH or in {roots}): apt-get install postgresql")
    if importlib.util.find_spec("psycopg2") is None:
        unavailable("no PostgreSQL driver for Optuna: pip install psycopg2-binary (in the tests extra)")
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            unavailable("running as root, PostgreSQL refuses root, and there is no runuser to switch user")
        try:
            server_user = pwd.getpwnam(SERVER_USER)
        except KeyError:
            unavailable(f"running as root, PostgreSQL refuses root, and there is no {SERVER_USER!r} system user")
    folder = Path(tempfile.mkdtemp(prefix="sb3-crar-pg-"))  # short: a Unix socket path has at most 107 bytes
    data = folder / "data"
    try:
        if os.geteuid() == 0:
            os.chown(folder, server_user.pw_uid, server_user.pw_gid)
        initdb = [str(bin_dir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "--no-sync"]
        run_checked(as_server_user([*initdb, "--locale=C", "--encoding=UTF8"]), folder, "initdb")
        # no TCP (listen_addresses empty), the socket in the folder; no fsync: the data is thrown away after
        options = f"-k {folder} -c listen_addresses='' -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
        start = [str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(folder / "server.log"), "-w", "-t", "120"]
        try:
            try:
                run_checked(as_server_user([*start, "-o", options, "start"]), folder, "pg_ctl start")
            except AssertionError as error:
                log = folder / "server.log"
                raise AssertionError(f"{error}\nserver.log:\n{log.read_text()[-3000:] if log.is_file() else ''}") from None
            createdb = [str(bin_dir / "createdb"), "-h", str(folder), "-U", "postgres", DATABASE]
            run_checked(as_server_user(createdb), folder, "createdb")
            yield f"postgresql+psycopg2://postgres@/{DATABASE}?host={folder}"
        finally:  # also after a failed or timed-out start, which may have left a server running
            stop = as_server_user([str(bin_dir / "pg_ctl"), "-D", str(data), "-w", "-t", "60", "-m", "fast", "stop"])
            if subprocess.run(stop, cwd=folder, capture_output=True, timeout=120).returncode != 0:
                stop[stop.index("fast")] = "immediate"
                subprocess.run(stop, cwd=folder, capture_output=True, timeout=120)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def zoo_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_crar.zoo", *args]


def test_a_missing_server_skips_or_fails(monkeypatch):
    monkeypatch.delenv(REQUIRE_VARIABLE, raising=False)
    with pytest.raises(pytest.skip.Exception, match="apt-get install postgresql"):
        unavailable("no PostgreSQL: apt-get install postgresql")
    monkeypatch.setenv(REQUIRE_VARIABLE, "0")
    with pytest.raises(pytest.skip.Exception):
        unavailable("no PostgreSQL")
    monkeypatch.setenv(REQUIRE_VARIABLE, "1")
    with pytest.raises(pytest.fail.Exception, match="is set"):
        unavailable("no PostgreSQL")
    # the lookup finds nothing where there is nothing
    monkeypatch.setenv("PATH", "")
    monkeypatch.setattr(sys.modules[__name__], "POSTGRES_ROOTS", (Path("/nonexistent"),))
    assert find_postgres_bin() is None


@pytest.mark.slow
def test_two_workers_share_one_postgresql_study_and_train_uses_a_trial(postgres_url, tmp_path):
    pytest.importorskip("pandas")  # the zoo writes its study report with pandas
    # the study first, once (Optuna's command line, installed with it), as on several machines: the workers then only
    # load it, and do not race to create the tables of an empty database
    optuna_cli = Path(sys.executable).with_name("optuna")
    create = [str(optuna_cli), "create-study", "--storage", postgres_url, "--study-name", STUDY, "--direction", "maximize"]
    proc = subprocess.run(create, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]

    def worker(seed: int) -> list[str]:
        return zoo_command(
            "optimize",
            *("--env", "CartPole-v1", "-f", str(tmp_path / f"worker{seed}"), *TINY, "--seed", str(seed)),
            *("--storage", postgres_url, "--study-name", STUDY, "--n-trials", str(TRIALS_PER_WORKER), "--n-jobs", "1"),
            *("--eval-episodes", "2", "--no-optim-plots"),
        )

    # two seeds: each worker's sampler draws its own hyperparameters
    workers = [
        subprocess.Popen(worker(seed), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for seed in (1, 2)
    ]
    try:
        outputs = [proc.communicate(timeout=600)[0] for proc in workers]
    finally:
        for proc in workers:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for proc, output in zip(workers, outputs, strict=True):
        assert proc.returncode == 0, output[-3000:]

    study = optuna.load_study(study_name=STUDY, storage=postgres_url)
    trials = study.trials
    total = 2 * TRIALS_PER_WORKER
    assert sorted(t.number for t in trials) == list(range(total))
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials), [t.state for t in trials]
    assert all("loss_weight_successive_pairs" in t.params for t in trials)
    # each worker ran its own trials of the one study (Optuna logs "Trial <number> finished ...")
    numbers = [{int(n) for n in re.findall(r"Trial (\d+) finished", output)} for output in outputs]
    assert [len(n) for n in numbers] == [TRIALS_PER_WORKER] * 2 and numbers[0] | numbers[1] == set(range(total))
    assert study.user_attrs["policy_kwargs"] == str({"latent_dim": 4})  # the configuration, recorded by a worker

    # train with the last trial's hyperparameters (--trial-id indexes study.trials; 0 reads as "not given")
    trial = trials[-1]
    assert all(t.params != trial.params for t in trials[:-1])  # another trial's would not pass the checks below
    train_folder = tmp_path / "train"
    proc = subprocess.run(
        zoo_command(
            "train",
            *("--env", "CartPole-v1", "-f", str(train_folder), "--eval-freq", "-1", *TINY, "--seed", "0"),
            *("--storage", postgres_url, "--study-name", STUDY, "--trial-id", str(trial.number)),
        ),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "Loading from Optuna study" in proc.stdout
    # the trial's sampled values over the configuration's policy_kwargs, as the trial ran (sb3_crar.zoo.load_trial)
    expected = zoo.convert_crar_params(trial.params, {"latent_dim": 4})
    run = train_folder / "crar" / "CartPole-v1_1"
    # the zoo's record of the run: the hyperparameters it used (config.yml) and the command line (args.yml)
    config = dict(yaml.unsafe_load((run / "CartPole-v1" / "config.yml").read_text()))
    for key, value in expected.items():
        assert config[key] == value, key
    args = yaml.unsafe_load((run / "CartPole-v1" / "args.yml").read_text())
    assert (args["trial_id"], args["study_name"], args["storage"]) == (trial.number, STUDY, postgres_url)
    # the trained model has them
    model = CRAR.load(run / "CartPole-v1.zip", buffer_size=1)
    assert model.num_timesteps == 100
    params = trial.params
    assert model.lr_schedule(1.0) == pytest.approx(params["learning_rate"])
    assert model.lr_schedule(0.0) == pytest.approx(params["learning_rate"])  # the trial's constant, not lin_1e-3
    assert (model.batch_size, model.gamma) == (params["batch_size"], params["gamma"])
    assert (model.target_update_interval, model.planning_depth) == (params["target_update_interval"], params["planning_depth"])
    assert model.policy.latent_dim == params["latent_dim"]
    for term in ("successive_pairs", "random_pairs"):
        assert model.loss_weights[term] == pytest.approx(params[zoo.LOSS_WEIGHT_PREFIX + term])
