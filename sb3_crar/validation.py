"""
Checks of what users pass, before anything is built: one helper per kind of check (an integer at least k, a real
number in a range, a choice), each raising a ``ValueError`` that names the parameter, the accepted values and the
value given. Every module of the package that checks an argument uses them.
"""

import math
import numbers
from collections.abc import Collection, Mapping
from typing import Any, TypeGuard, TypeVar

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import TrainFrequencyUnit
from torch import nn

T = TypeVar("T")


def is_int(value: Any) -> TypeGuard[int]:
    """:return: whether ``value`` is an integer (Python's or NumPy's), not a bool"""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> TypeGuard[float]:
    """:return: whether ``value`` is a real number (Python's or NumPy's, integers included), not a bool"""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_int(name: str, value: Any, minimum: int, accepted: str | None = None) -> int:
    """
    Check an integer setting.

    :param name: the parameter, as the error message calls it
    :param value: the value given
    :param minimum: the smallest accepted value
    :param accepted: the accepted values in words (default: "must be an integer >= minimum")
    :return: the value as a Python int
    :raises ValueError: for a non-integer (bools included) or a value below ``minimum``
    """
    if not is_int(value) or value < minimum:
        raise ValueError(f"{name}: {accepted or f'must be an integer >= {minimum}'}, got {value!r}")
    return int(value)


def check_real(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    accepted: str | None = None,
    finite: bool = True,
) -> float:
    """
    Check a real setting in ``[low, high]`` (``(low, high]`` with ``low_open``), finite unless ``finite`` is False.

    :param name: the parameter, as the error message calls it
    :param value: the value given
    :param low: the lower bound
    :param high: the upper bound (included)
    :param low_open: whether ``low`` itself is refused
    :param accepted: the accepted values in words (default: "must be in [low, high]")
    :param finite: whether an infinite value is refused (a NaN always is)
    :return: the value as a Python float
    :raises ValueError: for a non-number, a NaN, an infinite value when ``finite``, or a value out of the range
    """
    usable = is_real(value) and not math.isnan(value) and not (finite and math.isinf(value))
    if not usable or not (low < value if low_open else low <= value) or value > high:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name}: {accepted or f'must be in {bracket}{low}, {high}]'}, got {value!r}")
    return float(value)


def check_interval(name: str, value: Any) -> tuple[float, float]:
    """
    Check an interval setting: a pair ``(low, high)`` of finite real numbers with ``low < high``.

    :param name: the parameter, as the error message calls it
    :param value: the value given
    :return: the pair as Python floats
    :raises ValueError: for anything else (a bool, a NaN, an infinite bound, ``low >= high``, not a pair)
    """
    if not (
        isinstance(value, (tuple, list))
        and len(value) == 2
        and all(is_real(v) and math.isfinite(v) for v in value)
        and value[0] < value[1]
    ):
        raise ValueError(f"{name}: a pair (low, high) of finite numbers with low < high, got {value!r}")
    return float(value[0]), float(value[1])


def check_module_class(name: str, value: Any) -> type[nn.Module]:
    """
    Check a layer-class setting such as ``activation_fn``: a ``torch.nn.Module`` class that builds without arguments.

    :param name: the parameter, as the error message calls it
    :param value: the value given
    :return: the class
    :raises ValueError: for an instance, a non-module class, or a class whose arguments have no defaults
    """
    accepted = "a torch.nn.Module class built without arguments, such as nn.Tanh or nn.ReLU"
    if not (isinstance(value, type) and issubclass(value, nn.Module)):
        raise ValueError(f"{name}: {accepted}, got {value!r}")
    try:
        value()
    except TypeError as error:  # e.g. nn.Threshold, whose arguments have no defaults
        raise ValueError(f"{name}: {accepted}, got {value!r} ({error})") from error
    return value


def check_choice(name: str, value: T, choices: Collection[T]) -> T:
    """
    Check a setting that takes one of a few values.

    :param name: the parameter, as the error message calls it
    :param value: the value given
    :param choices: the accepted values
    :return: the value
    :raises ValueError: for any other value
    """
    if value not in choices:
        raise ValueError(f"{name}: must be one of {tuple(choices)}, got {value!r}")
    return value


class SpaceError(TypeError, ValueError, AssertionError):
    """
    An observation or action space CRAR cannot work with. It is the ``AssertionError`` that SB3 raises for the same
    case (an action space outside ``supported_action_spaces``, a ``CnnPolicy`` on observations that are not images),
    so that code written for SB3's algorithms catches it, and the ``TypeError`` / ``ValueError`` of this project's
    other refusals; its message names the parameter.
    """


def check_action_space(action_space: spaces.Space) -> None:
    """
    Refuse an action space CRAR cannot act in: anything but ``Discrete``, or one not numbered from 0.

    :param action_space: the environment's action space
    :raises SpaceError: for such a space
    """
    if not isinstance(action_space, spaces.Discrete):
        raise SpaceError(f"action_space: CRAR supports only gymnasium.spaces.Discrete action spaces, got {action_space}")
    if int(action_space.start) != 0:
        raise SpaceError(
            f"action_space: actions must be numbered from 0 (Discrete(n, start=0)), got {action_space}; "
            f"wrap the environment to shift its actions"
        )


