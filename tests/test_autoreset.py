"""``envs.tasks.wrappers.AutoReset`` on a stand-in env with the cube envs' info contract (cheap to compile).

The stand-in keeps what the wrapper reads and writes: ``info["rng"]``, ``"steps"``, ``"truncation"``,
``"nonfinite"``, ``done`` and a ``pipeline_state``; its reset draws a random "cube position" from the key, so a
fresh episode is visible in the observation. The real Panda env runs the same check in the slow tier.
"""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs.tasks.wrappers import AutoReset
from rdrl_jax.loop import compiler_options


class StandIn(Env):
    episode_length = 3
    xla_cpu_options = {"xla_disable_hlo_passes": "fusion"}  # what a cube env asks for on the CPU

    @property
    def observation_size(self):
        return 3

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "stand-in"

    def reset(self, rng):
        rng, key = jax.random.split(rng)
        cube = jax.random.uniform(key, (3,))
        zero = jnp.zeros(())
        info = dict(rng=rng, steps=zero, truncation=zero, nonfinite=zero)
        return State({"cube": cube}, cube, zero, zero, {}, info)

    def step(self, state, action):
        cube = state.pipeline_state["cube"] + 0.0 * action.sum()  # cubes stay put within an episode
        steps = state.info["steps"] + 1
        trunc = (steps >= self.episode_length).astype(jnp.float32)
        done = (action[0] > 0.5).astype(jnp.float32)  # a "success" ends the episode early
        info = dict(state.info, steps=steps, truncation=trunc)
        return state.replace(pipeline_state={"cube": cube}, obs=cube, reward=steps, done=done, info=info)


def run(actions, n=4):
    env = AutoReset(StandIn())
    assert compiler_options(env) == StandIn.xla_cpu_options or jax.default_backend() != "cpu"
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    s = reset(jax.random.split(jax.random.key(0), n))
    out = [s]
    for a in actions:
        s = step(s, jnp.full((n, 1), a))
        out.append(s)
    return out


def test_resets_at_truncation_and_keeps_the_finished_steps_values():
    s0, s1, s2, s3, s4 = run([0.0, 0.0, 0.0, 0.0])
    obs0 = np.asarray(s0.obs)
    np.testing.assert_array_equal(s0.info["final_obs"], s0.obs)
    np.testing.assert_array_equal(s2.obs, obs0)  # mid-episode: same cubes, no reset
    np.testing.assert_array_equal(s2.info["steps"], 2)
    # the third step ends the episode: truncation and reward are the finished step's, obs the new episode's
    np.testing.assert_array_equal(s3.info["truncation"], 1)
    np.testing.assert_array_equal(s3.reward, 3)
    np.testing.assert_array_equal(s3.info["steps"], 0)
    np.testing.assert_array_equal(s3.info["final_obs"], obs0)  # the finished episode's last observation
    assert not np.any(np.isclose(np.asarray(s3.obs), obs0))  # fresh cubes in every env
    assert len({tuple(np.asarray(s3.obs[i]).round(6)) for i in range(4)}) == 4  # each env its own draw
    np.testing.assert_array_equal(s4.info["steps"], 1)  # the new episode goes on
    np.testing.assert_array_equal(s4.obs, s3.obs)


def test_resets_when_done():
    s0, s1 = run([1.0])
    np.testing.assert_array_equal(s1.done, 1)
    np.testing.assert_array_equal(s1.info["steps"], 0)
    np.testing.assert_array_equal(s1.info["final_obs"], s0.obs)
    assert not np.any(np.isclose(np.asarray(s1.obs), np.asarray(s0.obs)))


def test_same_key_same_episodes():
    a, b = run([0.0] * 4), run([0.0] * 4)
    np.testing.assert_array_equal(a[-1].obs, b[-1].obs)
