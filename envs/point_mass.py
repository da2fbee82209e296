"""PointReach: a tiny pure-JAX reaching task in the brax ``Env`` API, for fast learning checks on CPU.

A point in the plane moves with velocity control, p' = clip(p + dt * v_max * a, -1, 1), and must stop
within ``success_radius`` of a random goal. It has what the learners need from the cube tasks —
continuous actions in a box, a dense reward in [0, 1], an ``info["success"]`` flag, a 50-step time
limit handled by the training loop — and compiles in a second.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.physics_stack import warp_notices_dropped

with warp_notices_dropped():  # brax.envs.base imports mujoco.mjx, which prints two lines without MJX's warp backend
    from brax.envs.base import Env, State


class PointReach(Env):
    """obs = [position (2), goal (2), goal - position (2)]; action = velocity command in [-1, 1]^2."""

    def __init__(self, dt: float = 0.1, v_max: float = 1.0, success_radius: float = 0.05, episode_length: int = 50):
        self.dt, self.v_max, self.success_radius = dt, v_max, success_radius
        self.episode_length = episode_length
        self.action_low = -jnp.ones(2)
        self.action_high = jnp.ones(2)

    def _obs(self, pos, goal):
        return jnp.concatenate([pos, goal, goal - pos])

    def reset(self, rng: jax.Array) -> State:
        k_p, k_g = jax.random.split(rng)
        pos = jax.random.uniform(k_p, (2,), minval=-0.8, maxval=0.8)
        goal = jax.random.uniform(k_g, (2,), minval=-0.8, maxval=0.8)
        zero = jnp.zeros(())
        return State(
            pipeline_state=None,
            obs=self._obs(pos, goal),
            reward=zero,
            done=zero,
            metrics={},
            info={"pos": pos, "goal": goal, "success": zero, "steps": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        if action.shape[-1] != self.action_size:
            raise ValueError(f"PointReach takes actions of size {self.action_size}, got shape {action.shape}")
        a = jnp.clip(action, -1.0, 1.0)
        pos = jnp.clip(state.info["pos"] + self.dt * self.v_max * a, -1.0, 1.0)
        goal = state.info["goal"]
        dist = jnp.linalg.norm(goal - pos)
        success = (dist < self.success_radius).astype(jnp.float32)
        # Dense shaping like ManiSkill's: 1 - tanh(k d), plus the success bonus, normalised to [0, 1].
        reward = 0.5 * (1.0 - jnp.tanh(5.0 * dist)) + 0.5 * success
        info = {**state.info, "pos": pos, "success": success, "steps": state.info["steps"] + 1}
        return state.replace(obs=self._obs(pos, goal), reward=reward, info=info)

    @property
    def observation_size(self) -> int:
        return 6

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"
