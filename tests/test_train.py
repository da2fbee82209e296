"""The online loop: it learns, vmapped seeds equal separate runs, NaN seeds are isolated, no retracing."""

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import envs
from rdrl_jax.agents import SAC, TD3, SACConfig, TD3Config
from rdrl_jax.driver import train
from rdrl_jax.loop import TrainConfig, Trainer, action_bounds, make_programs

TINY = TrainConfig(
    num_envs=8,
    steps_per_iteration=32,
    learning_starts=96,
    eval_every=160,
    eval_envs=4,
    eval_steps=20,
    buffer_capacity=2_000,
)


def make_trainer(algo="sac", cfg=TINY, hidden=(16, 16), batch=32, env_options=None, lr=3e-4):
    env = envs.make("PointReach", **(env_options or {}))
    low, high = action_bounds(env)
    if algo == "sac":
        conf = SACConfig(hidden=hidden, batch_size=batch, horizon=3, actor_lr=lr, critic_lr=lr, alpha_lr=lr)
    else:
        conf = TD3Config(hidden=hidden, batch_size=batch, horizon=3, actor_lr=lr, critic_lr=lr)
    agent = (SAC if algo == "sac" else TD3).build(conf, env.observation_size, env.action_size, low, high)
    return Trainer(env, agent, cfg)


# The learning checks: a stated success rate within a CPU budget (~2 minutes each on 2 cores).
LEARN = TrainConfig(
    num_envs=16,
    steps_per_iteration=64,
    utd=1.0,
    learning_starts=500,
    eval_every=1_000,
    eval_envs=12,
    eval_steps=100,
    buffer_capacity=20_000,
)
LEARN_STEPS = 5_000  # SAC at batch 64: success 0.92 at 4,000 steps and 0.96 at 5,000 (mean of 2 seeds)
LEARN_THRESHOLD = 0.6  # mean over 2 seeds of the best of the last two evaluations


# The learning checks run with the slow tier (about two minutes each on CI's two cores); the default tier checks
# the losses' behaviour (tests/test_losses_*.py) and the loop's mechanics below.
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_learns_point_reach(algo):
    trainer = make_trainer(
        algo, LEARN, hidden=(64, 64), batch=64, env_options={"success_radius": 0.1}, lr=1e-3
    )  # a faster learning rate than the paper's: the toy task must learn in ~2 min
    t0 = time.time()
    _, _, curves = train(trainer, jax.random.split(jax.random.key(0), 2), LEARN_STEPS)
    wall = time.time() - t0
    succ = np.asarray(curves.success)
    print(f"{algo}: success curve {succ.mean(0).round(2)} in {wall:.0f} s")
    assert succ[:, 0].mean() < 0.3  # it starts unable to solve the task...
    assert succ[:, -2:].max(axis=1).mean() >= LEARN_THRESHOLD  # ...and learns it
    assert not bool(curves.diverged.any())


@pytest.mark.slow  # about 3 minutes on 2 CPU cores (bfloat16 matmuls are emulated on the CPU: 2-3x float32)
def test_bfloat16_hidden_layers_learn_point_reach_as_float32_does():
    """The condition for the mixed-precision mode: its curves within seed noise of float32's. Measured with 4
    seeds (key 0): success AUC per seed 0.292 0.300 0.308 0.358 (float32) and 0.292 0.300 0.342 0.358 (bfloat16)."""
    aucs = {}
    for dtype in ("float32", "bfloat16"):
        env = envs.make("PointReach", success_radius=0.1)
        low, high = action_bounds(env)
        conf = SACConfig(
            hidden=(64, 64), batch_size=64, horizon=3, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, compute_dtype=dtype
        )
        trainer = Trainer(env, SAC.build(conf, env.observation_size, env.action_size, low, high), LEARN)
        _, _, curves = train(trainer, jax.random.split(jax.random.key(1), 3), LEARN_STEPS)
        succ = np.asarray(curves.success)
        assert succ[:, -2:].max(axis=1).mean() >= LEARN_THRESHOLD, (dtype, succ.round(2))
        aucs[dtype] = np.trapezoid(succ, axis=1) / (succ.shape[1] - 1)  # mean success over the run, per seed
    a, b = aucs["float32"], aucs["bfloat16"]
    noise = 2 * np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)  # two standard errors of the difference
    print(f"success AUC float32 {a.round(3)}, bfloat16 {b.round(3)}, 2 SE {noise:.3f}")
    assert abs(a.mean() - b.mean()) <= max(noise, 0.05)


