"""The grid: names -> configs -> runs. Variants sharing a program run together, stacked along the seed axis."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import variants as cli
from rdrl_jax import replay, variants
from rdrl_jax.variants.names import SAC

SEEDS = 2
STEPS = 256
TINY = dict(
    hidden=(16,),
    batch_size=16,
    num_envs=4,
    learning_starts=128,
    eval_every=128,
    eval_envs=2,
    eval_steps=10,
    buffer_capacity=2_000,
    resrl_burn_in=192,
    offline_capacity=1_000,
    rollout_steps=200,
    pretrain_steps=16,
    prior_steps=16,
    pretrain_eval_every=16,
)

# Every mixer, usage and data source, in four programs (two of them stacking two variants). The pretraining
# methods left out here (MCQ, CQL-H) are run by tests/test_pretrain.py and, in the grid, by the slow test below.
# One program runs in the default tier (one to two minutes on CI's CPU, mostly compiling): prefill, aux-BC, IBRL,
# BC and CalQL priors and both data sources; the other three with the slow tier (CHEQ's and residual RL's acting
# and updates stay in the default tier through tests/test_mixers.py, test_strategies.py and test_hybrid_td3.py).
REPRESENTATIVE = {
    "calql-cheq": ["none-none-calql-cheq"],
    "rollout-prefill-auxbc-ibrl": ["demos-prefill-auxbc-bc-ibrl", "rollout-prefill-auxbc-calql-ibrl"],
    "prefill-cql-rho": ["demos-prefill-none-none", "rollout-prefill-cql-rho-none"],
    "auxbc-resrl": ["demos-auxbc-none-resrl"],
}
SLOW_GROUPS = {"calql-cheq", "prefill-cql-rho", "auxbc-resrl"}


def expert_dataset(env, key, episodes=16, gamma=0.8):
    """Episodes of PointReach's perfect scripted expert, a = clip((goal - pos) / (dt v_max), -1, 1)."""
    state = jax.vmap(env.reset)(jax.random.split(key, episodes))

    def step(st, _):
        a = jnp.clip((st.info["goal"] - st.info["pos"]) / (env.dt * env.v_max), -1.0, 1.0)
        nxt = jax.vmap(env.step)(st, a)
        return nxt, (st.obs, a, nxt.reward)

    state, (obs, act, rew) = jax.lax.scan(step, state, None, length=env.episode_length)
    obs = jnp.concatenate([obs, state.obs[None]], 0).swapaxes(0, 1)
    buf = replay.init_buffer(episodes * env.episode_length, env.episode_length, env.observation_size, env.action_size)
    return replay.add_episodes(buf, obs, act.swapaxes(0, 1), rew.swapaxes(0, 1), gamma)


@pytest.fixture(scope="module")
def env():
    return envs.make("PointReach")


@pytest.fixture(scope="module")
def dataset(env):
    return expert_dataset(env, jax.random.key(7))


def run_grouped(names, env, dataset, **overrides):
    """Runs every variant for STEPS env steps; variants with one program share one vmapped run."""
    keys = jax.random.split(jax.random.key(0), SEEDS)
    all_configs = variants.harmonise([variants.make_config(name, **{**TINY, **overrides}) for name in names])
    groups = [[all_configs[i] for i in g] for g in variants.stack_groups(all_configs)]
    cache, results = {}, {}
    for configs in groups:
        trainer = variants.build(configs[0], env)
        states = [variants.prepare(c, env, keys, dataset, trainer=trainer, cache=cache)[1] for c in configs]
        seeds, _, curves = variants.train(
            trainer, jnp.concatenate([keys] * len(configs)), STEPS, initial=variants.concat_seeds(states)
        )
        for i, c in enumerate(configs):
            results[c.name] = (
                curves.success[i * SEEDS : (i + 1) * SEEDS],
                curves.diverged[i * SEEDS : (i + 1) * SEEDS],
                jax.tree.map(lambda x: x[i * SEEDS : (i + 1) * SEEDS], seeds),
            )
    return results, len(groups)


