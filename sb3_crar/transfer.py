"""
Encoder transfer: when the rendering of the observations changes, refit the encoder alone so that the new images
map to the abstract states the old encoder gave the same states, and keep every other part of the agent.

The paper's experiment (appendix "Illustration of transfer learning"): after training, every image becomes its
negative, in the replay memory and in the environment. The transfer procedure fits the encoder by supervised
learning (MSE, learning rate 5e-4) on 100 pairs (negative image, abstract state of its positive twin under the
trained encoder), 80 for training and 20 held out for validation; the transition, reward, discount and Q networks
are left as they are.

    targets = model.policy.encode(positives).detach()   # before the switch
    negate_replay_buffer(model.replay_buffer)            # the switch
    fit_encoder(model.policy, negative(positives, model.observation_space), targets)

(``negative`` is :func:`crar_envs.wrappers.negative`; :class:`crar_envs.NegativeImage` negates an environment.)
"""

import numpy as np
import torch as th
from crar_envs.wrappers import check_image_space
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_crar.policies import CRARPolicy


def negate_replay_buffer(buffer: ReplayBuffer) -> None:
    """
    Replace, in place, every image of a replay buffer by its negative (``255 - x`` for images in [0, 255]):
    ``observations`` and ``next_observations`` (the latter is absent with ``optimize_memory_usage=True``).

    The whole arrays are negated, filled or not, so that negating twice gives back the buffer exactly.

    :param buffer: an SB3 ``ReplayBuffer`` whose observation space is a ``uint8`` ``Box``
    :raises TypeError: for another kind of buffer or observation space (e.g. a ``DictReplayBuffer``)
    """
    if not isinstance(buffer, ReplayBuffer):
        raise TypeError(f"buffer: expected a stable_baselines3 ReplayBuffer, got {type(buffer).__name__}")
    space = check_image_space(buffer.observation_space, "buffer.observation_space")
    # with optimize_memory_usage the buffer has no next_observations: they are stored in `observations`
    for array in (buffer.observations, getattr(buffer, "next_observations", None)):
        if array is None:
            continue
        # in place, without a temporary copy of the (possibly large) array: x <- (high - x) + low
        np.subtract(space.high, array, out=array)
        np.add(array, space.low, out=array)


def _as_tensor(value: np.ndarray | th.Tensor, device: th.device) -> th.Tensor:
    return value.to(device) if isinstance(value, th.Tensor) else th.as_tensor(np.asarray(value), device=device)


def _mse(policy: CRARPolicy, observations: th.Tensor, targets: th.Tensor, batch_size: int) -> float:
    with th.no_grad():
        total = sum(
            float(((policy.encode(observations[i : i + batch_size]) - targets[i : i + batch_size]) ** 2).sum())
            for i in range(0, len(observations), batch_size)
        )
    return total / targets.numel()


def fit_encoder(
    policy: CRARPolicy,
    observations: np.ndarray | th.Tensor,
    targets: np.ndarray | th.Tensor,
    n_train: int = 80,
    learning_rate: float = 5e-4,
    epochs: int = 200,
    batch_size: int = 32,
    seed: int = 0,
) -> dict[str, float]:
    """
    Train the policy's encoder alone, by supervised learning, so that ``policy.encode(observations) ≈ targets``
    (mean squared error); then copy it into the target encoder.

    The first ``n_train`` pairs are the training set and the others the validation set (shuffle the pairs first
    if they are ordered). A fresh optimizer of the policy's class (RMSprop, with the policy's optimizer settings)
    steps the encoder's parameters only, over ``epochs`` shuffled passes of minibatches of ``batch_size`` pairs;
    the transition, reward, discount and Q networks, and the policy's own optimizer, are left untouched. At the end
    :meth:`CRARPolicy.update_target` copies the encoder and the Q network into their targets: the targets' pair
    then is (fitted encoder, unchanged Q network), the pair the fitted encoder imitates.

    :param policy: the CRAR policy whose encoder is refitted (in place)
    :param observations: the new images, shape ``(n, *observation_shape)`` (raw, e.g. ``uint8``)
    :param targets: the abstract states they should map to, shape ``(n, *policy.latent_shape)``
    :param n_train: number of training pairs, the first ones; the other ``n - n_train`` are held out
    :param learning_rate: learning rate of the fit (the paper: 5e-4)
    :param epochs: passes over the training pairs
    :param batch_size: pairs per gradient step
    :param seed: seed of the minibatch shuffling
    :return: ``train_mse_before``, ``train_mse_after``, ``val_mse_before``, ``val_mse_after`` (per feature) and
        ``gradient_steps``
    :raises ValueError: on shapes that do not match the policy or each other, or bad settings
    """
    obs_shape = tuple(policy.observation_space.shape or ())
    latent_shape = tuple(policy.latent_shape)
    if tuple(observations.shape[1:]) != obs_shape:
        raise ValueError(
            f"observations: expected shape (n, {', '.join(map(str, obs_shape))}) for the policy's observation space, "
            f"got {tuple(observations.shape)}"
        )
    if tuple(targets.shape[1:]) != latent_shape:
        raise ValueError(
            f"targets: expected shape (n, {', '.join(map(str, latent_shape))}) for the policy's abstract state, "
            f"got {tuple(targets.shape)}"
        )
    n = observations.shape[0]
    if targets.shape[0] != n:
        raise ValueError(f"targets: one abstract state per observation needed, got {targets.shape[0]} for {n} observations")
    if not 1 <= n_train < n:
        raise ValueError(f"n_train: must be in [1, {n - 1}] so that pairs are left for validation, got {n_train}")
    if learning_rate <= 0 or epochs < 0 or batch_size < 1:
        raise ValueError(
            f"learning_rate/epochs/batch_size: need learning_rate > 0, epochs >= 0 and batch_size >= 1, "
            f"got {learning_rate}, {epochs} and {batch_size}"
        )

    device = policy.device
    obs = _as_tensor(observations, device)
    target = _as_tensor(targets, device).float()
    obs_train, obs_val, target_train, target_val = obs[:n_train], obs[n_train:], target[:n_train], target[n_train:]
    result = {"train_mse_before": _mse(policy, obs_train, target_train, batch_size)}
    result["val_mse_before"] = _mse(policy, obs_val, target_val, batch_size)

    encoder = policy.encoder
    was_training = encoder.training
    encoder.train(True)
    optimizer = policy.optimizer_class(  # type: ignore[call-arg]
        encoder.parameters(), lr=learning_rate, **policy.optimizer_kwargs
    )
    generator = th.Generator().manual_seed(seed)
    steps = 0
    for _ in range(epochs):
        order = th.randperm(n_train, generator=generator).to(device)
        for start in range(0, n_train, batch_size):
            index = order[start : start + batch_size]
            loss = th.nn.functional.mse_loss(policy.encode(obs_train[index]), target_train[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            steps += 1
    encoder.train(was_training)
    optimizer.zero_grad(set_to_none=True)  # leave no gradient behind for the agent's own optimizer

    result["train_mse_after"] = _mse(policy, obs_train, target_train, batch_size)
    result["val_mse_after"] = _mse(policy, obs_val, target_val, batch_size)
    result["gradient_steps"] = steps
    policy.update_target()
    return result
