"""SAC/TD3 losses: known values, gradient flow, and the same numbers under jit and vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import losses
from rdrl_jax.agents import SAC, TD3, SACConfig, TD3Config
from rdrl_jax.loop import compiler_options
from rdrl_jax.types import Slices

B, H, D, A = 6, 3, 5, 2


def batch(key=0):
    k = jax.random.split(jax.random.key(key), 4)
    return Slices(
        jax.random.normal(k[0], (B, H + 1, D)),
        jax.random.uniform(k[1], (B, H, A), minval=-1, maxval=1),
        jax.random.normal(k[2], (B, H)),
        jax.random.normal(k[3], (B, H)),
    )


def test_h_step_targets_match_explicit_recursion():
    r = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    boot = np.random.default_rng(1).normal(size=(4,)).astype(np.float32)
    g = 0.8
    expect = np.zeros_like(r)
    expect[:, 2] = r[:, 2] + g * boot
    expect[:, 1] = r[:, 1] + g * expect[:, 2]
    expect[:, 0] = r[:, 0] + g * expect[:, 1]
    for fn in (losses.h_step_targets, jax.jit(losses.h_step_targets, static_argnums=2)):
        np.testing.assert_allclose(fn(jnp.asarray(r), jnp.asarray(boot), g), expect, rtol=1e-5)
    vm = jax.vmap(losses.h_step_targets, (0, 0, None))(jnp.stack([r, 2 * r]), jnp.stack([boot, boot]), g)
    np.testing.assert_allclose(vm[0], expect, rtol=1e-5)


def test_h_step_targets_rejects_bad_shapes():
    with pytest.raises(AssertionError):
        losses.h_step_targets(jnp.zeros((4, 3)), jnp.zeros((5,)), 0.9)


def test_ensemble_min_full_and_subsets():
    q = jnp.array([[3.0, 1.0], [2.0, 5.0], [4.0, 0.0], [9.0, 9.0], [1.5, 7.0]])  # [N=5, B=2]
    np.testing.assert_array_equal(losses.ensemble_min(q), [1.5, 0.0])
    np.testing.assert_array_equal(losses.ensemble_min(q, jax.random.key(0), 5), [1.5, 0.0])
    picks = set()
    fn = jax.jit(losses.ensemble_min)  # k traced: a random k (CHEQ) compiles once
    for i in range(200):
        m1 = np.asarray(losses.ensemble_min(q, jax.random.key(i), 1))
        rows = [j for j in range(5) if np.array_equal(np.asarray(q[j]), m1)]
        assert len(rows) == 1  # a single critic: the min is one row, not mixed across the batch
        picks.add(rows[0])
        m2 = fn(q, jax.random.key(i), jnp.int32(2))
        assert any(np.array_equal(np.minimum(q[a], q[b]), m2) for a in range(5) for b in range(a + 1, 5))
    assert picks == set(range(5))  # every member gets drawn


def test_critic_regression_loss_value_and_mask():
    q = jnp.array([[[1.0, 2.0]], [[0.0, 0.0]]])  # [N=2, B=1, h=2]
    t = jnp.array([[0.0, 0.0]])
    assert float(losses.critic_regression_loss(q, t)) == pytest.approx(2.5)  # (1+4)/2 + 0
    assert float(losses.critic_regression_loss(q, t, jnp.array([0.0, 1.0]))) == pytest.approx(0.0)


def make_sac(**kw):
    ag = SAC.build(SACConfig(hidden=(16, 16), batch_size=B, horizon=H, **kw), D, A, -jnp.ones(A), jnp.ones(A))
    return ag, ag.init(jax.random.key(0))


def test_sac_critic_loss_with_zero_discount_regresses_on_rewards():
    ag, st = make_sac()
    b = batch()
    loss, _ = losses.sac_critic_loss(
        st.critic_params,
        b,
        jax.random.key(1),
        nets=ag.nets,
        target_critic_params=st.target_critic_params,
        actor_params=st.actor_params,
        log_alpha=st.log_alpha,
        gamma=0.0,
    )
    q = ag.nets.critic.apply(st.critic_params, b.obs[:, :H], b.action)
    expect = ((q - b.reward[None]) ** 2).mean(axis=(1, 2)).sum()
    np.testing.assert_allclose(loss, expect, rtol=1e-5)


def test_sac_critic_gradient_does_not_reach_targets():
    ag, st = make_sac()
    fn = functools.partial(
        losses.sac_critic_loss, nets=ag.nets, actor_params=st.actor_params, log_alpha=st.log_alpha, gamma=0.8
    )
    g_target = jax.grad(lambda tp: fn(st.critic_params, batch(), jax.random.key(0), target_critic_params=tp)[0])(
        st.target_critic_params
    )
    assert all(float(jnp.abs(x).max()) == 0 for x in jax.tree.leaves(g_target))


def test_temperature_gradient_raises_alpha_when_entropy_too_low():
    # log pi far above -target_entropy means too little entropy: the loss must push log alpha up.
    g = jax.grad(lambda la: losses.temperature_loss(la, jnp.full((8,), 3.0), target_entropy=-2.0)[0])(0.0)
    assert float(g) < 0
    g = jax.grad(lambda la: losses.temperature_loss(la, jnp.full((8,), -5.0), target_entropy=-2.0)[0])(0.0)
    assert float(g) > 0


@pytest.mark.parametrize("units", ["absolute", "half_width"])
def test_td3_target_action_clipped_noise(units):
    """Reference difference 6: the reference adds sigma and the clip in absolute action units (``"absolute"``, the
    default): on the xArm6 gripper's [0, 0.81] the target action moves by up to 0.5, not 0.5 x 0.405."""
    ag = TD3.build(TD3Config(hidden=(8,)), D, A, jnp.array([-1.0, 0.0]), jnp.array([1.0, 0.81]))
    st = ag.init(jax.random.key(0))
    obs = jax.random.normal(jax.random.key(1), (512, D))
    mu = losses.td3.deterministic_action(ag.nets, st.actor_params, obs)
    a = losses.td3_target_action(
        st.actor_params, obs, jax.random.key(2), nets=ag.nets, noise=10.0, noise_clip=0.5, noise_units=units
    )
    scale = 0.5 * (ag.nets.high - ag.nets.low) if units == "half_width" else jnp.ones(A)
    dev = jnp.abs(a - mu)
    assert bool(jnp.all(dev <= 0.5 * scale + 1e-6))
    assert bool(jnp.all((a >= ag.nets.low) & (a <= ag.nets.high)))
    # the noise really is there, and on the gripper it reaches past the half-width-scaled clip (0.2025) by default
    assert float(dev[:, 1].max()) > 0.4 * float(scale[1])
    assert (float(dev[:, 1].max()) > 0.3) == (units == "absolute")
    expl = losses.td3.exploration_action(
        mu, jax.random.key(3), low=ag.nets.low, high=ag.nets.high, noise=0.3, units=units
    )
    ratio = float(jnp.std(expl[:, 0] - mu[:, 0]) / jnp.std(expl[:, 1] - mu[:, 1]))  # gripper std 0.3 vs 0.12
    assert (ratio < 1.6) == (units == "absolute"), ratio


