"""PickCube-v1 (ManiSkill 3.0.1 ``envs/tasks/tabletop/pick_cube.py``, Panda config): grasp the cube and
bring it within 0.025 m of a goal point while the arm is (nearly) still."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks.base import CubeTaskEnv, yaw_quat
from envs.tasks.scene import CUBE_HALF_SIZE

GOAL_THRESH = 0.025
SPAWN_HALF = 0.1
MAX_GOAL_HEIGHT = 0.3


class PickCube(CubeTaskEnv):
    """Observation (42): qpos 9, qvel 9, is_grasped 1, tcp_pose 7, goal_pos 3, obj_pose 7,
    tcp_to_obj_pos 3, obj_to_goal_pos 3.  Dense reward max 5."""

    max_reward = 5.0
    task_name = "PickCube"
    _obs_extra_size = 24  # + qpos, qvel: 42 for the Panda (9 joints), 48 for the xArm6 (12)

    def _sample_task(self, key):
        k1, k2, k3, k4 = jax.random.split(key, 4)
        xy = jax.random.uniform(k1, (2,)) * 2 * SPAWN_HALF - SPAWN_HALF
        yaw = jax.random.uniform(k2, ()) * 2 * jnp.pi
        pose = jnp.concatenate([xy, jnp.array([CUBE_HALF_SIZE]), yaw_quat(yaw)])
        goal_xy = jax.random.uniform(k3, (2,)) * 2 * SPAWN_HALF - SPAWN_HALF
        goal_z = jax.random.uniform(k4, ()) * MAX_GOAL_HEIGHT + CUBE_HALF_SIZE
        return {"cube": pose}, jnp.concatenate([goal_xy, goal_z[None]])

    def _evaluate(self, d, grasp):
        cube = self.cube_pose(d, "cube")[:3]
        placed = jnp.linalg.norm(self.goal_pos(d) - cube) <= GOAL_THRESH
        static = jnp.max(jnp.abs(self.robot_qvel(d)[: self.robot.arm_dofs])) <= 0.2
        return {
            "success": (placed & static).astype(jnp.float32),
            "is_obj_placed": placed.astype(jnp.float32),
            "is_robot_static": static.astype(jnp.float32),
            "is_grasped": grasp["cube"],
        }

    def _dense_reward(self, d, info):
        cube = self.cube_pose(d, "cube")[:3]
        tcp = self.tcp_pose(d)[:3]
        reward = 1 - jnp.tanh(5 * jnp.linalg.norm(cube - tcp))
        g = info["is_grasped"]
        reward = reward + g
        reward = reward + (1 - jnp.tanh(5 * jnp.linalg.norm(self.goal_pos(d) - cube))) * g
        n = self.robot.static_reward_dofs or self.robot.arm_dofs  # xarm6: all 12 joints (ManiSkill)
        qvel = self.robot_qvel(d)[:n]
        reward = reward + (1 - jnp.tanh(5 * jnp.linalg.norm(qvel))) * info["is_obj_placed"]
        return jnp.where(info["success"] > 0, 5.0, reward)

    def _obs_extra(self, d, info):
        tcp = self.tcp_pose(d)
        obj = self.cube_pose(d, "cube")
        goal = self.goal_pos(d)
        return [info["is_grasped"], tcp, goal, obj, obj[:3] - tcp[:3], goal - obj[:3]]