# One trainer and one set of its programs for the tests below: on CI's CPU a chunk program takes 20-40 s to compile,
# so they share it, calling it with 3 seeds or 1 seed and CHUNK iterations (pyproject's --dist loadscope keeps a
# module's tests on one xdist worker, so the module fixture is built once).
CHUNK = 5


@pytest.fixture(scope="module")
def default_programs():
    trainer = make_trainer()
    return (trainer, *make_programs(trainer))


def test_vmapped_seeds_equal_separate_runs(default_programs):
    trainer, init, chunk, evaluate = default_programs
    keys = jax.random.split(jax.random.key(7), 3)

    eval_keys = [jax.random.split(jax.random.key(100 + i), 3) for i in range(3)]

    def run(lanes):  # 3 chunks of 5 iterations x 32 env steps, learning from env step 96; evaluated after each chunk
        seeds, clock, returns = init(keys[lanes]), trainer.init_clock(), []
        for i in range(3):
            seeds, clock, _ = chunk(seeds, clock, CHUNK)
            returns.append(evaluate(seeds, eval_keys[i][lanes])[1])
        return seeds, np.stack(returns, 1)

    together, ret = run(slice(0, 3))
    assert int(together.agent.steps[0]) > 0  # updates happened
    for i in range(3):
        alone, ret_alone = run(slice(i, i + 1))
        np.testing.assert_allclose(ret_alone[0], ret[i], rtol=1e-4, atol=1e-4)
        for x, y in zip(
            jax.tree.leaves(alone.agent.critic_params), jax.tree.leaves(together.agent.critic_params), strict=True
        ):
            np.testing.assert_allclose(x[0], y[i], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(alone.buffer.action[0], together.buffer.action[i], atol=1e-5)  # rounding


def test_same_seed_same_result(default_programs):
    trainer, init, chunk, _ = default_programs
    keys = jax.random.split(jax.random.key(1), 3)

    def run():
        seeds, clock = init(keys), trainer.init_clock()
        for _ in range(2):
            seeds, clock, _ = chunk(seeds, clock, CHUNK)
        return seeds

    a, b = run(), run()
    assert int(a.agent.steps[0]) > 0
    for x, y in zip(jax.tree.leaves(a.agent), jax.tree.leaves(b.agent), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.buffer.obs, b.buffer.obs)


def test_nan_seed_is_marked_diverged_and_frozen_others_go_on(default_programs):
    trainer, init, chunk, _ = default_programs
    keys = jax.random.split(jax.random.key(3), 3)
    clean = init(keys)
    poisoned = clean.replace(
        agent=clean.agent.replace(critic_params=jax.tree.map(lambda x: x.at[1].set(jnp.nan), clean.agent.critic_params))
    )
    clock = trainer.init_clock()
    clock = chunk(clean, clock, CHUNK)[1]  # past learning_starts
    out_clean, _, _ = chunk(clean, clock, CHUNK)
    out_bad, _, metrics = chunk(poisoned, clock, CHUNK)
    assert out_bad.diverged.tolist() == [False, True, False]
    assert not bool(out_clean.diverged.any())
    for before, after in zip(jax.tree.leaves(poisoned.agent), jax.tree.leaves(out_bad.agent), strict=True):
        np.testing.assert_array_equal(before[1], after[1])  # the diverged seed stops changing
    for x, y in zip(jax.tree.leaves(out_clean.agent), jax.tree.leaves(out_bad.agent), strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[2], y[2])
    assert np.isnan(np.asarray(metrics["critic_loss"][1])) and np.isfinite(np.asarray(metrics["critic_loss"][0]))


def test_chunk_compiles_once(default_programs):
    trainer, init, chunk, evaluate = default_programs
    seeds = init(jax.random.split(jax.random.key(0), 3))
    clock = trainer.init_clock()
    sizes = []
    for _ in range(4):
        seeds, clock, _ = chunk(seeds, clock, CHUNK)
        evaluate(seeds, jax.random.split(jax.random.key(1), 3))
        sizes.append((chunk._cache_size(), evaluate._cache_size()))
    assert sizes[1:] == sizes[:1] * 3  # no call after the first compiled anything
    assert int(clock.env_step) == 4 * CHUNK * TINY.steps_per_iteration


def test_episodes_reach_the_buffer_with_the_final_observation(default_programs):
    trainer, init, chunk, _ = default_programs
    seeds, clock = init(jax.random.split(jax.random.key(0), 1)), trainer.init_clock()
    for _ in range(3):
        seeds, clock, _ = chunk(seeds, clock, CHUNK)
    buf = jax.tree.map(lambda x: x[0], seeds.buffer)
    # 15 iterations x 4 steps = 60 steps: one finished episode of 50 for each of the 8 envs
    assert int(buf.count) == 8
    ep = np.asarray(buf.obs[0])
    np.testing.assert_allclose(ep[1:, :2] - ep[:-1, :2], 0.1 * np.clip(np.asarray(buf.action[0]), -1, 1), atol=1e-5)
    np.testing.assert_allclose(ep[:, 2:4], ep[:1, 2:4].repeat(51, 0))  # one goal: a single episode per row


def test_bad_config():
    with pytest.raises(ValueError, match="multiple of num_envs"):
        TrainConfig(num_envs=12, steps_per_iteration=64)


# --- warm-up (reference difference 1) --------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ConstantSAC(SAC):
    """SAC whose exploration policy is the constant 0.25: any other stored action came from somewhere else."""

    def explore_policy(self, actor_params, obs, key):
        return jnp.full((self.action_size,), 0.25)


def first_actions(warmup: str):
    """The actions stored during the first 4 env steps (all before ``learning_starts``), [E, 4, A]."""
    env = envs.make("PointReach")
    low, high = action_bounds(env)
    agent = ConstantSAC.build(SACConfig(hidden=(8,), batch_size=8), env.observation_size, env.action_size, low, high)
    trainer = Trainer(env, agent, dataclasses.replace(TINY, warmup=warmup))
    init, chunk, _ = make_programs(trainer)
    seeds, clock, _ = chunk(init(jax.random.split(jax.random.key(0), 2)), trainer.init_clock(), 1)
    assert int(clock.env_step) < TINY.learning_starts  # still warming up: no update yet
    assert int(seeds.agent.steps[0]) == 0
    return np.asarray(seeds.staging.action[:, :, : TINY.steps_per_env])


def test_policy_warmup_acts_with_the_policy_from_step_0():
    """The reference's default (``finetune_offline_policy=True``): the agent's own policy acts before
    ``learning_starts``; only the updates wait."""
    assert TINY.warmup == "policy" and TrainConfig().warmup == "policy"
    np.testing.assert_array_equal(first_actions("policy"), 0.25)


def test_uniform_warmup_is_kept_as_an_option():
    a = first_actions("uniform")
    assert not np.any(a == 0.25)
    assert np.all((a >= -1.0) & (a <= 1.0)) and a.std() > 0.4  # U[-1, 1] has std 0.58


@pytest.mark.parametrize("jit", [False, True])
def test_policy_acts_rule_under_jit_and_vmap(jit):
    from rdrl_jax.loop import policy_acts

    for warmup, want in (("policy", [True, True]), ("uniform", [False, True])):
        fn = jax.vmap(lambda learning, w=warmup: policy_acts(w, learning))
        fn = jax.jit(fn) if jit else fn
        assert np.asarray(fn(jnp.array([False, True]))).tolist() == want
    with pytest.raises(ValueError, match="valid: policy, uniform"):
        TrainConfig(warmup="random")


# --- train metrics only once updates happen (reference difference 11) -------------------------------


def test_no_train_metrics_before_the_first_update(tmp_path):
    """Before ``learning_starts`` a chunk's metrics are ``skip_learning``'s NaN placeholders: the driver reports
    None (and 0 updates), so the logger writes no train scalar, and never a NaN one."""
    from experiments.run_log import RunLogger
    from rdrl_jax import driver

    cfg = dataclasses.replace(TINY, learning_starts=200)  # chunks of 5 iterations x 32 steps end at 160, 320
    trainer = make_trainer(cfg=cfg)
    records = []
    driver.run(trainer, jax.random.split(jax.random.key(0), 2), 320, on_eval=records.append)
    assert [r.env_step for r in records] == [0, 160, 320]
    assert records[1].metrics is None and records[1].updates_in_chunk == 0
    # the second chunk's iterations end at 192 (< 200: no burst), 224, 256, 288 and 320
    assert records[2].updates_in_chunk == 4 * cfg.updates_per_iteration
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(records[2].metrics))
    assert driver.updates_in_chunk(160, 5, 32, 200, 32) == 0
    assert driver.updates_in_chunk(200, 5, 32, 200, 32) == 32  # an iteration ending exactly at learning_starts
    assert driver.updates_in_chunk(10_000, 5, 32, 200, 32) == 5 * 32

    class Board:
        def __init__(self):
            self.scalars = []

        def add_scalar(self, tag, value, step):
            self.scalars.append((tag, value, step))

        def flush(self):
            pass

        def close(self):
            pass

    with RunLogger(tmp_path, "t", 320, 2, tensorboard=False) as logger:
        logger.tb = board = Board()
        for r in records:
            logger(r)
    train = [(tag, step) for tag, _, step in board.scalars if tag.startswith("train/")]
    assert train and {step for _, step in train} == {320}
    assert all(np.isfinite(v) for tag, v, _ in board.scalars if not tag.startswith("eval"))


