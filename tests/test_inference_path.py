"""The no-gradient fast paths of the heads (transposed-weight MLPs, the fused model step) compute the same function
as the modules, and follow every change of the parameters."""

import pytest
import torch as th

from sb3_crar import CRAR
from sb3_crar.inference import FusedModelStep
from sb3_crar.networks import create_mlp


def unfused_model_step(policy, x, actions):
    conditioned = policy.transition_net.condition(x, actions)
    return (
        policy.reward_net.body(conditioned).squeeze(-1),
        policy.discount_net.body(conditioned).squeeze(-1),
        x + policy.transition_net.body(conditioned),
    )


def test_mlp_inference_path_matches_and_follows_updates():
    th.manual_seed(0)
    mlp = create_mlp(5, [7, 3], 2)
    x = th.randn(6, 5)
    with th.enable_grad():
        reference = mlp(x)
    with th.no_grad():
        th.testing.assert_close(mlp(x), reference)
        for param in mlp.parameters():
            param.mul_(0.5)  # an in-place update, as an optimizer step
        with th.enable_grad():
            reference = mlp(x).detach()
        th.testing.assert_close(mlp(x), reference)
        mlp.load_state_dict({k: th.zeros_like(v) for k, v in mlp.state_dict().items()})
        assert th.count_nonzero(mlp(x)) == 0


def test_mlp_inference_path_sees_polyak_updates():
    """SB3's polyak_update writes through .data (no version bump): the inference path must still see it."""
    from stable_baselines3.common.utils import polyak_update

    th.manual_seed(0)
    online, target = create_mlp(5, [7], 2), create_mlp(5, [7], 2)
    x = th.randn(4, 5)
    with th.no_grad():
        target(x)  # the first inference call
        for tau in (1.0, 0.5):
            polyak_update(online.parameters(), target.parameters(), tau)
            with th.enable_grad():
                expected = target(x).detach()
            th.testing.assert_close(target(x), expected)
        th.testing.assert_close(target(x), online(x))


def test_crar_target_networks_follow_their_refresh(make_crar):
    model = make_crar("CnnPolicy", "CRAR/Catcher-v0", buffer_size=300, learning_starts=130, target_update_interval=10, seed=0)
    model.learn(150)  # 20 gradient steps, 2 refreshes
    policy = model.policy
    x = th.randn(6, policy.latent_dim, device=policy.device)
    with th.no_grad():
        # tau = 1: right after a refresh the target Q network equals the online one (the last step refreshed it)
        assert model._n_updates % 10 == 0
        th.testing.assert_close(policy.q_values_target(x), policy.q_values(x))


def test_fused_model_step_matches_the_heads_through_training_and_loading(tmp_path, make_crar):
    model = make_crar(policy_kwargs=dict(latent_dim=4), buffer_size=200, learning_starts=50, seed=0)
    policy = model.policy
    assert isinstance(policy._fused_model_step, FusedModelStep)
    x = th.randn(10, 4, device=policy.device)
    actions = th.tensor([0, 1] * 5, device=policy.device)

    def check():
        with th.no_grad():
            fused = policy.model_step(x, actions)
            for got, expected in zip(fused, unfused_model_step(policy, x, actions), strict=True):
                th.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
        return fused[2].clone()

    before = check()
    model.learn(120)  # optimizer steps change the heads in place
    after = check()
    assert not th.allclose(before, after)
    model.save(tmp_path / "model")
    loaded = CRAR.load(tmp_path / "model")
    with th.no_grad():
        th.testing.assert_close(loaded.policy.model_step(x, actions)[2], after)
    # With gradient, model_step is the modules' own computation.
    out = policy.model_step(x, actions)
    assert out[2].requires_grad


@pytest.mark.parametrize(
    "net_arch",
    [
        dict(reward=[8], discount=[8, 8]),  # reward and discount of different depths
        dict(reward=[], discount=[]),  # linear heads: no hidden layer to fuse
        dict(transition=[]),
    ],
)
def test_fused_model_step_only_where_it_applies(net_arch, make_crar):
    structured = make_crar("CnnPolicy", "CRAR/KeyMaze-v0", policy_kwargs=dict(latent_channels=3), buffer_size=10, seed=0)
    assert structured.policy._fused_model_step is None
    other = make_crar(policy_kwargs=dict(net_arch=net_arch), buffer_size=10, seed=0, planning_depth=2)
    assert other.policy._fused_model_step is None
    device = other.policy.device
    x, actions = th.randn(3, other.policy.latent_dim, device=device), th.tensor([0, 1, 0], device=device)
    with th.no_grad():
        for got, expected in zip(
            other.policy.model_step(x, actions), unfused_model_step(other.policy, x, actions), strict=True
        ):
            th.testing.assert_close(got, expected)
    obs = other.env.reset()  # type: ignore[union-attr]
    other.predict(obs, deterministic=True)  # plans through the heads (the fused step used to fail here)


@pytest.mark.parametrize("depth", [1, 3])
def test_planning_is_deterministic_and_matches_the_modules(depth, make_crar):
    from sb3_crar._reference import reference_plan
    from sb3_crar.planning import plan, resolve_branching

    model = make_crar(policy_kwargs=dict(latent_dim=3), buffer_size=10, seed=0)
    policy = model.policy
    x = th.randn(5, 3, device=policy.device)
    branching = resolve_branching(None, depth, policy.n_actions)
    with th.no_grad():
        first = plan(policy, x, branching)[1]
        th.testing.assert_close(plan(policy, x, branching)[1], first, rtol=0, atol=0)
        th.testing.assert_close(first, reference_plan(policy, x, branching)[1], rtol=1e-5, atol=1e-5)


def test_predict_in_inference_mode_interleaves_with_training_and_plain_planning(make_crar):
    """predict() runs under inference_mode: the fused step's cache it builds there stays usable outside it (plain
    no_grad planning), and is rebuilt after the optimizer changes the heads."""
    from sb3_crar._reference import reference_plan
    from sb3_crar.planning import plan, resolve_branching

    model = make_crar(policy_kwargs=dict(latent_dim=4), buffer_size=200, learning_starts=50, planning_depth=2, seed=0)
    policy = model.policy
    env = model.get_env()
    assert env is not None
    obs = env.reset()
    branching = resolve_branching(None, 2, policy.n_actions)
    for _ in range(3):
        actions, _ = model.predict(obs, deterministic=True)
        with th.no_grad():
            x = policy.encode(th.as_tensor(obs, device=policy.device))
            planned_actions, q_plan = plan(policy, x, branching)  # outside inference mode, on the cache predict built
            th.testing.assert_close(q_plan, reference_plan(policy, x, branching)[1], rtol=1e-5, atol=1e-5)
        assert actions.tolist() == planned_actions.tolist()
        model.learn(60, reset_num_timesteps=False)  # optimizer steps change the heads in place