def check_image_space(observation_space: spaces.Space, normalize_images: bool) -> None:
    """
    Refuse observations that the CNN encoder cannot read as SB3's ``NatureCNN`` refuses them: anything but a
    channel-first ``(C, H, W)`` Box and, when the policy divides images by 255 (``normalize_images``), anything but
    uint8 images in [0, 255] (SB3's ``is_image_space``).

    :param observation_space: the environment's observation space
    :param normalize_images: the policy's ``normalize_images``
    :raises SpaceError: for such a space, naming the parameter to change
    """
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
        raise SpaceError(
            f"observation_space: 'CnnPolicy' expects image observations (channel-first (C, H, W) uint8 images), "
            f"got {observation_space}; use 'MlpPolicy' for vector observations"
        )
    if normalize_images and not is_image_space(observation_space, check_channels=False, normalized_image=False):
        raise SpaceError(
            f"observation_space: with normalize_images=True (the default) 'CnnPolicy' divides observations by 255, "
            f"which needs uint8 images in [0, 255], got {observation_space}; for images already scaled (e.g. by "
            f"VecNormalize) pass policy_kwargs=dict(normalize_images=False)"
        )


def agreed_latent_dim(**given: int | None) -> int | None:
    """
    The one number of abstract-state features that several names give (``latent_dim`` and its alias
    ``features_dim``): each given value must be an integer >= 1, and all the given ones must agree.

    :param given: name of the parameter (as the error message calls it) -> its value, or None when not given
    :return: the agreed value, or None when none is given
    :raises ValueError: naming the parameter of a bad value, or both parameters when two values differ
    """
    named = {name: value for name, value in given.items() if value is not None}
    for name, value in named.items():
        check_int(name, value, 1, "the abstract state needs at least one feature (an integer >= 1)")
    values = {int(value) for value in named.values()}  # type: ignore[arg-type]
    if len(values) > 1:
        shown = " and ".join(f"{name}={value!r}" for name, value in named.items())
        raise ValueError(
            f"{shown} disagree: both give the number of abstract-state features; pass only one of them (or the same value)"
        )
    return values.pop() if values else None


def check_train_freq(train_freq: Any, n_envs: int) -> None:
    """
    Check a ``train_freq`` as users give it (before SB3 converts it to a ``TrainFreq``).

    :param train_freq: an integer >= 1 (steps) or a tuple ``(frequency, "step" or "episode")``
    :param n_envs: the number of environments (the ``"episode"`` unit needs one)
    """
    frequency, unit = train_freq if isinstance(train_freq, tuple) and len(train_freq) == 2 else (train_freq, "step")
    unit = unit.value if isinstance(unit, TrainFrequencyUnit) else unit
    if not is_int(frequency) or frequency < 1 or unit not in ("step", "episode"):
        raise ValueError(
            f"train_freq: expected an integer >= 1 or a tuple (frequency >= 1, 'step' or 'episode'), got {train_freq!r}"
        )
    if unit == "episode" and n_envs > 1:
        raise ValueError(f"train_freq: the 'episode' unit needs a single environment, got n_envs={n_envs}")


def check_loss_weights(loss_weights: Any, terms: Collection[str]) -> None:
    """
    Check ``loss_weights``: a dict of known terms to finite weights >= 0.

    :param loss_weights: the weights given
    :param terms: the known terms (the keys of :data:`~sb3_crar.losses.LOSS_TERMS`)
    """
    if not isinstance(loss_weights, Mapping):
        raise ValueError(f"loss_weights: expected a dict {{term: weight}}, got {loss_weights!r}")
    unknown = set(loss_weights) - set(terms)
    if unknown:
        raise ValueError(f"loss_weights: unknown terms {sorted(unknown)}; accepted terms are {sorted(terms)}")
    bad_weights = {k: w for k, w in loss_weights.items() if not (is_real(w) and math.isfinite(w) and w >= 0)}
    if bad_weights:
        raise ValueError(f"loss_weights: weights must be finite numbers >= 0 (0: the term is off), got {bad_weights}")


def check_directions(directions: Any, n_actions: int) -> None:
    """
    Check ``interpretability_directions``: ``{action: vector}``, one common length, finite and non-zero.

    :param directions: the directions given
    :param n_actions: the number of actions
    """
    if not isinstance(directions, Mapping) or not directions:
        raise ValueError("interpretability_directions: expected a non-empty dict {action: direction vector}")
    try:
        vectors = [np.asarray(v, dtype=np.float64) for v in directions.values()]
    except (TypeError, ValueError) as error:
        raise ValueError(f"interpretability_directions: values must be vectors of numbers, got {directions}") from error
    bad_actions = [a for a in directions if not is_int(a) or not 0 <= a < n_actions]
    lengths = {v.shape for v in vectors}
    if bad_actions or len(lengths) != 1 or vectors[0].ndim != 1 or vectors[0].size == 0:
        raise ValueError(
            f"interpretability_directions: keys must be integer actions in [0, {n_actions}) and values vectors of "
            f"one common length k >= 1, got {directions}"
        )
    if not all(np.isfinite(v).all() and np.abs(v).sum() > 0 for v in vectors):
        raise ValueError(
            f"interpretability_directions: each direction must be finite and non-zero (its cosine with the "
            f"abstract-state change is the loss), got {directions}"
        )
