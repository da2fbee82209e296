"""Laws of the action mixers (rdrl_jax.mixers), all under jit and vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import action_transforms as T
from rdrl_jax import mixers as M

LOW, HIGH = -jnp.ones(2), jnp.ones(2)
OBS = jax.random.uniform(jax.random.key(0), (8, 6), minval=-1, maxval=1)
KEYS = jax.random.split(jax.random.key(1), 8)


def rl_policy(params, obs, key):
    """A stochastic 'RL policy': tanh of a linear map plus noise."""
    return jnp.tanh(obs[..., :2] * params + 0.3 * jax.random.normal(key, (2,)))


def rl_eval(params, obs, key):
    return jnp.tanh(obs[..., :2] * params)


def prior(params, obs):
    return jnp.clip(obs[..., 4:6] * params, -1, 1)


def q_prefers_prior(critic, obs, action):
    """Higher for actions near the prior's: [N] with N = 3."""
    return -jnp.sum((action - prior(1.0, obs)) ** 2) + critic


def residual_policy(params, obs_in, key):
    return params * jnp.tanh(obs_in[..., :2] + jax.random.normal(key, (2,)))


PARAMS = M.MixParams(actor=0.5, critic=jnp.array([0.0, 0.1, 0.2]), prior=1.0)


def run(mixer, params=PARAMS, state=None, obs=OBS, keys=KEYS):
    state = mixer.init((obs.shape[0],)) if state is None else state
    return jax.jit(jax.vmap(mixer.act, (None, 0, 0, 0)))(params, obs, keys, state)


def make(name, policy=rl_policy):
    if name == "identity":
        return M.identity(policy, rl_eval)
    if name == "ibrl":
        return M.ibrl(policy, rl_eval, prior, q_prefers_prior)
    if name == "cheq":
        return M.cheq(
            lambda p, o, k: policy(p, o[..., :6], k), rl_eval, prior, lambda c, o, a: q_prefers_prior(c, o[..., :6], a)
        )
    return M.residual(lambda p, o, k: policy(p, o, k), rl_eval, prior)


def test_identity_mixer_is_the_policy():
    out, _ = run(make("identity"))
    expected = jax.vmap(rl_policy, (None, 0, 0))(0.5, OBS, KEYS)
    np.testing.assert_allclose(out.executed, expected, atol=1e-6)  # jit vs eager rounding only
    np.testing.assert_array_equal(out.stored, out.executed)
    np.testing.assert_array_equal(out.obs, OBS)


@pytest.mark.parametrize("name", ["identity", "ibrl", "cheq", "resrl"])
@pytest.mark.parametrize("where", ["before", "after"])
def test_identity_transform_changes_nothing(name, where):
    base = make(name)
    if where == "before":
        wrapped = make(name, T.transform_policy(rl_policy, T.identity_transform()))
    else:
        wrapped = T.transform_output(base, T.identity_transform())
    a, sa = run(base)
    b, sb = run(wrapped)
    for x, y in zip(jax.tree.leaves((a, sa)), jax.tree.leaves((b, sb)), strict=True):
        np.testing.assert_array_equal(x, y)


def test_zero_residual_is_the_prior():
    zero = M.residual(lambda p, o, k: jnp.zeros(2), lambda p, o, k: jnp.zeros(2), prior)
    out, _ = run(zero)
    np.testing.assert_allclose(out.executed, jax.vmap(prior, (None, 0))(1.0, OBS), atol=1e-6)
    ev = jax.jit(jax.vmap(zero.evaluate, (None, 0, 0, None)))(PARAMS, OBS, KEYS, ())
    np.testing.assert_allclose(ev, jax.vmap(prior, (None, 0))(1.0, OBS), atol=1e-6)


def test_translation_commutes_with_the_residual_mixer():
    """resrl(shift(c) . pi) == shift(c) . resrl(pi): the two documented orders agree for an affine mixer."""
    c = jnp.array([0.1, -0.2])
    before = make("resrl", T.transform_policy(residual_policy, T.shift(c)))
    after = T.transform_output(make("resrl", residual_policy), T.shift(c))
    np.testing.assert_allclose(run(before)[0].executed, run(after)[0].executed, atol=1e-6)


@pytest.mark.parametrize("name", ["identity", "ibrl", "cheq", "resrl"])
def test_clip_after_mixing_keeps_actions_in_the_box(name):
    big = T.transform_policy(rl_policy, T.chain(T.shift(3.0), T.gaussian_noise(2.0, LOW, HIGH)))
    mixer = T.transform_output(make(name, big), T.clip(LOW, HIGH))
    out, _ = run(mixer)
    assert jnp.all(out.executed <= 1.0) and jnp.all(out.executed >= -1.0)