# --- both success rates (reference difference 7) -----------------------------------------------------


@struct.dataclass
class BlinkState:
    obs: jax.Array
    reward: jax.Array
    info: dict
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class Blink:
    """Succeeds at step 3 only (``stay=False``) or from step 3 on (``stay=True``), whatever the actions."""

    stay: bool
    observation_size: int = 1
    action_size: int = 1

    def reset(self, rng):
        del rng
        return BlinkState(jnp.zeros(1), jnp.zeros(()), {"success": jnp.zeros((), bool)}, jnp.zeros((), jnp.int32))

    def step(self, state, action):
        t = state.t + 1
        success = (t >= 3) if self.stay else (t == 3)
        return BlinkState(state.obs, jnp.ones(()), {"success": success}, t)


@dataclasses.dataclass(frozen=True)
class ZeroAgent:
    def eval_policy(self, actor_params, obs, key):
        return jnp.zeros((1,))


@struct.dataclass
class FakeAgentState:
    actor_params: jax.Array


@struct.dataclass
class FakeSeed:
    agent: FakeAgentState


@pytest.mark.parametrize("stay,at_end", [(False, 0.0), (True, 1.0)])
def test_evaluation_records_success_once_and_at_end(stay, at_end):
    """The reference logs success_once (at any step) and success_at_end; the curves (and AUC) keep the latter."""
    cfg = TrainConfig(num_envs=4, steps_per_iteration=4, eval_envs=4, eval_steps=10)
    trainer = Trainer(Blink(stay), ZeroAgent(), cfg)
    seeds = FakeSeed(FakeAgentState(jnp.zeros((3,))))  # 3 seeds
    end, ret, once = jax.jit(jax.vmap(trainer.evaluate))(seeds, jax.random.split(jax.random.key(0), 3))
    np.testing.assert_array_equal(end, at_end)
    np.testing.assert_array_equal(once, 1.0)
    np.testing.assert_array_equal(ret, 10.0)


