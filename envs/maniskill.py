"""Conversion between ManiSkill state dicts and our MJX ``State`` (contract in docs/architecture.md).

ManiSkill's ``env.get_state_dict()`` is ``{"actors": {name: [13]}, "articulations": {name: [13 + 2 dof]}}``
with poses xyz + wxyz and velocities in the world frame (actors: pos, quat, linear vel, angular vel;
articulations: root pose, root velocity, qpos, qvel in ManiSkill's active-joint order).  MuJoCo keeps a free
joint's angular velocity in the body frame, so it is rotated on the way in and out.

Both functions are pure jnp code (jit/vmap friendly: pass arrays with a leading batch axis under vmap).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

# brax's State through envs.tasks, whose import drops the two lines mujoco.mjx prints without its warp backend.
from envs.tasks.base import CubeTaskEnv, State, quat_to_mat

GOAL_ACTOR = {"PickCube": "goal_site", "PushCube": "goal_region"}


def _physics_from_state_dict(env: CubeTaskEnv, state_dict, goal_pos):
    robot = env.robot
    art = jnp.asarray(state_dict["articulations"][robot.name])
    n = robot.nq
    qpos = jnp.asarray(env.mj_model.qpos0, jnp.float32)
    qvel = jnp.zeros(env.sys.nv)
    qpos = qpos.at[:n].set(robot.qpos_from_maniskill(art[13 : 13 + n]))
    qvel = qvel.at[:n].set(robot.qpos_from_maniskill(art[13 + n : 13 + 2 * n]))
    for c in env.cubes:
        a = jnp.asarray(state_dict["actors"][c])
        qa, da = env.cube_qadr[c], env.cube_dadr[c]
        qpos = qpos.at[qa : qa + 7].set(a[:7])
        R = quat_to_mat(a[3:7])
        qvel = qvel.at[da : da + 3].set(a[7:10]).at[da + 3 : da + 6].set(R.T @ a[10:13])
    d = env._data0.replace(qpos=qpos, qvel=qvel)
    if env.has_goal:
        if goal_pos is None:
            goal_pos = jnp.asarray(state_dict["actors"][GOAL_ACTOR[env.task_name]])[:3]
        d = d.replace(mocap_pos=jnp.asarray(goal_pos, jnp.float32)[None, :3])
    return d


def state_from_maniskill(
    env: CubeTaskEnv,
    state_dict: dict[str, Any],
    goal_pos: jax.Array | None = None,
    grasp: dict[str, jax.Array] | None = None,
    rng: jax.Array | None = None,
) -> State:
    """Builds a ``State`` from a ManiSkill state dict (+ the task's goal position; taken from the
    ``goal_site`` / ``goal_region`` actor when the dict has it).

    A state dict holds no contact forces, so ``is_grasped`` cannot be recovered from it; pass ManiSkill's
    flags as ``grasp`` (``{cube_name: 0/1}``) to get identical observations/rewards, otherwise the flags
    are 0 (as after a reset).  The next ``env.step`` recomputes contacts as usual.
    """
    d = _physics_from_state_dict(env, state_dict, goal_pos)
    g = env._zero_grasp(d) if grasp is None else {c: jnp.asarray(grasp[c], jnp.float32) for c in env.cubes}
    info = dict(env._evaluate(d, g))
    obs = env._obs(d, info)
    reward = env._reward(d, info)
    zero = jnp.zeros(())
    info.update(rng=jax.random.PRNGKey(0) if rng is None else rng, steps=zero, truncation=zero, nonfinite=zero)
    return State(d, obs, reward, zero, env._metrics(info), info)


def state_to_maniskill(env: CubeTaskEnv, state: State) -> dict[str, Any]:
    """Inverse of ``state_from_maniskill``: ``({"actors": ..., "articulations": ...})`` plus the goal
    (as the goal actor, like ManiSkill's own dict).  Robot root velocity is zero (fixed base)."""
    d = state.pipeline_state
    robot = env.robot
    n = robot.nq
    root = jnp.concatenate([jnp.asarray(robot.base_pos, jnp.float32), jnp.array([1.0, 0, 0, 0]), jnp.zeros(6)])
    art = jnp.concatenate([root, robot.qpos_to_maniskill(d.qpos[:n]), robot.qpos_to_maniskill(d.qvel[:n])])
    actors = {}
    for c in env.cubes:
        lin, ang = env.cube_vel(d, c)
        actors[c] = jnp.concatenate([env.cube_pose(d, c), lin, ang])
    if env.has_goal:
        actors[GOAL_ACTOR[env.task_name]] = jnp.concatenate([d.mocap_pos[0], jnp.array([1.0, 0, 0, 0]), jnp.zeros(6)])
    return {"actors": actors, "articulations": {robot.name: art}}