def test_noise_before_vs_after_ibrl():
    """Before mixing IBRL compares the noisy proposal; after mixing the noise lands on the winner (prior too)."""
    noise = T.gaussian_noise(0.5, LOW, HIGH)
    after = run(T.transform_output(make("ibrl"), noise))[0].executed
    before = run(make("ibrl", T.transform_policy(rl_policy, noise)))[0].executed
    a_il = jax.vmap(prior, (None, 0))(1.0, OBS)
    # With a critic that prefers the prior, pre-mixing noise never beats it: the prior is executed exactly.
    np.testing.assert_allclose(before, a_il, atol=1e-6)
    assert not np.allclose(after, a_il)


def test_ibrl_picks_the_higher_value_and_evaluates_the_rl_policy():
    out, _ = run(make("ibrl"))
    np.testing.assert_allclose(out.executed, jax.vmap(prior, (None, 0))(1.0, OBS))
    # A critic preferring the RL action flips the choice.
    far = M.ibrl(rl_policy, rl_eval, lambda p, o: jnp.full(2, 5.0), q_prefers_prior)
    out, _ = run(far)
    np.testing.assert_allclose(
        out.executed,
        jax.vmap(rl_policy, (None, 0, 0))(0.5, OBS, jax.vmap(lambda k: jax.random.split(k, 3)[0])(KEYS)),
        atol=1e-6,
    )
    ev = jax.vmap(far.evaluate, (None, 0, 0, None))(PARAMS, OBS, KEYS, ())
    np.testing.assert_allclose(ev, jax.vmap(rl_eval, (None, 0, None))(0.5, OBS, None))


def test_ibrl_bootstrap_is_the_max_of_the_two_minima():
    q_il = jnp.array([[1.0, 5.0], [2.0, 6.0]])
    q_rl = jnp.array([[3.0, 0.0], [4.0, 1.0]])
    np.testing.assert_allclose(M.ibrl_bootstrap(q_il, q_rl, jax.random.key(0)), [3.0, 5.0])


def test_cheq_lambda_schedule():
    u = jnp.array([0.0, 0.15, 0.2125, 0.275, 1.0])
    np.testing.assert_allclose(jax.jit(M.cheq_lambda)(u), [1.0, 1.0, 0.6, 0.2, 0.2], atol=1e-6)


def test_cheq_mixes_with_the_previous_lambda_and_stores_a_rl():
    mixer = make("cheq")
    lam0 = jnp.full((8,), 0.5)
    out, lam1 = run(mixer, state=lam0)
    a_il = jax.vmap(prior, (None, 0))(1.0, OBS)
    np.testing.assert_allclose(out.executed, 0.5 * out.stored + 0.5 * a_il, atol=1e-6)
    np.testing.assert_allclose(out.obs[:, -1], 0.5)  # the stored state carries the lambda used
    # u = population std of [c, c + 0.1, c + 0.2] = 0.0816 <= 0.15: confident -> lambda = 1.
    np.testing.assert_allclose(lam1, 1.0)
    # Before learning starts the proposal is uniform and lambda stays.
    out, lam = run(mixer, params=PARAMS._replace(learning=False), state=lam0)
    np.testing.assert_allclose(lam, 0.5)
    assert jnp.all(jnp.abs(out.stored) <= 1.0)
    np.testing.assert_allclose(M.cheq_uncertainty(jnp.array([1.0, 3.0])), 1.0)


def test_cheq_masks_and_subsets():
    keys = jax.random.split(jax.random.key(3), 2000)
    masks = jax.vmap(lambda k: M.cheq_critic_mask(k, 5))(keys)
    assert abs(float(masks.mean()) - 0.8) < 0.03
    ks = jax.vmap(lambda k: M.cheq_target_subset(k, 5))(keys)
    assert set(np.unique(ks).tolist()) == {2, 3, 4, 5}
    assert set(np.unique(jax.vmap(lambda k: M.cheq_target_subset(k, 2))(keys)).tolist()) == {2}


def test_mixers_vmap_over_seeds():
    """A second vmap (over seeds, with per-seed parameters) runs every mixer."""
    for name in ["identity", "ibrl", "cheq", "resrl"]:
        mixer = make(name)
        params = M.MixParams(
            actor=jnp.array([0.5, 0.7]),
            critic=jnp.zeros((2, 3)),
            prior=jnp.array([1.0, 0.9]),
            learning=jnp.array([True, True]),
        )
        state = jnp.broadcast_to(mixer.init((8,)), (2, 8)) if name == "cheq" else ()
        f = jax.jit(jax.vmap(jax.vmap(mixer.act, (None, 0, 0, 0)), (0, None, None, 0)))
        out, _ = f(params, OBS, KEYS, state)
        assert out.executed.shape == (2, 8, 2)
