"""Offline losses: jit/vmap safety, formulas against hand computations, and tiny learning checks."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rdrl_jax import losses
from rdrl_jax.losses.sac import ActorCriticNets
from rdrl_jax.networks import CriticEnsemble, DeterministicActor, TanhGaussianActor, sample_tanh_gaussian
from rdrl_jax.types import Slices

D, A, B = 3, 2, 16
LOW, HIGH = -jnp.ones(A), jnp.ones(A)


def make_nets(deterministic=False, hidden=(8, 8), num_critics=2, action_size=A, low=LOW, high=HIGH):
    actor = DeterministicActor(action_size, hidden) if deterministic else TanhGaussianActor(action_size, hidden)
    return ActorCriticNets(actor, CriticEnsemble(hidden, num_critics), low, high)


def make_batch(key, b=B, h=1):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    return Slices(
        obs=jax.random.normal(k1, (b, h + 1, D)),
        action=jax.random.uniform(k2, (b, h, A), minval=-1, maxval=1),
        reward=jax.random.uniform(k3, (b, h)),
        mc_return=jax.random.uniform(k4, (b, h)) * 3,
    )


def init(nets, key):
    ka, kc = jax.random.split(key)
    actor = nets.actor.init(ka, jnp.zeros((1, D)))
    critic = nets.critic.init(kc, jnp.zeros((1, D)), jnp.zeros((1, A)))
    return actor, critic


# --- jit and vmap -----------------------------------------------------------------------------------


@functools.cache
def _params(deterministic=False):
    nets = make_nets(deterministic)
    with jax.ensure_compile_time_eval():  # concrete even when first called inside a trace
        return nets, jax.jit(lambda k: init(nets, k))(jax.random.key(0))


def _grad_norm(g):
    return sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(g))


def _critic_case(fn, **kw):
    def run(key, batch):
        nets, (actor, critic) = _params()

        def f(c):
            return fn(c, batch, key, nets=nets, target_critic_params=critic, actor_params=actor, gamma=0.8, **kw)

        (loss, aux), g = jax.value_and_grad(f, has_aux=True)(critic)
        return loss, aux, _grad_norm(g)

    return run


def _actor_case(fn, deterministic=False):
    def run(key, batch):
        nets, (actor, _) = _params(deterministic)
        (loss, aux), g = jax.value_and_grad(lambda a: fn(a, batch, key, nets=nets), has_aux=True)(actor)
        return loss, aux, _grad_norm(g)

    return run


CASES = {
    "bc_mse": _actor_case(losses.bc_mse_loss, deterministic=True),
    "bc_tanh_mean": _actor_case(losses.bc_tanh_mean_loss),
    "bc_nll": _actor_case(losses.bc_gaussian_nll_loss),
    "cql_h": _critic_case(losses.cql_critic_loss, variant="h"),
    "cql_rho": _critic_case(losses.cql_critic_loss, variant="rho"),
    "calql": _critic_case(losses.calql_critic_loss),
    "mcq": _critic_case(losses.mcq_critic_loss),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_loss_jit_vmap(name):
    """Each loss and its gradient on h=2 slices under jit(vmap): finite, and row i depends on input i only
    (swapping the two inputs swaps the outputs; the two rows differ)."""
    fn = jax.jit(jax.vmap(CASES[name]))
    keys = jax.random.split(jax.random.key(1), 2)
    batches = jax.vmap(lambda k: make_batch(k, h=2))(keys)
    loss, aux, gnorm = fn(keys, batches)
    swapped = fn(keys[::-1], jax.tree.map(lambda x: x[::-1], batches))
    assert loss.shape == (2,) and np.all(np.isfinite(loss)) and np.all(np.isfinite(gnorm)) and np.all(gnorm > 0)
    assert all(np.all(np.isfinite(v)) for v in jax.tree.leaves(aux))
    np.testing.assert_allclose(swapped[0][::-1], loss, rtol=1e-5, atol=1e-6)
    assert not np.isclose(loss[0], loss[1])


# --- formulas ----------------------------------------------------------------------------------------


def test_cql_h_penalty_matches_hand_computation():
    rng = np.random.default_rng(0)
    q_rand, q_pi = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 3, 4))
    logp, q_data = rng.normal(size=(3, 4)), rng.normal(size=(2, 4))
    log_vol = np.log(4.0)
    pen, _ = losses.cql_h_penalty(
        jnp.asarray(q_rand), jnp.asarray(q_pi), jnp.asarray(logp), jnp.asarray(q_data), log_vol
    )
    cat = np.concatenate([q_rand + log_vol, q_pi - logp[None]], axis=1)
    lse = np.log(np.exp(cat).sum(1)) - np.log(6)
    np.testing.assert_allclose(pen, (lse - q_data).mean(-1), rtol=1e-5)


def test_cql_rho_penalty_is_reference_scaled_softmax_expectation():
    rng = np.random.default_rng(1)
    q_pi, q_data = rng.normal(size=(2, 5, 3)), rng.normal(size=(2, 3))
    pen, _ = losses.cql_rho_penalty(jnp.asarray(q_pi), jnp.asarray(q_data))
    w = np.exp(q_pi) / np.exp(q_pi).sum(1, keepdims=True)
    expected = ((w * q_pi).sum(1) / 5 - q_data).mean(-1)  # reference: (q * softmax(q)).mean(dim=actions)
    np.testing.assert_allclose(pen, expected, rtol=1e-5)
    # gradients flow through the softmax weights as well as Q (no stop-gradient)
    g = jax.grad(lambda q: losses.cql_rho_penalty(q, jnp.asarray(q_data))[0].sum())(jnp.asarray(q_pi))
    w_only = w / 5  # what the gradient would be with the weights held constant
    assert not np.allclose(g, w_only, atol=1e-4)


def test_log_box_volume():
    np.testing.assert_allclose(
        losses.cql.log_box_volume(jnp.array([-1.0, 0.0]), jnp.array([1.0, 0.5])), np.log(2.0 * 0.5), rtol=1e-6
    )


def test_tanh_gaussian_log_prob_matches_sampler():
    low, high = jnp.array([-2.0, 0.0]), jnp.array([2.0, 0.81])
    mean = jnp.array([[0.3, -0.5], [1.0, 0.2]])
    log_std = jnp.array([[-1.0, -0.5], [-2.0, 0.0]])
    a, logp = sample_tanh_gaussian(mean, log_std, jax.random.key(0), low, high)
    np.testing.assert_allclose(losses.tanh_gaussian_log_prob(mean, log_std, a, low, high), logp, rtol=1e-3, atol=1e-3)


def test_calql_floor_holds():
    rng = np.random.default_rng(2)
    n, m = 4, 6
    q_rand = jnp.asarray(rng.normal(size=(2, n, m)))
    q_pi = jnp.asarray(rng.normal(size=(2, n, m)) - 5.0)  # far below the MC returns
    q_next = jnp.asarray(rng.normal(size=(2, n, m)))
    logp, logp_next = jnp.asarray(rng.normal(size=(n, m))), jnp.asarray(rng.normal(size=(n, m)))
    q_data, mc = jnp.asarray(rng.normal(size=(2, m))), jnp.asarray(rng.uniform(1, 2, size=(m,)))
    floored = losses.calibrate(q_pi, mc)
    assert np.all(floored >= mc[None, None]) and np.all(floored == jnp.maximum(q_pi, mc))
    pen, _, below = losses.calql_penalty(q_rand, q_pi, logp, q_next, logp_next, q_data, mc, 0.0)
    # the same penalty with the policy Q values replaced by their floors by hand
    pen_hand, _, _ = losses.calql_penalty(
        q_rand, jnp.broadcast_to(mc, q_pi.shape), logp, jnp.maximum(q_next, mc), logp_next, q_data, mc, 0.0
    )
    np.testing.assert_allclose(pen, pen_hand, rtol=1e-6)
    assert float(below) >= 0.5  # every pi(s) value was below its floor
    # floored entries pass no gradient to Q
    g = jax.grad(lambda q: losses.calql_penalty(q_rand, q, logp, q_next, logp_next, q_data, mc, 0.0)[0].sum())(q_pi)
    np.testing.assert_array_equal(g, 0.0)
    # the floor can only raise the pushed-up term: penalty >= the unfloored CQL-style value
    cat = jnp.concatenate([q_rand, q_pi - logp[None], q_next - logp_next[None]], axis=1)
    unfloored = (jax.nn.logsumexp(cat, axis=1) - jnp.log(3.0 * n) - q_data).mean(-1)
    assert np.all(pen >= unfloored - 1e-6)


# --- tiny learning checks ------------------------------------------------------------------------------


def _fit(loss_fn, params, steps, lr=1e-2):
    tx = optax.adam(lr)

    def body(carry, key):
        p, o = carry
        g = jax.grad(lambda p: loss_fn(p, key)[0])(p)
        u, o = tx.update(g, o, p)
        return (optax.apply_updates(p, u), o), None

    (params, _), _ = jax.lax.scan(body, (params, tx.init(params)), jax.random.split(jax.random.key(9), steps))
    return params


def test_cql_penalty_lowers_q_of_out_of_distribution_actions():
    """One state, dataset actions near +0.5, zero rewards: CQL pushes Q(s, -0.8) below Q(s, +0.5); TD does not."""
    a1 = 1
    nets = make_nets(hidden=(16, 16), action_size=a1, low=-jnp.ones(1), high=jnp.ones(1))
    obs = jnp.zeros((32, 2, D))
    acts = 0.5 + 0.05 * jax.random.normal(jax.random.key(0), (32, 1, a1))
    batch = Slices(obs, acts, jnp.zeros((32, 1)), jnp.zeros((32, 1)))
    actor = nets.actor.init(jax.random.key(1), jnp.zeros((1, D)))
    critic0 = nets.critic.init(jax.random.key(2), jnp.zeros((1, D)), jnp.zeros((1, a1)))

    def loss(c, key, weight):
        return losses.cql_critic_loss(
            c,
            batch,
            key,
            nets=nets,
            target_critic_params=critic0,
            actor_params=actor,
            gamma=0.8,
            variant="h",
            weight=weight,
        )

    fit = jax.jit(lambda w: _fit(lambda c, k: loss(c, k, w), critic0, steps=120))  # one compile, two weights

    def gap(weight):
        c = fit(jnp.float32(weight))
        q_in = nets.critic.apply(c, jnp.zeros((1, D)), jnp.full((1, 1), 0.5)).min()
        q_out = nets.critic.apply(c, jnp.zeros((1, D)), jnp.full((1, 1), -0.8)).max()
        return float(q_in - q_out)

    assert gap(5.0) > 0.5
    assert abs(gap(0.0)) < 0.2


def test_mcq_converges_to_monte_carlo_returns():
    """4 episodes of 5 steps with one-hot states: Q(s_t, a_t) -> G_t when every target is the MC return."""
    e, t, gamma = 4, 5, 0.8
    rewards = jnp.asarray(np.random.default_rng(0).uniform(0, 1, size=(e, t)), jnp.float32)
    g = losses.common.h_step_targets(rewards, jnp.zeros(e), gamma)  # no bootstrap: the MC return-to-go
    states = jnp.eye(e * (t + 1)).reshape(e, t + 1, -1)
    obs = jnp.stack([states[:, :-1], states[:, 1:]], axis=2).reshape(e * t, 2, -1)  # (s_t, s_t+1)
    batch = Slices(obs, jnp.zeros((e * t, 1, A)), rewards.reshape(e * t, 1), g.reshape(e * t, 1))
    dim = states.shape[-1]
    nets = ActorCriticNets(TanhGaussianActor(A, (16,)), CriticEnsemble((32, 32), 2), LOW, HIGH)
    actor = nets.actor.init(jax.random.key(0), jnp.zeros((1, dim)))
    critic = nets.critic.init(jax.random.key(1), jnp.zeros((1, dim)), jnp.zeros((1, A)))

    def loss(c, key):
        return losses.mcq_critic_loss(
            c, batch, key, nets=nets, target_critic_params=critic, actor_params=actor, gamma=gamma, bootstrap_prob=0.0
        )

    c = jax.jit(functools.partial(_fit, loss, steps=300))(critic)
    q = nets.critic.apply(c, batch.obs[:, 0], batch.action[:, 0])  # [N, e*t]
    np.testing.assert_allclose(q, np.broadcast_to(batch.mc_return[:, 0], q.shape), atol=0.05)


def test_mcq_bootstrap_probability():
    nets, (actor, critic) = _params()
    batch = make_batch(jax.random.key(1))
    run = jax.jit(
        jax.vmap(
            lambda k: losses.mcq_critic_loss(
                critic, batch, k, nets=nets, target_critic_params=critic, actor_params=actor, gamma=0.8
            )[1]["mcq_bootstrapped"]
        )
    )
    frac = float(run(jax.random.split(jax.random.key(2), 2000)).mean())
    assert 0.07 < frac < 0.13


@pytest.mark.parametrize("kind", ["mse", "tanh_mean", "nll"])
def test_bc_recovers_a_linear_policy(kind):
    w = jnp.array([[0.5, -0.3], [0.2, 0.4], [-0.3, 0.1]])  # |a| <= 1 for obs in [-1, 1]^3
    obs = jax.random.uniform(jax.random.key(0), (256, 2, D), minval=-1, maxval=1)
    batch = Slices(obs, (obs[:, :1] @ w), jnp.zeros((256, 1)), jnp.zeros((256, 1)))
    nets = make_nets(deterministic=kind == "mse", hidden=(32, 32))
    actor = nets.actor.init(jax.random.key(1), jnp.zeros((1, D)))
    fn = losses.BC_LOSSES[kind]
    actor = jax.jit(functools.partial(_fit, lambda p, k: fn(p, batch, k, nets=nets), steps=300, lr=3e-3))(actor)
    test_obs = jax.random.uniform(jax.random.key(5), (512, D), minval=-0.9, maxval=0.9)
    out = nets.actor.apply(actor, test_obs)
    pred = out if kind == "mse" else jnp.tanh(out[0])
    assert float(jnp.mean((pred - test_obs @ w) ** 2)) < 2e-3
