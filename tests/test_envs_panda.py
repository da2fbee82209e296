"""Panda MJX ports vs ManiSkill 3.0.1 fixtures (envs/validation/fixtures), plus the env API contract.

Compile time dominates on CPU, so every test shares one ``parity.Runner`` per task (one jitted
``vmap(step)`` over a fixed batch of 12 envs) through the module-scoped fixtures of tests/conftest.py.
"""

from __future__ import annotations

import numpy as np
import pytest

jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import envs  # noqa: E402
from envs.validation import parity  # noqa: E402

TASKS = ("PickCube", "PushCube", "StackCube")
# The README's test command (CI) checks the identical-state gate on PickCube; PushCube and StackCube, each needing its
# own MJX compile on CPU, run with the slow tier (``pytest -m slow``) and in ``python -m envs.validation``.
GATE_TASKS = ["PickCube"] + [pytest.param(t, marks=pytest.mark.slow) for t in TASKS[1:]]
OBS = {"PickCube": 42, "PushCube": 35, "StackCube": 48}
ROBOT = "panda"  # the runners / pick fixtures (tests/conftest.py); FK: tests/test_envs_fk.py


@pytest.mark.parametrize("task", GATE_TASKS)
def test_identical_state_obs_reward_success(runners, task, record_property):
    e = runners(task).identical_state_errors()
    record_property("identical_state", e)
    assert e["states"] > 100
    assert e["obs"] < 1e-4
    assert e["reward_dense"] < 1e-4
    assert e["success_mismatch"] == 0


@pytest.mark.slow  # the longest fixture rollouts of the file; PickCube's identical-state and replay gates stay in CI
def test_free_space_joint_sweeps_track_maniskill(pick, record_property):
    # measured 0.18 % (0.19 mrad) with the emulated 15-iteration TGS drive solve; 4.7 % (joint 1) with the
    # exact implicit solve (robot spec drive_solver_iterations=None)
    r = pick.joint_tracking("sweep")
    record_property("sweep", r)
    assert r["max_rel"] < 0.02


# In the slow tier for every task: the default tier replays the committed motion-planned PickCube-Panda file with
# the same 80 % gate (tests/test_motion_planning_demos.py), and this fixture replay compiles its own step program.
@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_motion_planned_demos_replay(runners, task, record_property):
    r = runners(task).demo_replay()
    record_property("demo_replay", r)
    print(task, r)
    assert r["demos"] >= 10
    assert r["success_any"] >= 0.8


def test_api_jit_vmap_shapes(pick):
    env = pick.env
    assert env.action_size == 8 and env.observation_size == 42
    s = pick.reset(jax.random.split(jax.random.PRNGKey(0), parity.BATCH))
    assert s.obs.shape == (parity.BATCH, 42)
    a = jax.random.uniform(jax.random.PRNGKey(1), (parity.BATCH, 8), minval=-1, maxval=1)
    s2 = pick.step(s, a)
    assert s2.obs.shape == (parity.BATCH, 42) and s2.reward.shape == (parity.BATCH,)
    assert np.all(np.isfinite(np.asarray(s2.obs)))
    assert np.all(np.asarray(s2.done) == 0)
    np.testing.assert_array_equal(np.asarray(s2.info["steps"]), 1)
    for k in ("success", "is_grasped", "truncation", "nonfinite"):
        assert s2.info[k].shape == (parity.BATCH,)
    # reset distribution: rest qpos + N(0, 0.02) on the arm, fingers at 0.04; cube on the table
    q = np.asarray(s.obs[:, :9])
    np.testing.assert_allclose(q[:, 7:], 0.04)
    assert np.abs(q[:, :7] - np.asarray(env.robot.rest_qpos[:7])).max() < 0.1
    cube = np.asarray(s.obs[:, 29:36])
    np.testing.assert_allclose(cube[:, 2], 0.02)
    assert np.abs(cube[:, :2]).max() <= 0.1
    goal = np.asarray(s.obs[:, 26:29])
    assert goal[:, 2].min() >= 0.02 and goal[:, 2].max() <= 0.32


def test_cpu_programs_turn_fusion_off():
    """XLA:CPU's fusion pass makes the vmapped MJX step ~100x slower (envs.tasks.base.CubeTaskEnv.xla_cpu_options);
    the training programs compile without it on CPU, toy envs with XLA's defaults."""
    from rdrl_jax.loop import compiler_options

    if jax.default_backend() != "cpu":
        pytest.skip("the option is for the CPU backend only")
    assert compiler_options(envs.make("PickCube", "panda")) == {"xla_disable_hlo_passes": "fusion"}
    assert compiler_options(envs.make("PointReach")) is None