def test_td3_actor_loss_reads_the_min_over_critics():
    """Reference difference 6: the reference's TD3 actor maximises min_j Q_j (``self.Q(obs, pi)[1]``); ``actor_q="q1"``
    is the TD3 paper's first critic."""
    ag = TD3.build(TD3Config(hidden=(8,), num_critics=3), D, A, -jnp.ones(A), jnp.ones(A))
    st = ag.init(jax.random.key(0))
    b = batch()
    obs = losses.common.flatten_positions(b)
    q = ag.nets.critic.apply(st.critic_params, obs, losses.td3.deterministic_action(ag.nets, st.actor_params, obs))
    assert not np.allclose(q.min(0), q[0])
    loss, _ = jax.jit(functools.partial(losses.td3_actor_loss, nets=ag.nets, critic_params=st.critic_params))(
        st.actor_params, b, None
    )
    np.testing.assert_allclose(loss, -q.min(0).mean(), rtol=1e-5)
    q1, _ = losses.td3_actor_loss(st.actor_params, b, None, nets=ag.nets, critic_params=st.critic_params, actor_q="q1")
    np.testing.assert_allclose(q1, -q[0].mean(), rtol=1e-5)
    with pytest.raises(ValueError, match="actor_q"):
        TD3Config(actor_q="mean")


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_update_jit_vmap_matches_per_seed(algo):
    """One update vmapped over 3 seeds equals 3 single-seed updates."""
    if algo == "sac":
        ag, _ = make_sac()
    else:
        ag = TD3.build(TD3Config(hidden=(16, 16), batch_size=B, horizon=H), D, A, -jnp.ones(A), jnp.ones(A))
    keys = jax.random.split(jax.random.key(3), 3)
    # one program, not one per eager op, compiled as the trainer compiles its initialisation
    states = jax.jit(jax.vmap(ag.init), compiler_options=compiler_options(None, run_once=True))(keys)
    batches = jax.vmap(lambda k: batch(0)._replace(reward=jax.random.normal(k, (B, H))))(keys)
    new, aux = jax.jit(jax.vmap(ag.update))(states, batches, keys)
    single = jax.jit(ag.update)  # built once: a new jit of the bound method would compile again
    for i in range(3):
        s_i, a_i = single(jax.tree.map(lambda x: x[i], states), jax.tree.map(lambda x: x[i], batches), keys[i])
        np.testing.assert_allclose(aux["critic_loss"][i], a_i["critic_loss"], rtol=1e-4)
        for x, y in zip(jax.tree.leaves(new.critic_params), jax.tree.leaves(s_i.critic_params), strict=True):
            np.testing.assert_allclose(x[i], y, rtol=1e-4, atol=1e-6)