def check_ran(results, names):
    assert set(results) == set(names)
    for name, (success, diverged, seeds) in results.items():
        assert success.shape == (SEEDS, STEPS // 128 + 1), name
        assert np.all(np.isfinite(np.asarray(success))), name
        assert not bool(diverged.any()), name
        assert int(seeds.agent.steps[0]) > 0, name  # learning happened


def test_list_variants_and_cli(capsys):
    names = variants.list_variants()
    assert len(names) == 119 and names[0] == SAC and len(set(names)) == 119
    assert cli.main([]) == 0
    assert capsys.readouterr().out.split() == names
    assert cli.main(["demos-prefill-none-none"]) == 0
    assert cli.main(["demos-prefil-none-none"]) == 2
    err = capsys.readouterr().err
    assert "demos-prefill-none-none" in err and len(err.strip().splitlines()) == 1


def test_config_mapping():
    c = variants.make_config("demos-prefill-none-none")
    assert (c.agent.num_critics, c.train.utd, c.offline_batch, c.agent.batch_size) == (5, 5.0, 1024, 1024)
    assert c.offline_capacity == 10_000 and c.rollout_steps == 50_000
    sac = variants.make_config(SAC)
    assert (sac.agent.num_critics, sac.train.utd, sac.agent.mixer, sac.agent.auxbc) == (2, 1.0, "none", False)
    res = variants.make_config("none-none-none-resrl")
    # Bursts of 64 updates after env steps 5056, 5120, ..., 19968 (< 20,000): 234 bursts.
    assert res.agent.actor_burn_in_updates == 234 * 64
    assert variants.make_config("demos-auxbc-none-none", bc_lambda="abs").agent.bc_lambda == "abs"
    assert variants.program_key(variants.make_config("rollout-prefill-mcq-ibrl")) == variants.program_key(
        variants.make_config("demos-prefill-cql-h-ibrl")
    )
    with pytest.raises(ValueError, match="nearest valid"):
        variants.make_config("rollout-prefill-none-none")


def test_each_use_reads_its_dataset_and_prefill_pretrains_its_critic_count(env, dataset, monkeypatch):
    """Reference differences 2 and 3: each pretraining method reads its reference dataset (BC prior top 15 %, CQL all),
    capped at the newest ``max_transitions``; a 5-critic prefill variant pretrains 5 critics, so every online
    critic starts pretrained (before, 2 pretrained + 3 fresh ones whose min drove the target)."""
    from rdrl_jax import data
    from rdrl_jax import pretrain as pt

    traj = data.from_buffer(dataset)
    traj.rewards = [r * w for r, w in zip(traj.rewards, np.linspace(0.2, 1.0, traj.num_episodes))]  # spread returns
    sets = variants.demo_sets(traj, gamma=0.8, episode_length=env.episode_length, max_transitions=500)
    assert sets.filters == {
        "online": "all",
        "bc": "top15",
        "bc_gauss": "top10",
        "cql_h": "all",
        "cql_rho": "all",
        "calql": "all",
        "mcq": "all",
    }
    assert int(sets.buffer("cql_h").count) == 10  # 500 transitions: the file's last 10 of 16 episodes
    np.testing.assert_array_equal(sets.buffer("cql_h").obs, dataset.obs[6:16])
    for f, frac in (("top15", 0.85), ("top10", 0.9)):
        want, _ = data.select_dataset(traj, f, 500)
        top = int((traj.returns() >= frac * traj.returns().max()).sum())
        assert sets.info[f]["episodes"] == want.num_episodes == top

    calls = {}
    real = pt.pretrain

    def spy(method, env, ds, keys, steps, **kw):
        calls[method] = (ds, kw.get("num_critics"), real(method, env, ds, keys, steps, **kw))
        return calls[method][2]

    monkeypatch.setattr(pt, "pretrain", spy)
    config = variants.make_config("demos-prefill-cql-h-ibrl", **TINY)
    _, seeds = variants.prepare(config, env, jax.random.split(jax.random.key(0), SEEDS), sets, cache={})
    assert set(calls) == {"cql_h", "bc"}
    assert calls["cql_h"][0] is sets.buffer("cql_h") and calls["bc"][0] is sets.buffer("bc")
    assert calls["cql_h"][1] == 5 and calls["bc"][1] is None  # the online count; BC trains no critic
    for online, pre in zip(
        jax.tree.leaves(seeds.agent.critic_params),
        jax.tree.leaves(calls["cql_h"][2].selected.critic_params),
        strict=True,
    ):
        assert online.shape[:2] == (SEEDS, 5)
        np.testing.assert_array_equal(online, pre)  # all five critics are the pretrained ones
    for online, pre in zip(
        jax.tree.leaves(seeds.agent.prior_params), jax.tree.leaves(calls["bc"][2].selected.actor_params), strict=True
    ):
        np.testing.assert_array_equal(online, pre)
    assert int(seeds.offline.count[0]) == 10  # the demos ring: the unfiltered, capped set
    used = sets.used(variants.demo_uses(config))
    assert list(used) == ["online", "cql_h", "bc"] and used["bc"]["filter"] == "top15"
    assert variants.pretrain_critics("cql_h", variants.make_config("demos-auxbc-cql-h-none", **TINY)) == 2
    # an explicit filter overrides every use
    assert set(variants.demo_sets(traj, gamma=0.8, filter="top100").filters.values()) == {"top100"}


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_mcq_finetunes_the_bc_policy_with_the_mcq_critics(env, dataset, monkeypatch, algo):
    """Reference difference 4: the reference loads the policy and the value from two checkpoints
    (``ActorCriticAgent.load_pretrained(policy_path, value_path)``) and lists MCQ as a value type only
    (``Args.pretrained_offline_value_type``), and the paper pairs the MCQ critic with a BC policy; so an mcq
    variant's actor starts from BC (Gaussian BC for SAC, BC_DET for TD3) and its critics from MCQ.
    ``mcq_policy="mcq"`` keeps MCQ's own Q-maximising actor (the earlier behaviour). Pretraining is faked with
    freshly initialised offline states (distinct per method), which is all the loading needs."""
    from rdrl_jax import pretrain as pt
    from rdrl_jax.agents.offline import make_offline_agent

    made = {}

    def fake(method, env, ds, keys, steps, **kw):
        extra = {"num_critics": kw["num_critics"]} if "num_critics" in kw else {}
        agent = make_offline_agent(
            method, env.observation_size, env.action_size, -jnp.ones(2), jnp.ones(2), hidden=kw["hidden"], **extra
        )
        made[method] = jax.vmap(agent.init)(jax.random.split(jax.random.key(len(made) + 3), keys.shape[0]))
        return made[method]

    monkeypatch.setattr(pt, "pretrain", fake)
    keys = jax.random.split(jax.random.key(0), SEEDS)
    bc = {"sac": "bc_gauss", "td3": "bc"}[algo]
    for policy, actor_from in (("bc", bc), ("mcq", "mcq" if algo == "sac" else None)):
        made.clear()
        config = variants.make_config("none-none-mcq-none", algo=algo, mcq_policy=policy, **TINY)
        _, seeds = variants.prepare(config, env, keys, dataset, cache={})
        assert set(made) == {"mcq"} | ({actor_from} if actor_from else set())
        for online, pre in zip(
            jax.tree.leaves(seeds.agent.critic_params), jax.tree.leaves(made["mcq"].critic_params), strict=True
        ):
            np.testing.assert_array_equal(online, pre)
        if actor_from:
            for online, pre in zip(
                jax.tree.leaves(seeds.agent.actor_params), jax.tree.leaves(made[actor_from].actor_params), strict=True
            ):
                np.testing.assert_array_equal(online, pre)
        assert variants.demo_uses(config) == ["mcq"] + ([actor_from] if actor_from and actor_from != "mcq" else [])
    with pytest.raises(ValueError, match="mcq_policy"):
        variants.make_config("none-none-mcq-none", mcq_policy="cql")


def test_motion_planned_files_give_every_use_all_episodes(env, dataset):
    """A motion-planned file's returns measure episode length, not quality (all are successes cut at success):
    ranking them by return kept the 3 longest of 200 PickCube demos for Gaussian BC. Such files read all."""
    from rdrl_jax import data

    traj = data.from_buffer(dataset)
    traj.rewards = [r * w for r, w in zip(traj.rewards, np.linspace(0.2, 1.0, traj.num_episodes), strict=True)]
    assert data.return_measures_quality(traj)
    assert variants.demo_sets(traj, gamma=0.8, max_transitions=None).filters["bc_gauss"] == "top10"
    traj.env_info = {**traj.env_info, "generation": {"source": "motion_planning"}}
    assert not data.return_measures_quality(traj)
    sets = variants.demo_sets(traj, gamma=0.8, max_transitions=None)
    assert set(sets.filters.values()) == {"all"}
    assert sets.info["all"]["episodes"] == traj.num_episodes
    assert variants.demo_sets(traj, gamma=0.8, filter="top10", max_transitions=None).filters["bc"] == "top10"


def test_representative_variants_form_four_programs():
    """The grouping the runs below rely on: the six names make four programs, each group of the table one."""
    names = [n for g in REPRESENTATIVE.values() for n in g]
    configs = variants.harmonise([variants.make_config(n, **TINY) for n in names])
    got = sorted(sorted(configs[i].name for i in g) for g in variants.stack_groups(configs))
    assert got == sorted(sorted(g) for g in REPRESENTATIVE.values())


@pytest.mark.parametrize(
    "group", [pytest.param(g, marks=pytest.mark.slow) if g in SLOW_GROUPS else g for g in REPRESENTATIVE]
)
def test_representative_variants_run(env, dataset, group):
    names = REPRESENTATIVE[group]
    results, n_programs = run_grouped(names, env, dataset)
    assert n_programs == 1  # a group's variants share one program, stacked along the seed axis
    check_ran(results, names)
    if "none-none-calql-cheq" in results:
        cheq = results["none-none-calql-cheq"][2]
        assert cheq.buffer.obs.shape[-1] == env.observation_size + 1  # lambda stored with the state
        lam = np.asarray(cheq.extras)
        assert np.all((lam >= 0.2 - 1e-6) & (lam <= 1.0 + 1e-6))
    for name in (n for n in names if n.startswith("rollout-")):
        assert int(results[name][2].offline.count[0]) > 0, name  # the rollout ring was filled


@pytest.mark.slow
def test_every_variant_runs(env, dataset):
    names = variants.list_variants()
    results, n_programs = run_grouped(names, env, dataset)
    assert n_programs == 12  # 16 shape groups, the prefill pairs with/without aux-BC merged
    check_ran(results, names)


@pytest.mark.slow
def test_every_variant_runs_on_td3(env, dataset):
    """The same 119 names with ``algo="td3"`` (the reference's IBRL_TD3 / CHEQ_TD3 / RESRL_TD3 and TD3 + strategy
    A / B): the same 12 programs, every variant learns without diverging."""
    names = variants.list_variants()
    results, n_programs = run_grouped(names, env, dataset, algo="td3")
    assert n_programs == 12
    check_ran(results, names)
