"""Resuming a run from a checkpoint continues it: counters, exploration, learning-rate decay, target refresh phase."""

from collections.abc import Callable

import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_crar import CRAR
from sb3_crar.offline import collect_random_transitions

TINY = dict(
    buffer_size=400,
    learning_starts=270,
    batch_size=8,
    target_update_interval=7,
    lr_decay_factor=0.5,
    lr_decay_interval=10,
    exploration_fraction=1.0,  # still decaying at the checkpoint
    seed=0,
)


def counters(model: CRAR) -> dict[str, float]:
    return {
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "target_phase": model._n_updates % model.target_update_interval,
        "exploration_rate": model.exploration_rate,
        "progress_remaining": model._current_progress_remaining,
        "learning_rate": model.current_learning_rate(),
        "optimizer_lr": model.policy.optimizer.param_groups[0]["lr"],
    }


@pytest.mark.parametrize(
    "n_envs, kwargs",
    [
        (1, dict()),
        (1, dict(train_freq=(4, "step"), gradient_steps=2)),
        (1, dict(train_freq=2, gradient_steps=-1)),
        (2, dict()),
    ],
)
def test_checkpoint_resume_continues_the_run(tmp_path, n_envs, kwargs, make_crar):
    total, at = 340, 300

    def make() -> CRAR:
        return make_crar(env=make_vec_env("CartPole-v1", n_envs=n_envs, seed=0), **(TINY | kwargs))

    uninterrupted = make().learn(total)
    interrupted = make()
    checkpoint = CheckpointCallback(at // n_envs, str(tmp_path), save_replay_buffer=True)
    interrupted.learn(total, callback=checkpoint)

    resumed = CRAR.load(tmp_path / f"rl_model_{at}_steps.zip", env=make_vec_env("CartPole-v1", n_envs=n_envs, seed=1))
    resumed.load_replay_buffer(tmp_path / f"rl_model_replay_buffer_{at}_steps.pkl")
    assert resumed.num_timesteps == at
    resumed.learn(total - at, reset_num_timesteps=False)
    assert counters(resumed) == pytest.approx(counters(uninterrupted))
    assert uninterrupted._n_updates > 0 and uninterrupted.current_learning_rate() < 5e-4


def test_save_after_learn_then_resume_does_no_extra_step(tmp_path, make_crar):
    uninterrupted = make_crar(**TINY).learn(340)
    model = make_crar(**TINY).learn(300)
    model.save(tmp_path / "crar.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    resumed = CRAR.load(tmp_path / "crar.zip", env=model.get_env())
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed.learn(40, reset_num_timesteps=False)
    assert counters(resumed) == pytest.approx(counters(uninterrupted))


def test_reset_num_timesteps_starts_a_new_run(tmp_path, make_crar):
    model = make_crar(**TINY)
    model.learn(300, callback=CheckpointCallback(300, str(tmp_path)))
    loaded = CRAR.load(tmp_path / "rl_model_300_steps.zip", env=model.get_env())
    n_updates = loaded._n_updates
    loaded.learn(100)  # a new run: no step of the interrupted rollout is done
    assert loaded.num_timesteps == 100 and loaded._n_updates == n_updates


OFFLINE = dict(buffer_size=300, learning_starts=0, batch_size=8, lr_decay_factor=0.5, lr_decay_interval=10, seed=0)


@pytest.fixture
def offline_model(make_crar) -> Callable[[], CRAR]:
    """``offline_model()``: CRAR on CartPole with 200 random transitions in its buffer."""

    def make() -> CRAR:
        model = make_crar(target_update_interval=7, **OFFLINE)
        collect_random_transitions(model, 200)
        return model

    return make


def test_offline_checkpoint_resume_without_an_environment(tmp_path, offline_model):
    uninterrupted = offline_model().learn_offline(40)
    model = offline_model()
    model.learn_offline(40, callback=CheckpointCallback(25, str(tmp_path), save_replay_buffer=True))

    resumed = CRAR.load(tmp_path / "rl_model_25_steps.zip")  # no environment: offline training needs none
    assert resumed.get_env() is None
    resumed.load_replay_buffer(tmp_path / "rl_model_replay_buffer_25_steps.pkl")
    resumed.learn_offline(15, reset_num_timesteps=False)
    assert counters(resumed) == pytest.approx(counters(uninterrupted))
    assert resumed.num_timesteps == resumed._n_updates == 40


def test_offline_without_an_environment_from_scratch(tmp_path, offline_model):
    model = offline_model()
    model.save(tmp_path / "crar.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = CRAR.load(tmp_path / "crar.zip")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded.learn_offline(5)
    assert loaded.num_timesteps == loaded._n_updates == 5


def test_learn_offline_needs_a_positive_step_count(offline_model):
    with pytest.raises(ValueError, match="gradient_steps"):
        offline_model().learn_offline(0)


def test_separate_mode_optimizer_states_are_saved(tmp_path, make_crar):
    model = make_crar(loss_mode="separate", **OFFLINE)
    collect_random_transitions(model, 100)
    model.learn_offline(5)
    model.save(tmp_path / "crar.zip")
    loaded = CRAR.load(tmp_path / "crar.zip")
    assert set(loaded.term_optimizers) == set(model.term_optimizers)
    for term, optimizer in model.term_optimizers.items():
        saved, restored = optimizer.state_dict(), loaded.term_optimizers[term].state_dict()
        assert restored["param_groups"] == saved["param_groups"], term
        for index, state in saved["state"].items():
            for key, value in state.items():
                assert th.equal(value, restored["state"][index][key]), (term, key)