def test_td3_policy_delay_and_polyak_every_step():
    """Reference difference 6: as the reference (``target_network_frequency = 1``, the update counter incremented before
    ``% policy_frequency``), the actor moves on updates 2, 4, ... and both targets after every update."""
    ag = TD3.build(TD3Config(hidden=(8,), batch_size=B, horizon=H, tau=0.5), D, A, -jnp.ones(A), jnp.ones(A))
    st = ag.init(jax.random.key(0))
    upd = jax.jit(ag.update)
    s1, _ = upd(st, batch(), jax.random.key(1))  # update 1: the actor waits, the targets move
    s2, _ = upd(s1, batch(), jax.random.key(2))  # update 2: the actor moves, the targets move
    leaf = lambda t: jax.tree.leaves(t)[0]  # noqa: E731
    np.testing.assert_array_equal(leaf(s1.actor_params), leaf(st.actor_params))
    assert not np.allclose(leaf(s2.actor_params), leaf(s1.actor_params))
    for prev, cur in ((st, s1), (s1, s2)):
        np.testing.assert_allclose(
            leaf(cur.target_critic_params),
            0.5 * leaf(prev.target_critic_params) + 0.5 * leaf(cur.critic_params),
            rtol=1e-6,
        )
        np.testing.assert_allclose(
            leaf(cur.target_actor_params),
            0.5 * leaf(prev.target_actor_params) + 0.5 * leaf(cur.actor_params),
            rtol=1e-6,
        )


def test_td3_delayed_targets_option():
    """``target_update="with_actor"``: the earlier behaviour, targets move only with the delayed actor step."""
    ag = TD3.build(
        TD3Config(hidden=(8,), batch_size=B, horizon=H, tau=0.5, target_update="with_actor"),
        D,
        A,
        -jnp.ones(A),
        jnp.ones(A),
    )
    st = ag.init(jax.random.key(0))
    upd = jax.jit(ag.update)
    s1, _ = upd(st, batch(), jax.random.key(1))
    s2, _ = upd(s1, batch(), jax.random.key(2))
    leaf = lambda t: jax.tree.leaves(t)[0]  # noqa: E731
    np.testing.assert_array_equal(leaf(s1.target_critic_params), leaf(st.target_critic_params))
    expect = 0.5 * leaf(s1.target_critic_params) + 0.5 * leaf(s2.critic_params)
    np.testing.assert_allclose(leaf(s2.target_critic_params), expect, rtol=1e-6)
