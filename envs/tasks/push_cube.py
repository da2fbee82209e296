"""PushCube-v1 (ManiSkill 3.0.1 ``envs/tasks/tabletop/push_cube.py``): push the cube into a 0.1 m goal
disc 0.2 m in front of it (+x), keeping it on the table."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks.base import CubeTaskEnv
from envs.tasks.scene import CUBE_HALF_SIZE

GOAL_RADIUS = 0.1


class PushCube(CubeTaskEnv):
    """Observation (35): qpos 9, qvel 9, tcp_pose 7, goal_pos 3, obj_pose 7.  Dense reward max 4.
    ``info["is_grasped"]`` is reported too (not part of ManiSkill's PushCube info)."""

    max_reward = 4.0
    task_name = "PushCube"
    _obs_extra_size = 17  # + qpos, qvel: 35 for the Panda (9 joints), 41 for the xArm6 (12)

    def _sample_task(self, key):
        xy = jax.random.uniform(key, (2,)) * 0.2 - 0.1
        pose = jnp.concatenate([xy, jnp.array([CUBE_HALF_SIZE, 1.0, 0.0, 0.0, 0.0])])
        goal = jnp.concatenate([xy + jnp.array([0.1 + GOAL_RADIUS, 0.0]), jnp.array([1e-3])])
        return {"cube": pose}, goal

    def _evaluate(self, d, grasp):
        cube = self.cube_pose(d, "cube")[:3]
        placed = (jnp.linalg.norm(cube[:2] - self.goal_pos(d)[:2]) < GOAL_RADIUS) & (cube[2] < CUBE_HALF_SIZE + 5e-3)
        return {"success": placed.astype(jnp.float32), "is_grasped": grasp["cube"]}

    def _dense_reward(self, d, info):
        cube = self.cube_pose(d, "cube")[:3]
        push_pose = cube + jnp.array([-CUBE_HALF_SIZE - 0.005, 0.0, 0.0])
        dist = jnp.linalg.norm(push_pose - self.tcp_pose(d)[:3])
        reward = 1 - jnp.tanh(5 * dist)
        reached = (dist < 0.01).astype(jnp.float32)
        place = 1 - jnp.tanh(5 * jnp.linalg.norm(cube[:2] - self.goal_pos(d)[:2]))
        reward = reward + place * reached
        z_reward = 1 - jnp.tanh(5 * jnp.abs(cube[2] - CUBE_HALF_SIZE))
        reward = reward + place * z_reward * reached
        return jnp.where(info["success"] > 0, 4.0, reward)

    def _obs_extra(self, d, info):
        return [self.tcp_pose(d), self.goal_pos(d), self.cube_pose(d, "cube")]
