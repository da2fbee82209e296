"""Strategy A pieces (prefill batches, aux-BC, demos/rollout sources), the hybrid agent, and prefill vs SAC."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import envs
from rdrl_jax import metrics, offline_data, replay, variants
from rdrl_jax.hybrid import sac as S
from rdrl_jax.loop import TrainConfig, action_bounds
from tests.test_variants import expert_dataset


@pytest.fixture(scope="module")
def env():
    return envs.make("PointReach")


@pytest.fixture(scope="module")
def dataset(env):
    return expert_dataset(env, jax.random.key(3), episodes=20)


def test_bc_lambda_forms():
    q = jnp.array([[-1.0, -3.0], [-2.0, -2.0]])
    np.testing.assert_allclose(S.bc_lambda(q, 2.5, "faithful"), -1.25)  # the reference's sign flip
    np.testing.assert_allclose(S.bc_lambda(q, 2.5, "abs"), 1.25)
    with pytest.raises(ValueError):
        S.bc_lambda(q, 2.5, "nope")


def test_aux_bc_actor_loss_value():
    q_pi, logp = jnp.array([1.0, 3.0]), jnp.array([-1.0, -3.0])
    pred, target = jnp.zeros((3, 2)), jnp.ones((3, 2))
    loss, aux = jax.jit(S.aux_bc_actor_loss)(q_pi, logp, 0.5, pred, target, 2.0)
    np.testing.assert_allclose(loss, 2.0 * -2.0 + 1.0 + 0.5 * -2.0)
    np.testing.assert_allclose(aux["bc_loss"], 1.0)


def test_demo_buffer_keeps_the_newest_episodes(dataset):
    small = offline_data.demo_buffer(dataset, capacity=5 * 50)
    assert int(small.count) == 5 and small.rows == 5
    np.testing.assert_array_equal(small.obs, dataset.obs[15:20])
    assert int(offline_data.demo_buffer(dataset).count) == 20


def test_burn_in_updates_schedule():
    assert S.burn_in_updates(20_000, 5_000, 64, 64) == 234 * 64
    assert S.burn_in_updates(1_000, 5_000, 64, 64) == 0


def small_trainer(env, mixer="none", prefill=False, auxbc=False, burn_in=0, num_critics=2):
    lo, hi = action_bounds(env)
    cfg = S.HybridSACConfig(
        hidden=(16,), batch_size=8, mixer=mixer, auxbc=auxbc, num_critics=num_critics, actor_burn_in_updates=burn_in
    )
    agent = S.HybridSAC.build(cfg, env.observation_size, env.action_size, lo, hi)
    tc = TrainConfig(num_envs=4, learning_starts=64, eval_every=64, eval_envs=2, eval_steps=5, buffer_capacity=1_000)
    return S.HybridTrainer(env, agent, tc, prefill=prefill, offline_batch=6)


def test_prefill_batch_is_online_then_offline_and_cheq_pads_lambda(env, dataset):
    tr = small_trainer(env, mixer="cheq", prefill=True, auxbc=True)
    seed = tr.init_seed(jax.random.key(0), offline_data.demo_buffer(dataset, 1_000))
    seed = jax.lax.fori_loop(0, 60, lambda i, s: tr.collect_step(s, i % 50, 1_000), seed)
    batch = jax.jit(tr.sample_batch)(seed, jax.random.key(1))
    assert batch.rl.obs.shape == (14, 4, 7) and batch.offline.obs.shape == (6, 4, 7)
    np.testing.assert_array_equal(batch.rl.obs[8:], batch.offline.obs)
    np.testing.assert_array_equal(batch.offline.obs[..., -1], 0.0)  # offline lambda = lam_buffer = 0
    # Online states carry the lambda that was used (0.5 at the start, then the schedule's values).
    assert jnp.all(batch.rl.obs[:8, :, -1] >= 0.2 - 1e-6)


def test_actor_burn_in_freezes_actor_and_alpha(env, dataset):
    tr = small_trainer(env, mixer="resrl", burn_in=3)
    agent = tr.agent
    state = agent.init(jax.random.key(0))
    batch = S.HybridBatch(replay.sample_slices(dataset, jax.random.key(1), 8, 3))
    step = jax.jit(agent.update)
    for i in range(3):
        new, _ = step(state, batch, jax.random.key(i))
        assert all(jax.tree.leaves(jax.tree.map(jnp.array_equal, new.actor_params, state.actor_params)))
        assert new.log_alpha == state.log_alpha
        assert not jnp.array_equal(
            new.critic_params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"],
            state.critic_params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"],
        )
        state = new
    new, _ = step(state, batch, jax.random.key(9))
    assert new.log_alpha != state.log_alpha


def test_residual_actor_starts_as_the_prior(env):
    tr = small_trainer(env, mixer="resrl")
    seed = tr.init_seed(jax.random.key(0))
    obs = seed.env_state.obs
    a = jax.vmap(tr.eval_action, (None, 0, 0))(seed, obs, jax.random.split(jax.random.key(1), 4))
    np.testing.assert_allclose(a, tr.agent.prior_action(seed.agent.prior_params, obs), atol=1e-6)


@pytest.mark.parametrize("warmup", ["policy", "uniform"])
def test_mixers_act_with_their_policy_before_learning_starts(env, warmup):
    """Reference difference 1: by default a residual agent executes a_il + its (zero-mean) residual and CHEQ updates
    its lambda from env step 0, as the reference's ``sample_action`` does; ``warmup="uniform"`` draws the
    residual uniformly in [-1, 1] and keeps lambda at its start value."""
    import dataclasses

    from rdrl_jax.mixers import CHEQ_LAM_START

    def with_warmup(tr):
        return dataclasses.replace(tr, config=dataclasses.replace(tr.config, warmup=warmup))

    res = with_warmup(small_trainer(env, mixer="resrl"))
    seed = res.init_seed(jax.random.key(0))
    steps = 10  # all at env step 0 < learning_starts
    seed = jax.jit(lambda s: jax.lax.fori_loop(0, steps, lambda t, s: res.collect_step(s, t, 0), s))(seed)
    obs, act = seed.staging.obs[:, :steps], seed.staging.action[:, :steps]
    a_il = res.agent.prior_action(seed.agent.prior_params, obs)
    residual = np.abs(np.asarray(act - a_il))  # PointReach's box is [-1, 1]: action units are residual units
    if warmup == "policy":
        assert residual.mean() < 0.3  # |tanh(N(0, e^-1.5))|: mean about 0.17
    else:
        assert 0.4 < residual.mean() < 0.6  # |U[-1, 1]|: mean 0.5

    cheq = with_warmup(small_trainer(env, mixer="cheq"))
    seed = cheq.init_seed(jax.random.key(0))
    lam0 = np.asarray(seed.extras)
    lam1 = np.asarray(jax.jit(lambda s: cheq.collect_step(s, 0, 0))(seed).extras)
    np.testing.assert_array_equal(lam0, CHEQ_LAM_START)
    if warmup == "policy":
        assert np.all(lam1 != lam0) and np.all((lam1 >= 0.2 - 1e-6) & (lam1 <= 1.0 + 1e-6))
    else:
        np.testing.assert_array_equal(lam1, lam0)


@pytest.mark.parametrize("kind", ["sac", "none", "resrl"])
def test_temperature_step_reads_log_pi_of_the_updated_actor(env, dataset, kind):
    """Reference difference 9: the temperature loss -alpha (E log pi + target) uses log pi re-sampled after the actor
    step (reference ``SACAgent.update_actor``). A large actor step moves E log pi far; the loss reports the new
    value (within Monte-Carlo error), not the pre-step one."""
    from rdrl_jax.agents import SAC, SACConfig

    lo, hi = action_bounds(env)
    slices = replay.sample_slices(dataset, jax.random.key(1), 64, 3)
    if kind == "sac":
        agent = SAC.build(
            SACConfig(hidden=(16,), batch_size=64, actor_lr=0.5), env.observation_size, env.action_size, lo, hi
        )
        batch = slices
    else:
        agent = S.HybridSAC.build(
            S.HybridSACConfig(hidden=(16,), batch_size=64, mixer=kind, actor_lr=0.5),
            env.observation_size,
            env.action_size,
            lo,
            hi,
        )
        batch = S.HybridBatch(slices)
    state = agent.init(jax.random.key(0))
    new, aux = jax.jit(agent.actor_step)(state, batch, jax.random.key(2))
    reported = float(-aux["alpha_loss"] / jnp.exp(state.log_alpha) - agent.target_entropy)  # E log pi it used

    def mean_log_prob(params):
        keys = jax.random.split(jax.random.key(3), 32)
        return float(jnp.mean(jax.vmap(lambda k: agent.alpha_log_prob(params, state, batch, k))(keys)))

    before, after = mean_log_prob(state.actor_params), mean_log_prob(new.actor_params)
    assert abs(after - before) > 1.0, (before, after)
    assert abs(reported - after) < 0.2 * abs(after - before), (reported, before, after)


def test_aux_bc_pulls_the_actor_to_the_demos(env, dataset):
    """Aux-BC actor steps with bc_alpha = 0 (lambda = 0: the BC and entropy terms only) lower the BC error.

    (With a fresh critic, Q ~ 0 makes lambda = 2.5 / mean Q huge and of random sign: the RL term then
    dominates, which is the faithful form's known fragility, see ``hybrid.sac.bc_lambda``.)
    """
    lo, hi = action_bounds(env)
    # 64 wide: the reference's actor shape puts a plain Linear between the last normed layer and the heads, and
    # that product of two small-init layers fits a 16-wide net too slowly for 60 steps (0.97 of the BC loss).
    agent = S.HybridSAC.build(
        S.HybridSACConfig(hidden=(64, 64), batch_size=8, auxbc=True, bc_alpha=0.0, actor_lr=3e-3),
        env.observation_size,
        env.action_size,
        lo,
        hi,
    )
    state = agent.init(jax.random.key(0))
    batch = S.HybridBatch(
        replay.sample_slices(dataset, jax.random.key(1), 8, 3), replay.sample_slices(dataset, jax.random.key(2), 64, 3)
    )
    _, aux0 = agent.actor_objective(state.actor_params, state, batch, jax.random.key(3))
    step = jax.jit(agent.actor_step)
    for i in range(60):
        state, _ = step(state, batch, jax.random.key(i))
    _, aux1 = agent.actor_objective(state.actor_params, state, batch, jax.random.key(3))
    assert aux1["bc_loss"] < 0.85 * aux0["bc_loss"]


def test_rollouts_fill_the_offline_ring_only(env):
    tr = small_trainer(env)
    seed = tr.init_seed(jax.random.key(0), replay.init_buffer(500, 50, 6, 2))
    out = jax.jit(lambda s: offline_data.collect_rollouts(tr, s, num_steps=4 * 120, capacity=500))(seed)
    assert int(out.offline.count) == 8  # 2 whole episodes x 4 envs; the third is unfinished
    assert int(out.buffer.count) == 0  # not online steps
    np.testing.assert_array_equal(out.env_state.obs, seed.env_state.obs)


PREFILL_VS_SAC = dict(
    hidden=(64, 64),
    batch_size=64,
    num_envs=16,
    learning_starts=256,
    eval_every=512,
    eval_envs=12,
    eval_steps=50,
    buffer_capacity=20_000,
)


@pytest.mark.slow  # ~5 min on one CPU core: 1,536 steps of two variants, prefill at UTD 5 with 5 critics
def test_prefill_beats_sac_on_expert_demos(env, dataset):
    """With expert demos, demos-prefill-none-none has a higher success AUC than SAC in the same budget."""
    steps = 1_536  # success AUC at 1,536 steps: prefill 597, SAC 21 (the test used 2,048 before)
    keys = jax.random.split(jax.random.key(11), 2)
    rows = []
    for name in ("none-none-none-none", "demos-prefill-none-none"):
        _, _, curves = variants.run(name, env, keys, steps, dataset, **PREFILL_VS_SAC)
        for s in range(2):
            for k, step in enumerate(np.asarray(curves.env_step)):
                rows.append(
                    dict(
                        variant=name,
                        task="PointReach",
                        robot="-",
                        seed=s,
                        env_step=int(step),
                        eval_success=float(curves.success[s, k]),
                        eval_return=0.0,
                        diverged=False,
                    )
                )
    auc = metrics.mean_auc(metrics.auc_table(pd.DataFrame(rows))).set_index("variant")["auc"]
    print("success AUC", auc.to_dict())
    assert auc["demos-prefill-none-none"] > auc["none-none-none-none"]