@pytest.mark.slow  # compiles the single-env step with XLA:CPU's fusion on: minutes on a 2-core CPU
def test_fusion_off_programs_match_the_single_env_step(pick):
    """Same physics either way: the batched step compiled without fusion equals the single-env steps."""
    from rdrl_jax.loop import compiler_options

    if jax.default_backend() != "cpu":
        pytest.skip("the option is for the CPU backend only")
    n = 3
    s = pick.reset(jax.random.split(jax.random.PRNGKey(5), parity.BATCH))
    s = jax.tree.map(lambda x: x[:n], s)
    a = jax.random.uniform(jax.random.PRNGKey(6), (n, 8), minval=-1, maxval=1)
    batched = jax.jit(jax.vmap(pick.env.step), compiler_options=compiler_options(pick.env))
    b = batched(batched(s, a), a)
    for i in range(n):
        one = jax.tree.map(lambda x: x[i], s)
        one = pick._step_one(pick._step_one(one, a[i]), a[i])
        np.testing.assert_allclose(np.asarray(b.obs[i]), np.asarray(one.obs), atol=2e-5)
        np.testing.assert_allclose(float(b.reward[i]), float(one.reward), atol=2e-5)


def test_determinism(pick):
    keys = jax.random.split(jax.random.PRNGKey(3), parity.BATCH)
    a = jax.random.uniform(jax.random.PRNGKey(4), (parity.BATCH, 8), minval=-1, maxval=1)
    outs = []
    for _ in range(2):
        s = pick.reset(keys)
        for _ in range(3):
            s = pick.step(s, a)
        outs.append(np.asarray(s.obs))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_truncation_and_nonfinite_reset(pick):
    s = pick.reset(jax.random.split(jax.random.PRNGKey(5), parity.BATCH))
    d = s.pipeline_state
    bad = d.qvel.at[0, 0].set(jnp.nan)
    s = s.replace(pipeline_state=d.replace(qvel=bad), info={**s.info, "steps": s.info["steps"].at[1].set(49.0)})
    s2 = pick.step(s, jnp.zeros((parity.BATCH, 8)))
    assert np.all(np.isfinite(np.asarray(s2.obs)))
    nf = np.asarray(s2.info["nonfinite"])
    assert nf[0] == 1 and nf[1:].sum() == 0
    tr = np.asarray(s2.info["truncation"])
    assert tr[1] == 1 and tr[2] == 0
    assert np.asarray(s2.info["steps"])[0] == 0


def test_bad_inputs():
    env = envs.make("PickCube", "panda")
    with pytest.raises(ValueError, match="PickCube"):
        envs.make("PickCub", "panda")
    with pytest.raises(ValueError, match="panda"):
        envs.make("PickCube", "pand")
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="action"):
        jax.eval_shape(env.step, s, jnp.zeros(7))


def test_maniskill_state_roundtrip(pick):
    from envs.maniskill import state_from_maniskill, state_to_maniskill

    fx = parity.load("PickCube", "panda", "random")
    sd = parity.state_dicts(fx, pick.env, e=0, t=10)
    back = state_to_maniskill(pick.env, state_from_maniskill(pick.env, sd))
    np.testing.assert_allclose(back["articulations"]["panda"][13:], sd["articulations"]["panda"][13:], atol=1e-6)
    np.testing.assert_allclose(back["actors"]["cube"], sd["actors"]["cube"], atol=1e-5)
    np.testing.assert_allclose(back["actors"]["goal_site"][:3], sd["actors"]["goal_site"][:3], atol=1e-6)


# The wrapper's step holds a whole reset too: ~90 s of XLA:CPU compile for the real env. Its logic is covered in
# the default tier on a stand-in env with the cube envs' info contract (tests/test_autoreset.py).
@pytest.mark.slow
def test_autoreset_wrapper_resets_after_episode(pick):
    from envs.tasks.wrappers import AutoReset
    from rdrl_jax.loop import compiler_options

    env = AutoReset(envs.make("PickCube", "panda", episode_length=2))
    opts = compiler_options(env)  # through the wrapper
    reset = jax.jit(jax.vmap(env.reset), compiler_options=opts)
    step = jax.jit(jax.vmap(env.step), compiler_options=opts)
    s = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    obs0 = np.asarray(s.obs)
    s = step(s, jnp.zeros((2, 8)))
    s = step(s, jnp.zeros((2, 8)))
    assert np.all(np.asarray(s.info["truncation"]) == 1)
    assert np.all(np.asarray(s.info["steps"]) == 0)
    assert not np.allclose(np.asarray(s.obs)[:, 29:32], obs0[:, 29:32])  # new cube positions


# 227 s on 2 loaded cores: brax jits the vmapped env with XLA's default CPU fusion (~100x slower per env)
@pytest.mark.slow
def test_brax_sac_trains_a_few_steps(monkeypatch):
    from brax.training.agents.sac import train as sac

    # brax 0.14.2 still calls jax.device_put_replicated, which jax 0.10 removed from the public namespace
    # (the implementation is still there); shim it for this test only
    if not hasattr(jax, "device_put_replicated"):
        from jax._src import api as _api

        monkeypatch.setattr(jax, "device_put_replicated", _api.device_put_replicated, raising=False)

    env = envs.make("PickCube", "panda")
    _, params, metrics = sac.train(
        environment=env,
        num_timesteps=64,
        episode_length=50,
        num_envs=4,
        num_evals=1,
        batch_size=8,
        min_replay_size=8,
        max_replay_size=256,
        grad_updates_per_step=1,
        num_eval_envs=2,
        seed=0,
    )
    assert params is not None
    assert np.isfinite(float(metrics.get("eval/episode_reward", 0.0)))
