"""The TD3 versions of strategies A and C (rdrl_jax.hybrid.td3): updates under jit + vmap, each mixer's rule, and
the variant plumbing (``--algo td3`` with any variant name). Tiny networks and batches: each test takes seconds."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rdrl_jax import mixers, replay, variants
from rdrl_jax.hybrid import sac as S
from rdrl_jax.hybrid.td3 import HybridTD3, HybridTD3Config
from rdrl_jax.loop import TrainConfig, action_bounds
from rdrl_jax.losses.common import ensemble_min, flatten_positions
from rdrl_jax.types import HybridBatch
from tests.test_variants import expert_dataset

B, H = 8, 3


@pytest.fixture(scope="module")
def env():
    return envs.make("PointReach")


@pytest.fixture(scope="module")
def dataset(env):
    return expert_dataset(env, jax.random.key(5), episodes=6)


def make_agent(env, **kw) -> HybridTD3:
    lo, hi = action_bounds(env)
    cfg = HybridTD3Config(**{"hidden": (16,), "batch_size": B, **kw})
    return HybridTD3.build(cfg, env.observation_size, env.action_size, lo, hi)


def pad(slices, agent):
    """CHEQ's critics and actor read [s, lambda]: the offline lambda (0) appended, as HybridTrainer does."""
    return slices._replace(obs=mixers.augment(slices.obs, 0.0)) if agent.learning.obs_extra else slices


def hybrid_batch(agent, dataset, key, prefill=False):
    k_on, k_off = jax.random.split(key)
    on = pad(replay.sample_slices(dataset, k_on, B, H), agent)
    off = pad(replay.sample_slices(dataset, k_off, 4, H), agent)
    rl = replay.concat_slices(on, off) if prefill else on
    return HybridBatch(rl, off if agent.config.auxbc else None)


@pytest.mark.parametrize(
    "mixer,prefill,auxbc", [("none", True, True), ("ibrl", False, True), ("cheq", True, False), ("resrl", False, True)]
)
def test_updates_under_jit_and_vmap_are_finite(env, dataset, mixer, prefill, auxbc):
    """Three updates of 2 seeds in one vmapped program: finite metrics and parameters, the actor moved."""
    agent = make_agent(env, mixer=mixer, auxbc=auxbc, num_critics=3 if mixer == "cheq" else 2)
    keys = jax.random.split(jax.random.key(0), 2)
    states = jax.vmap(agent.init)(keys)
    if mixer != "none":  # a non-trivial prior, as variants.prepare loads one
        states = states.replace(
            prior_params=jax.vmap(lambda k: agent.prior_net.init(k, jnp.zeros((1, agent.obs_size))))(
                jax.random.split(jax.random.key(9), 2)
            )
        )
    batches = jax.vmap(lambda k: hybrid_batch(agent, dataset, k, prefill))(keys)
    update = jax.jit(jax.vmap(agent.update))
    first = states
    for i in range(2):  # update 2 is the first delayed actor step
        states, aux = update(states, batches, jax.random.split(jax.random.key(i), 2))
        assert all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree.leaves(aux)), aux
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(states))
    assert int(states.steps[0]) == 2 and set(states.hparams) == set(HybridTD3.TRACED)
    moved = [
        not np.allclose(a, b) for a, b in zip(jax.tree.leaves(states.actor_params), jax.tree.leaves(first.actor_params))
    ]
    assert any(moved)
    if auxbc:
        assert "bc_loss" in aux and "bc_lambda" in aux


def test_ibrl_td3_acts_with_the_higher_valued_action(env):
    """IBRL_TD3 (reference ``TD3BaseIBRLAgent.sample_action``): a_il where min Q(s, a_il) > min Q(s, a_rl + noise),
    else the noisy RL action; with 2 critics the random pair is both of them, so the rule is exact here."""
    agent = make_agent(env, mixer="ibrl")
    st = agent.init(jax.random.key(0))
    st = st.replace(prior_params=agent.prior_net.init(jax.random.key(4), jnp.zeros((1, agent.obs_size))))
    obs = jax.random.uniform(jax.random.key(1), (256, agent.obs_size), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.key(2), 256)
    mixer = agent.make_mixer()
    params = mixers.MixParams(st.actor_params, st.critic_params, st.prior_params, True)

    @jax.jit
    def both(obs, keys):
        out, _ = jax.vmap(mixer.act, (None, 0, 0, None))(params, obs, keys, ())
        a_rl = jax.vmap(lambda o, k: agent.explore_policy(st.actor_params, o, jax.random.split(k, 3)[0]))(obs, keys)
        a_il = agent.prior_action(st.prior_params, obs)
        q_rl = ensemble_min(agent.q_values(st.critic_params, obs, a_rl))
        q_il = ensemble_min(agent.q_values(st.critic_params, obs, a_il))
        a_det = jax.vmap(lambda o: agent.eval_policy(st.actor_params, o, None))(obs)
        return out.executed, jnp.where((q_il > q_rl)[:, None], a_il, a_rl), q_il > q_rl, jnp.abs(a_rl - a_det).max()

    executed, want, picked_il, noise = both(obs, keys)
    np.testing.assert_allclose(executed, want, atol=1e-6)
    picked_il = np.asarray(picked_il)
    assert 0 < picked_il.sum() < len(picked_il)  # both branches occur
    assert float(noise) > 0  # the RL proposal is the noisy one


