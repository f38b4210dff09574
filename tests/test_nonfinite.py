"""A NaN or infinite loss stops training before the optimizer applies it, naming the term and the gradient step."""

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_crar import CRAR, NonFiniteLossError
from sb3_crar.offline import collect_random_transitions

KWARGS = dict(buffer_size=200, learning_starts=0, batch_size=8, seed=0)


@pytest.fixture
def make_model(make_crar) -> Callable[..., CRAR]:
    """``make_model(**kwargs)``: CRAR on CartPole, 100 random transitions in its buffer, a logger that writes nothing."""

    def make(**kwargs) -> CRAR:
        model = make_crar(**(KWARGS | kwargs))
        collect_random_transitions(model, 100)
        model.set_logger(configure(None, [""]))
        return model

    return make


def snapshot(model: CRAR) -> list[th.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def assert_unchanged(model: CRAR, before: list[th.Tensor]) -> None:
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


def test_is_a_floating_point_error():
    assert issubclass(NonFiniteLossError, FloatingPointError)


@pytest.mark.parametrize("loss_mode", ["sum", "separate"])
def test_nan_rewards_stop_training_before_the_step(loss_mode, make_model):
    model = make_model(loss_mode=loss_mode)
    model.train(3, 8)  # clean data: trains
    model.replay_buffer.rewards[:100] = np.nan
    before = snapshot(model)
    optimizers = list(model.term_optimizers.values()) or [model.policy.optimizer]
    states = [state for optimizer in optimizers for state in optimizer.state.values()]
    square_avgs = [state["square_avg"].clone() for state in states]
    with pytest.raises(NonFiniteLossError, match=r"'mf': nan.*_n_updates=3.*rewards.*observations.*learning_rate"):
        model.train(5, 8)
    assert model._n_updates == 3
    assert_unchanged(model, before)
    assert all(th.equal(a, state["square_avg"]) for a, state in zip(square_avgs, states, strict=True))


def test_every_non_finite_term_is_named(make_model):
    model = make_model()
    model.replay_buffer.observations[:100] = np.inf  # the encoder's output, and every term, is NaN
    before = snapshot(model)
    with pytest.raises(NonFiniteLossError) as error:
        model.train(1, 8)
    for term in ("mf", "reward", "discount", "transition", "random_pairs", "successive_pairs", "ball"):
        assert f"'{term}'" in str(error.value)
    assert "_n_updates=0" in str(error.value)
    assert_unchanged(model, before)


def test_infinite_reward_is_caught(make_model):
    model = make_model(loss_weights={"mf": 0.0})  # the reward term alone sees the reward
    model.replay_buffer.rewards[:100] = np.inf
    with pytest.raises(NonFiniteLossError, match="'reward': inf"):
        model.train(1, 8)


class NanRewardAfter(gym.Wrapper):
    """CartPole whose rewards become NaN after ``after`` steps."""

    def __init__(self, env: gym.Env, after: int):
        super().__init__(env)
        self.after, self.steps = after, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, (np.nan if self.steps > self.after else reward), terminated, truncated, info


def test_learn_stops_on_nan_rewards_from_the_environment(make_crar):
    model = make_crar(env=NanRewardAfter(gym.make("CartPole-v1"), after=60), **(KWARGS | dict(learning_starts=50)))
    with pytest.raises(NonFiniteLossError, match="gradient step"):
        model.learn(300)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
