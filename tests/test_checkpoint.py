"""Checkpoints: latest/best bookkeeping, exact restore, and partial loading both ways (ensemble size, extra inputs)."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import checkpoint
from rdrl_jax.agents.offline import make_offline_agent
from rdrl_jax.agents.sac import SAC, SACConfig
from rdrl_jax.agents.td3 import TD3, TD3Config
from rdrl_jax.networks import CriticEnsemble, TanhGaussianActor
from rdrl_jax.pretrain import finetune_state

D, A, H = 4, 2, (8, 8)
LOW, HIGH = -jnp.ones(A), jnp.ones(A)


def fake(fn, *args, seed=0):
    """A tree shaped like ``fn(*args)`` (via eval_shape: nothing is compiled), filled with random numbers."""
    rng = np.random.default_rng(seed)

    def fill(x):
        if jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(rng.normal(scale=0.5, size=x.shape), x.dtype)
        return jnp.zeros(x.shape, x.dtype)

    return jax.tree.map(fill, jax.eval_shape(fn, *args))


def _equal(a, b):
    return all(bool(jnp.array_equal(x, y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_checkpoint_dir_keeps_latest_and_best(tmp_path):
    agent = make_offline_agent("cql_h", D, A, LOW, HIGH, hidden=H)
    tree = {"agent": fake(agent.init, jax.random.key(0)), "key": jax.random.key(3), "step": jnp.int32(7)}
    ck = checkpoint.CheckpointDir(tmp_path / "ck")
    for step, metric in ((1, 1.0), (2, 3.0), (3, 0.5), (4, 2.0)):
        t = jax.tree.map(lambda x: x + step if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)
        ck.save(step, t, metric=metric, meta={"note": f"s{step}"})
    idx = ck.index()
    assert idx["latest"] == "step_4" and idx["best"] == "step_2"
    assert sorted(e for e in os.listdir(ck.root) if e.startswith("step_")) == ["step_2", "step_4"]
    assert ck.meta("best")["note"] == "s2" and ck.meta("best")["metric"] == 3.0
    best = ck.restore("best", target=tree)
    expect = jax.tree.map(lambda x: x + 2 if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)
    assert type(best["agent"]) is type(tree["agent"])
    assert _equal(best["agent"], expect["agent"])
    assert jnp.array_equal(jax.random.key_data(best["key"]), jax.random.key_data(tree["key"]))
    raw = ck.restore("latest")  # no target: nested dicts
    assert set(raw["agent"]) >= {"actor_params", "critic_params", "target_critic_params", "log_alpha"}
    with pytest.raises(FileNotFoundError):
        checkpoint.CheckpointDir(tmp_path / "empty").path("best")


def _critic(n, obs, key=0):
    net = CriticEnsemble(H, n)
    return net, fake(net.init, jax.random.key(0), jnp.zeros((1, obs)), jnp.zeros((1, A)), seed=key)


@pytest.mark.parametrize("n_old,n_new", [(2, 5), (5, 2)])
def test_transplant_ensemble_sizes_both_ways(n_old, n_new):
    net_old, old = _critic(n_old, D, 0)
    net_new, fresh = _critic(n_new, D, 1)
    out = checkpoint.transplant(fresh, old, ensemble=True)
    m = min(n_old, n_new)
    for o, f, r in zip(jax.tree.leaves(old), jax.tree.leaves(fresh), jax.tree.leaves(out), strict=True):
        assert r.shape == f.shape
        np.testing.assert_array_equal(r[:m], o[:m])
        np.testing.assert_array_equal(r[m:], f[m:])  # the rest keeps its fresh initialisation
    obs, act = jax.random.normal(jax.random.key(2), (6, D)), jax.random.normal(jax.random.key(3), (6, A))
    np.testing.assert_allclose(net_new.apply(out, obs, act)[:m], net_old.apply(old, obs, act)[:m], rtol=1e-6)


def test_transplant_extra_inputs_actor_and_critic():
    """CHEQ appends lambda to the state: with lambda's new weights zeroed, the new nets equal the old ones."""
    actor = TanhGaussianActor(A, H)
    old_a = fake(actor.init, jax.random.key(0), jnp.zeros((1, D)), seed=0)
    fresh_a = fake(actor.init, jax.random.key(0), jnp.zeros((1, D + 1)), seed=1)
    new_a = checkpoint.transplant(fresh_a, old_a)
    k_old = old_a["params"]["MLP_0"]["Dense_0"]["kernel"]
    k_new = new_a["params"]["MLP_0"]["Dense_0"]["kernel"]
    np.testing.assert_array_equal(k_new[:D], k_old)  # the first n input rows come from the checkpoint
    np.testing.assert_array_equal(k_new[D:], fresh_a["params"]["MLP_0"]["Dense_0"]["kernel"][D:])  # new row fresh
    assert _equal(new_a["params"]["MLP_0"]["Dense_1"], old_a["params"]["MLP_0"]["Dense_1"])
    obs = jax.random.normal(jax.random.key(2), (5, D))
    zero_row = jax.tree.map(lambda x: x, new_a)
    zero_row["params"]["MLP_0"]["Dense_0"]["kernel"] = k_new.at[D:].set(0.0)
    lam = jnp.full((5, 1), 0.7)
    np.testing.assert_allclose(
        actor.apply(zero_row, jnp.concatenate([obs, lam], -1))[0], actor.apply(old_a, obs)[0], rtol=1e-5, atol=1e-6
    )

    net_old, old_c = _critic(2, D, 0)
    net_new, fresh_c = _critic(5, D + 1, 1)
    new_c = checkpoint.transplant(fresh_c, old_c, ensemble=True, insert_inputs_at=D)  # rows: [state, lambda, action]
    kc_old = old_c["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]  # [2, D + A, h]
    kc_new = new_c["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]  # [5, D + 1 + A, h]
    kc_fresh = fresh_c["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]
    np.testing.assert_array_equal(kc_new[:2, :D], kc_old[:, :D])
    np.testing.assert_array_equal(kc_new[:2, D + 1 :], kc_old[:, D:])  # action rows stay on the action inputs
    np.testing.assert_array_equal(kc_new[:2, D], kc_fresh[:2, D])
    np.testing.assert_array_equal(kc_new[2:], kc_fresh[2:])
    zeroed = jax.tree.map(lambda x: x, new_c)
    zeroed["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"] = kc_new.at[:, D].set(0.0)
    act = jax.random.normal(jax.random.key(3), (5, A))
    np.testing.assert_allclose(
        net_new.apply(zeroed, jnp.concatenate([obs, lam], -1), act)[:2],
        net_old.apply(old_c, obs, act),
        rtol=1e-5,
        atol=1e-6,
    )


def test_transplant_refuses_other_shape_changes():
    _, old = _critic(2, D)
    net = CriticEnsemble((16, 8), 2)
    fresh = fake(net.init, jax.random.key(0), jnp.zeros((1, D)), jnp.zeros((1, A)))
    with pytest.raises(ValueError, match="only the ensemble size, extra inputs and output units may differ"):
        checkpoint.transplant(fresh, old, ensemble=True)


def test_finetune_state_from_offline_into_online_sac_and_td3(tmp_path):
    seeds = jax.random.split(jax.random.key(0), 2)
    off = make_offline_agent("cql_h", D, A, LOW, HIGH, hidden=H)
    off_states = fake(jax.vmap(off.init), seeds, seed=3)
    # through a checkpoint, restored without a target (what a later run sees)
    checkpoint.save_tree(tmp_path / "ck", off_states)
    raw = checkpoint.restore_tree(tmp_path / "ck")

    sac = SAC.build(SACConfig(hidden=H, num_critics=5), D + 1, A, LOW, HIGH)  # prefill-size ensemble, CHEQ input
    states = finetune_state(sac, fake(jax.vmap(sac.init), seeds, seed=4), raw)
    assert np.allclose(jnp.exp(states.log_alpha), 1.0) and np.all(states.steps == 0)
    assert all(np.all(x == 0) for x in jax.tree.leaves(states.actor_opt) if x.dtype != jnp.int32)
    obs = jnp.concatenate([jax.random.normal(jax.random.key(1), (2, 3, D)), jnp.zeros((2, 3, 1))], -1)
    act = jax.random.normal(jax.random.key(2), (2, 3, A))
    # critics 0, 1 are the pretrained ones (lambda's fresh weights act on lambda = 0 here: no effect)
    q_new = jax.jit(jax.vmap(sac.nets.critic.apply))(states.critic_params, obs, act)
    q_old = jax.jit(jax.vmap(off.nets.critic.apply))(off_states.critic_params, obs[..., :D], act)
    np.testing.assert_allclose(q_new[:, :2], q_old, rtol=1e-5, atol=1e-6)
    qt_new = jax.jit(jax.vmap(sac.nets.critic.apply))(states.target_critic_params, obs, act)
    qt_old = jax.jit(jax.vmap(off.nets.critic.apply))(off_states.target_critic_params, obs[..., :D], act)
    np.testing.assert_allclose(qt_new[:, :2], qt_old, rtol=1e-5, atol=1e-5)
    k = states.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"]
    np.testing.assert_array_equal(k[:, :D], off_states.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])

    # the other way: fewer critics online, same inputs. The tanh-Gaussian actor (backbone + mean / log-std heads,
    # the reference's shape) is not a deterministic actor (normed layers + one output): TD3 refuses it.
    td3 = TD3.build(TD3Config(hidden=H, num_critics=1), D, A, LOW, HIGH)
    with pytest.raises(ValueError, match="not this agent's actor architecture"):
        finetune_state(td3, fake(jax.vmap(td3.init), seeds, seed=5), off_states)
    t_states = finetune_state(td3, fake(jax.vmap(td3.init), seeds, seed=5), off_states, load_actor=False)
    o = obs[..., :D]
    q1 = jax.jit(jax.vmap(td3.nets.critic.apply))(t_states.critic_params, o, act)
    np.testing.assert_allclose(q1[:, 0], q_old[:, 0], rtol=1e-5, atol=1e-6)

    # one unstacked set of weights broadcast to every seed; actor only
    one = jax.tree.map(lambda x: x[0], off_states)
    b_states = finetune_state(sac, fake(jax.vmap(sac.init), jax.random.split(seeds[0], 3)), one, load_critics=False)
    assert b_states.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == 3


def test_zero_size_leaves_round_trip(tmp_path):
    """Orbax refuses empty arrays; an MJX Data holds some (``act`` is (S, E, 0) without actuator state)."""
    tree = {
        "act": np.zeros((2, 4, 0), np.float32),
        "qpos": np.arange(6, dtype=np.float32).reshape(2, 3),
        "key": jax.random.split(jax.random.key(0), 2),
    }
    checkpoint.save_tree(tmp_path / "c", tree)
    back = checkpoint.restore_tree(tmp_path / "c", tree)
    assert back["act"].shape == (2, 4, 0) and back["act"].dtype == np.float32
    np.testing.assert_array_equal(back["qpos"], tree["qpos"])
    np.testing.assert_array_equal(jax.random.key_data(back["key"]), jax.random.key_data(tree["key"]))
    stored = checkpoint.stored_abstract(tree)
    assert stored["act"].shape == (1,) and stored["qpos"].shape == (2, 3)