def test_ibrl_td3_target_is_never_below_td3s(env, dataset):
    """IBRL's bootstrap max(min Qbar(s', a_il'), min Qbar(s', a_rl')) >= TD3's min Qbar(s', a_rl'): same state,
    same key (so the same smoothed a_rl'), the target of the ibrl agent is at least that of the plain one."""
    ibrl = make_agent(env, mixer="ibrl")
    plain = make_agent(env, mixer="none")
    st = ibrl.init(jax.random.key(0))
    st = st.replace(prior_params=ibrl.prior_net.init(jax.random.key(4), jnp.zeros((1, ibrl.obs_size))))
    batch = hybrid_batch(ibrl, dataset, jax.random.key(1))

    @jax.jit
    def targets(key):
        return (
            ibrl.critic_objective(st.critic_params, st, batch, key)[1]["target_mean"],
            plain.critic_objective(st.critic_params, st, batch, key)[1]["target_mean"],
        )

    t_ibrl, t_plain = jax.vmap(targets)(jax.random.split(jax.random.key(10), 4))
    assert bool(jnp.all(t_ibrl >= t_plain - 1e-6)) and bool(jnp.any(t_ibrl > t_plain + 1e-7))


def test_resrl_td3_starts_at_the_priors_action(env):
    """RESRL_TD3: the output layer starts at zero (reference ``TD3BaseResidualRLAgent``), so the deterministic policy
    is the prior's action exactly and exploration adds only clipped Gaussian noise in residual units."""
    lo, hi = action_bounds(env)
    agent = make_agent(env, mixer="resrl")
    tc = TrainConfig(num_envs=4, learning_starts=64, eval_every=64, eval_envs=2, eval_steps=5, buffer_capacity=500)
    tr = S.HybridTrainer(env, agent, tc)
    seed = tr.init_seed(jax.random.key(0))
    seed = seed.replace(
        agent=seed.agent.replace(prior_params=agent.prior_net.init(jax.random.key(3), jnp.zeros((1, agent.obs_size))))
    )
    obs = seed.env_state.obs
    a_il = agent.prior_action(seed.agent.prior_params, obs)
    assert float(jnp.abs(a_il).max()) > 1e-3  # a non-trivial prior
    ev = jax.vmap(tr.eval_action, (None, 0, 0))(seed, obs, jax.random.split(jax.random.key(1), 4))
    np.testing.assert_allclose(ev, a_il, atol=1e-6)
    np.testing.assert_allclose(
        agent.policy_action(seed.agent.actor_params, seed.agent.prior_params, obs), a_il, atol=1e-6
    )
    executed, stored, _, _ = jax.jit(tr.act)(seed, obs, jax.random.key(2), True)
    np.testing.assert_array_equal(executed, stored)
    noise = np.asarray(executed - a_il) / np.asarray(0.5 * (hi - lo))  # residual units
    assert 0 < np.abs(noise).mean() < 0.2  # |N(0, 0.1^2)|: mean 0.08


def test_cheq_td3_stores_lambda_and_the_rl_action(env):
    """CHEQ_TD3 (reference ``TD3BaseCHEQAgent``): executes lambda a_rl + (1 - lambda) a_il, stores ([s, lambda],
    a_rl), and lambda moves within [lam_low, lam_high] from the first step (policy warm-up)."""
    agent = make_agent(env, mixer="cheq", num_critics=3)
    tc = TrainConfig(num_envs=4, learning_starts=64, eval_every=64, eval_envs=2, eval_steps=5, buffer_capacity=500)
    tr = S.HybridTrainer(env, agent, tc)
    seed = tr.init_seed(jax.random.key(0))
    obs = seed.env_state.obs
    executed, stored, stored_obs, new = jax.jit(tr.act)(seed, obs, jax.random.key(1), True)
    lam = seed.extras[:, None]
    a_il = agent.prior_action(seed.agent.prior_params, obs)
    np.testing.assert_allclose(executed, lam * stored + (1 - lam) * a_il, atol=1e-6)
    np.testing.assert_array_equal(stored_obs[:, -1], seed.extras)
    assert stored_obs.shape[-1] == env.observation_size + 1
    lam1 = np.asarray(new.extras)
    assert np.all((lam1 >= 0.2 - 1e-6) & (lam1 <= 1.0 + 1e-6)) and np.all(lam1 != np.asarray(seed.extras))


