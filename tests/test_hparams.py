"""Hyperparameters as data: traced scalars in the agent state, lanes of one program that differ in them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rdrl_jax import variants
from rdrl_jax.agents import SAC, SACConfig
from rdrl_jax.agents.sac import with_hparams
from rdrl_jax.hybrid.sac import HybridBatch, HybridSAC, HybridSACConfig
from rdrl_jax.types import Slices

OBS, ACT, B = 5, 2, 16


def batch(key, n=B, h=3):
    k = jax.random.split(key, 3)
    return Slices(
        jax.random.normal(k[0], (n, h + 1, OBS)),
        jax.random.uniform(k[1], (n, h, ACT), minval=-1, maxval=1),
        jax.random.normal(k[2], (n, h)),
        jnp.zeros((n, h)),
    )


def sac(**kw):
    return SAC.build(SACConfig(hidden=(16, 16), batch_size=B, **kw), OBS, ACT, -jnp.ones(ACT), jnp.ones(ACT))


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_state_hparams_drive_the_update_not_the_static_config():
    fast = dict(gamma=0.9, tau=0.05, actor_lr=1e-3, critic_lr=2e-3, alpha_lr=5e-4)
    a_default, a_fast = sac(), sac(**fast)
    key, b = jax.random.key(0), batch(jax.random.key(1))
    s_fast = a_fast.init(key)
    assert {k: float(v) for k, v in s_fast.hparams.items()} == pytest.approx(fast)
    # The default-config agent given the fast values in its state does exactly what the fast agent does.
    s_moved = with_hparams(a_default.init(key), **fast)
    update_default = jax.jit(a_default.update)  # one jit, reused: a new jit of a bound method compiles again
    out_fast, _ = jax.jit(a_fast.update)(s_fast, b, key)
    out_moved, _ = update_default(s_moved, b, key)
    assert leaves_equal(out_fast, out_moved)
    out_default, _ = update_default(a_default.init(key), b, key)
    assert not leaves_equal(out_default.actor_params, out_fast.actor_params)


def test_learning_rate_is_the_adam_step_size():
    """Unit-step Adam scaled by the state's rate gives optax.adam(lr)'s first step: -lr * sign(g) (m/sqrt(v))."""
    agent = sac(critic_lr=1e-2)
    s = agent.init(jax.random.key(0))
    new, _ = agent.critic_step(s, batch(jax.random.key(1)), jax.random.key(2))
    delta = jax.tree.leaves(jax.tree.map(lambda n, o: n - o, new.critic_params, s.critic_params))
    # Adam's first step moves every parameter with a non-zero gradient by lr (eps = 1e-8 aside).
    moved = np.concatenate([np.abs(np.asarray(d)).ravel() for d in delta])
    moved = moved[moved > 0]
    np.testing.assert_allclose(moved, 1e-2, rtol=1e-3)


def test_lanes_with_different_hparams_equal_separate_runs_and_compile_once():
    agent = sac()
    keys = jax.random.split(jax.random.key(3), 2)  # two lanes: each separate run is one more compile
    lrs = jnp.array([3e-4, 3e-3])
    gammas = jnp.array([0.8, 0.99])
    states = jax.vmap(agent.init)(keys)
    states = states.replace(hparams={**states.hparams, "actor_lr": lrs, "critic_lr": lrs, "gamma": gammas})
    b = batch(jax.random.key(4))
    traces = []

    def step(s, k):
        traces.append(1)
        return agent.update(s, b, k)

    stepped = jax.jit(jax.vmap(step))
    lanes, _ = stepped(states, keys)
    lanes, _ = stepped(lanes, keys)  # new values in the state, same program
    assert len(traces) == 1
    for i in range(2):
        one = sac(actor_lr=float(lrs[i]), critic_lr=float(lrs[i]), gamma=float(gammas[i]))
        s = one.init(keys[i])
        update = jax.jit(one.update)  # one compile per config: the hyperparameters are constants in it
        s, _ = update(s, b, keys[i])
        s, _ = update(s, b, keys[i])
        mine = jax.tree.map(lambda x: x[i], lanes)
        for x, y in zip(jax.tree.leaves(mine), jax.tree.leaves(s), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def test_with_hparams_rejects_unknown_names():
    s = sac().init(jax.random.key(0))
    with pytest.raises(ValueError, match="unknown traced hyperparameters"):
        with_hparams(s, learning_rate=1e-3)


def test_bc_weight_zero_is_sac_and_one_is_aux_bc():
    def hybrid(auxbc):
        cfg = HybridSACConfig(hidden=(16, 16), batch_size=B, auxbc=auxbc)
        return HybridSAC.build(cfg, OBS, ACT, -jnp.ones(ACT), jnp.ones(ACT))

    plain, bc = hybrid(False), hybrid(True)
    key = jax.random.key(5)
    rl, off = batch(jax.random.key(6)), batch(jax.random.key(7))
    s = bc.init(key)
    sac_out, _ = jax.jit(plain.actor_step)(plain.init(key), HybridBatch(rl, None), key)
    zero_out, _ = jax.jit(bc.actor_step)(with_hparams(s, bc_weight=0.0), HybridBatch(rl, off), key)
    one_out, aux = jax.jit(bc.actor_step)(s, HybridBatch(rl, off), key)
    np.testing.assert_allclose(
        jax.tree.leaves(zero_out.actor_params)[0], jax.tree.leaves(sac_out.actor_params)[0], rtol=1e-6, atol=1e-7
    )
    assert leaves_equal(zero_out.log_alpha, sac_out.log_alpha)
    assert "bc_loss" in aux
    assert not leaves_equal(one_out.actor_params, sac_out.actor_params)


def test_program_key_ignores_traced_hparams_only():
    c = variants.make_config("demos-prefill-none-none")
    assert variants.program_key(c) == variants.program_key(variants.with_hparams(c, critic_lr=1e-3, gamma=0.95))
    assert variants.program_key(c) != variants.program_key(
        variants.make_config("demos-prefill-none-none", num_critics=3)
    )
    with pytest.raises(ValueError, match="not a traced hyperparameter"):
        variants.with_hparams(c, num_critics=3)


def test_prefill_with_and_without_auxbc_share_a_program():
    names = variants.list_variants()
    configs = [variants.make_config(n) for n in names]
    groups = variants.stack_groups(configs)
    assert len(groups) == 12  # 16 shape groups; the 4 prefill pairs (with/without aux-BC) merge
    assert sorted(i for g in groups for i in g) == list(range(len(names)))
    harmonised = variants.harmonise(configs)
    for c, h in zip(configs, harmonised):
        if c.prefill and not c.agent.auxbc:
            assert h.agent.auxbc and h.agent.bc_weight == 0.0 and h.name == c.name
        else:
            assert h == c
    # Alone, a prefill variant keeps its plain program (no unused aux-BC term).
    alone = variants.harmonise([variants.make_config("demos-prefill-none-none")])[0]
    assert not alone.agent.auxbc


def test_prepare_puts_each_configs_hparams_in_its_lanes():
    env = envs.make("PointReach")
    tiny = dict(
        hidden=(16,),
        batch_size=16,
        num_envs=4,
        learning_starts=64,
        eval_every=64,
        eval_envs=2,
        eval_steps=5,
        buffer_capacity=500,
    )
    base = variants.make_config("none-none-none-none", **tiny)
    other = variants.with_hparams(base, critic_lr=1e-3, tau=0.05)
    keys = jax.random.split(jax.random.key(0), 2)
    trainer = variants.build(base, env)
    _, s0 = variants.prepare(base, env, keys, trainer=trainer)
    _, s1 = variants.prepare(other, env, keys, trainer=trainer)
    np.testing.assert_allclose(s0.agent.hparams["critic_lr"], [base.agent.critic_lr] * 2)
    np.testing.assert_allclose(s1.agent.hparams["critic_lr"], [1e-3, 1e-3])
    np.testing.assert_allclose(s1.agent.hparams["tau"], [0.05, 0.05])
    assert leaves_equal(s0.agent.actor_params, s1.agent.actor_params)  # same seeds, same initial networks
    stacked = variants.concat_seeds([s0, s1])
    seeds, _, curves = variants.train(trainer, jnp.concatenate([keys, keys]), 128, initial=stacked)
    assert curves.success.shape[0] == 4 and not bool(curves.diverged.any())
    np.testing.assert_allclose(seeds.agent.hparams["critic_lr"], [base.agent.critic_lr] * 2 + [1e-3] * 2)
    # Lanes 0 and 2 start equal (same key, same networks, same envs) and differ only in hparams.
    lane = lambda i: jax.tree.map(lambda x: x[i], seeds.agent.critic_params)  # noqa: E731
    assert int(seeds.agent.steps[0]) > 0 and not leaves_equal(lane(0), lane(2))