def test_run_once_programs_compile_at_llvm_level_0_on_the_cpu(default_programs):
    """Initialisation compiles with ``RUN_ONCE_CPU_OPTIONS`` on the CPU, on top of the env's own options."""
    from rdrl_jax.loop import RUN_ONCE_CPU_OPTIONS, compiler_options

    if jax.default_backend() != "cpu":
        pytest.skip("the options are for the CPU backend only")
    plain = envs.make("PointReach")
    assert compiler_options(plain) is None
    assert compiler_options(plain, run_once=True) == RUN_ONCE_CPU_OPTIONS
    mjx_like = envs.make("PointReach")
    mjx_like.xla_cpu_options = {"xla_disable_hlo_passes": "fusion"}
    assert compiler_options(mjx_like, run_once=True) == {"xla_disable_hlo_passes": "fusion", **RUN_ONCE_CPU_OPTIONS}
    # and the trainer's init program (built with them) gives the state of an init compiled at XLA's default level,
    # up to rounding (LLVM's -O2 contracts some multiply-adds that -O0 leaves apart: a few values differ in the last
    # bits). This checks the values only: which options a compiled program used is not visible from jax.
    trainer, init, _, _ = default_programs
    keys = jax.random.split(jax.random.key(4), 3)
    fresh = init(keys)
    default = jax.jit(jax.vmap(trainer.init_seed))(keys)

    def data(x):
        return np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)

    for x, y in zip(jax.tree.leaves(fresh), jax.tree.leaves(default), strict=True):
        np.testing.assert_allclose(data(x), data(y), rtol=1e-5, atol=1e-7)