def test_aux_bc_weight_zero_is_td3s_actor_loss(env, dataset):
    """bc_weight 0 gives TD3's loss exactly (so prefill variants with and without aux-BC share a program)."""
    agent = make_agent(env, auxbc=True, bc_weight=0.0)
    plain = make_agent(env)
    st = agent.init(jax.random.key(0))
    batch = hybrid_batch(agent, dataset, jax.random.key(1))
    loss, _ = agent.actor_objective(st.actor_params, st, batch, None)
    ref, _ = plain.actor_objective(st.actor_params, st, batch._replace(offline=None), None)
    np.testing.assert_array_equal(loss, ref)
    obs = flatten_positions(batch.rl)
    q = agent.q_values(st.critic_params, obs, agent.policy_action(st.actor_params, None, obs))
    np.testing.assert_allclose(ref, -q.min(0).mean(), rtol=1e-6)  # min over critics (reference)


def test_td3_variant_configs(env):
    """``algo="td3"``: a HybridTD3 of the same variant settings, its own program, no temperature; what each pretraining
    token loads (TD3's actor takes only the deterministic BC actor)."""
    c = variants.make_config("demos-prefill-auxbc-none-resrl", algo="td3", alpha_lr=1e-3)
    assert isinstance(c.agent, HybridTD3Config) and c.algo == "td3"
    assert (c.agent.num_critics, c.train.utd, c.agent.mixer, c.agent.auxbc) == (5, 5.0, "resrl", True)
    assert (
        c.agent.actor_burn_in_updates
        == variants.make_config("demos-prefill-auxbc-none-resrl").agent.actor_burn_in_updates
    )
    assert set(variants.traced_hparams(c)) == set(HybridTD3.TRACED) and "alpha_lr" not in HybridTD3.TRACED
    assert variants.program_key(c) != variants.program_key(variants.make_config("demos-prefill-auxbc-none-resrl"))
    assert isinstance(variants.build(c, env).agent, HybridTD3)
    plan = {
        n: variants.pretrain_plan(variants.make_config(n, algo="td3"))
        for n in ("none-none-bc-none", "none-none-cql-h-none", "none-none-mcq-ibrl", "none-none-mcq-resrl")
    }
    assert plan == {
        "none-none-bc-none": (None, "bc"),
        "none-none-cql-h-none": ("cql_h", None),
        "none-none-mcq-ibrl": ("mcq", "bc"),
        "none-none-mcq-resrl": ("mcq", None),
    }
    assert variants.demo_uses(variants.make_config("demos-auxbc-mcq-ibrl", algo="td3")) == ["online", "mcq", "bc"]
    with pytest.raises(ValueError, match="algorithm"):
        variants.make_config("none-none-none-none", algo="ppo")
    with pytest.raises(ValueError, match="not a traced"):
        variants.with_hparams(c, alpha_lr=1e-3)


def test_td3_variants_stack_like_sacs(env):
    """Prefill variants with and without aux-BC share one TD3 program (bc_weight 1 and 0), as for SAC."""
    names = ["demos-prefill-none-ibrl", "demos-prefill-auxbc-none-ibrl", "rollout-prefill-cql-h-ibrl"]
    configs = [variants.make_config(n, algo="td3") for n in names]
    assert variants.stack_groups(configs) == [[0, 1, 2]]
    merged = variants.harmonise(configs)
    assert merged[0].agent.auxbc and merged[0].agent.bc_weight == 0.0
    assert dataclasses.replace(merged[0].agent, bc_weight=1.0) == merged[1].agent


def test_cli_maps_algo_and_mcq_policy_onto_the_variant_config():
    """``rdrl train --algo td3 --variant NAME --mcq-policy mcq``: the variant on HybridTD3, MCQ's own actor."""
    from experiments import cli
    from experiments import train as train_cli

    args = cli.build_parser().parse_args(
        ["train", "--task", "PointReach", "--algo", "td3", "--variant", "none-none-mcq-ibrl", "--mcq-policy", "mcq"]
    )
    config = train_cli.run_config(args).variant_config(args.variant)
    assert isinstance(config.agent, HybridTD3Config) and config.mcq_policy == "mcq"
    default = cli.build_parser().parse_args(["train", "--task", "PointReach", "--variant", "none-none-mcq-ibrl"])
    config = train_cli.run_config(default).variant_config(default.variant)
    assert config.algo == "sac" and config.mcq_policy == "bc"
    assert train_cli.hparam_points(args) == [{}]
