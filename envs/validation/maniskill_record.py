"""The ManiSkill side of the reference fixtures: one env per episode and everything recorded per state and step.

Imported (never run) by ``generate_reference.py`` and the other ManiSkill-interpreter scripts of this folder, under
the ManiSkill venv (``generate_reference.py``'s docstring says how to make it). Importing it sets ``MS_ASSET_DIR``
to the shared assets unless it is set, then imports ManiSkill.
"""

from __future__ import annotations

import os
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
FIXTURES = HERE / "fixtures"
os.environ.setdefault("MS_ASSET_DIR", str((REPO / ".." / "shared" / "maniskill_assets").resolve()))

import gymnasium as gym  # noqa: E402
import mani_skill  # noqa: E402
import mani_skill.envs  # noqa: E402 - registers the ManiSkill tasks with gymnasium
import numpy as np  # noqa: E402
import sapien  # noqa: E402
import torch  # noqa: E402

ROBOTS = {"panda": "panda", "xarm6": "xarm6_robotiq"}
TASKS = ["PickCube-v1", "PushCube-v1", "StackCube-v1"]
TASK_SHORT = {"PickCube-v1": "PickCube", "PushCube-v1": "PushCube", "StackCube-v1": "StackCube"}
CUBE_NAME = {"PickCube-v1": "cube", "PushCube-v1": "obj", "StackCube-v1": "cubeA"}


def np1(x):
    """torch [1, ...] (or scalar) -> numpy without the batch axis."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if x.ndim >= 1 and x.shape[0] == 1:
        x = x[0]
    return x


def make_env(task, robot, control_mode="pd_joint_vel", max_episode_steps=50):
    return gym.make(
        task,
        obs_mode="state",
        control_mode=control_mode,
        sim_backend="cpu",
        robot_uids=ROBOTS[robot],
        reward_mode="normalized_dense",
        render_mode=None,
        max_episode_steps=max_episode_steps,
    )


def joint_names(u):
    return [j.name for j in u.agent.robot.get_active_joints()]


def link_names(u):
    return [link.name for link in u.agent.robot.get_links()]


def pose7(p):
    return np1(p.raw_pose).astype(np.float32)


def task_intermediates(task, u):
    """Quantities the task's evaluate()/compute_dense_reward() use, recomputed from the live scene objects
    (formulas read from mani_skill/envs/tasks/tabletop/*.py, evaluated here at the current state)."""
    a = u.agent
    tcp_p = a.tcp.pose.p
    out = {}
    if task == "PickCube-v1":
        cube_p, goal_p = u.cube.pose.p, u.goal_site.pose.p
        out["tcp_to_obj_dist"] = torch.linalg.norm(cube_p - tcp_p, axis=1)
        out["obj_to_goal_dist"] = torch.linalg.norm(goal_p - cube_p, axis=1)
        qvel = a.robot.get_qvel()
        if u.robot_uids == "panda":
            qvel = qvel[..., :-2]  # xarm6: the reward uses all 12 joints (gripper included)
        out["static_qvel_norm"] = torch.linalg.norm(qvel, axis=1)
        out["reaching_reward"] = 1 - torch.tanh(5 * out["tcp_to_obj_dist"])
        out["place_reward"] = 1 - torch.tanh(5 * out["obj_to_goal_dist"])
        out["static_reward"] = 1 - torch.tanh(5 * out["static_qvel_norm"])
    elif task == "PushCube-v1":
        obj_p, goal_p = u.obj.pose.p, u.goal_region.pose.p
        push_p = obj_p + torch.tensor([-u.cube_half_size - 0.005, 0, 0])
        out["tcp_push_pos"] = push_p
        out["tcp_to_push_dist"] = torch.linalg.norm(push_p - tcp_p, axis=1)
        out["reached"] = out["tcp_to_push_dist"] < 0.01
        out["obj_to_goal_dist_xy"] = torch.linalg.norm(obj_p[..., :2] - goal_p[..., :2], axis=1)
        out["z_deviation"] = torch.abs(obj_p[..., 2] - u.cube_half_size)
        out["reaching_reward"] = 1 - torch.tanh(5 * out["tcp_to_push_dist"])
        out["place_reward"] = 1 - torch.tanh(5 * out["obj_to_goal_dist_xy"])
        out["z_reward"] = 1 - torch.tanh(5 * out["z_deviation"])
    elif task == "StackCube-v1":
        pa, pb = u.cubeA.pose.p, u.cubeB.pose.p
        hs = u.cube_half_size
        out["cubeA_to_tcp_dist"] = torch.linalg.norm(tcp_p - pa, axis=1)
        goal = torch.hstack([pb[:, 0:2], (pb[:, 2] + hs[2] * 2)[:, None]])
        out["cubeA_goal_pos"] = goal
        out["cubeA_to_goal_dist"] = torch.linalg.norm(goal - pa, axis=1)
        off = pa - pb
        out["cubeA_cubeB_xy_dist"] = torch.linalg.norm(off[..., :2], axis=1)
        out["cubeA_cubeB_z_offset"] = off[..., 2]
        width = a.robot.get_qlimits()[0, -1, 1] * 2  # ManiSkill's "gripper_width" (0 for xarm6!)
        qsum = torch.sum(a.robot.get_qpos()[:, -2:], axis=1)
        out["ungrasp_qpos_sum"] = qsum
        out["ungrasp_gripper_width"] = width.reshape(1)
        with np.errstate(all="ignore"):
            out["ungrasp_reward_raw"] = qsum / width  # before the ~grasped mask (inf/nan for xarm6)
        out["cubeA_linvel_norm"] = torch.linalg.norm(u.cubeA.linear_velocity, axis=1)
        out["cubeA_angvel_norm"] = torch.linalg.norm(u.cubeA.angular_velocity, axis=1)
        out["static_reward"] = 1 - torch.tanh(out["cubeA_linvel_norm"] * 10 + out["cubeA_angvel_norm"])
        out["reaching_reward"] = 2 * (1 - torch.tanh(5 * out["cubeA_to_tcp_dist"]))
        out["place_reward"] = 1 - torch.tanh(5.0 * out["cubeA_to_goal_dist"])
    # contact forces the is_grasping test uses (pairwise finger<->cube, from the last physx step)
    cube = getattr(u, CUBE_NAME[task])
    lf = u.scene.get_pairwise_contact_forces(a.finger1_link, cube)
    rf = u.scene.get_pairwise_contact_forces(a.finger2_link, cube)
    out["finger1_cube_force"] = lf
    out["finger2_cube_force"] = rf
    out["finger1_open_dir"] = a.finger1_link.pose.to_transformation_matrix()[..., :3, 1]
    out["finger2_y_axis"] = a.finger2_link.pose.to_transformation_matrix()[..., :3, 1]
    res = {}
    for k, v in out.items():
        v = np1(v)
        res["inter__" + k] = v.astype(np.bool_) if v.dtype == np.bool_ or k == "reached" else v.astype(np.float32)
    return res


def goal_pos(task, u):
    if task == "PickCube-v1":
        return np1(u.goal_site.pose.p).astype(np.float32)
    if task == "PushCube-v1":
        return np1(u.goal_region.pose.p).astype(np.float32)
    return None


def record_state(task, u, obs, minimal=False):
    """Everything recorded at one of the T+1 states (``minimal``: only obs and the state dict)."""
    r = {"obs": np1(obs).astype(np.float32)}
    sd = u.get_state_dict()
    for name, v in sd["actors"].items():
        r["actor__" + name] = np1(v).astype(np.float32)
    for name, v in sd["articulations"].items():
        r["articulation__" + name] = np1(v).astype(np.float32)
    if minimal:
        return r
    r["qpos"] = np1(u.agent.robot.get_qpos()).astype(np.float32)
    r["qvel"] = np1(u.agent.robot.get_qvel()).astype(np.float32)
    r["tcp_pose"] = pose7(u.agent.tcp.pose)
    g = goal_pos(task, u)
    if g is not None:
        r["goal_pos"] = g
    # the gripper's current drive target (pd_joint_pos mimic controller inside pd_joint_vel)
    gk = "gripper" if "gripper" in u.agent.controller.controllers else "gripper_active"
    gc = u.agent.controller.controllers[gk]
    if gc._target_qpos is not None:
        r["gripper_target_qpos"] = np1(gc._target_qpos).astype(np.float32)
    ev = u.evaluate()
    for k, v in ev.items():
        r["eval__" + k] = np1(v).astype(np.bool_)
    r.update(task_intermediates(task, u))
    return r


def record_step(u, obs, action, reward, terminated, truncated, info, minimal=False):
    s = {
        "actions": np.asarray(action, np.float32),
        "reward_normalized": np.float32(np1(reward)),
        "terminated": bool(np1(terminated)),
        "truncated": bool(np1(truncated)),
        "elapsed_steps": np.int32(np1(info["elapsed_steps"])),
        "success": bool(np1(info["success"])),
    }
    if minimal:  # what a demonstration file holds (rdrl demos --motion-planning)
        return s
    dense = u.compute_dense_reward(obs=obs, action=torch.as_tensor(action)[None], info=info)
    s["reward_dense"] = np.float32(np1(dense))
    grasp_key = "is_cubeA_grasped" if "is_cubeA_grasped" in info else "is_grasped"
    if grasp_key in info:  # PushCube has no grasp term
        s["is_grasped"] = bool(np1(info[grasp_key]))
    for k, v in info.items():
        if k in ("elapsed_steps", "reconfigure"):
            continue
        if isinstance(v, torch.Tensor) and v.numel() == 1:
            s["info__" + k] = np1(v)
    return s


class Recorder:
    """Records an episode: call begin() after reset, step() after every env.step."""

    def __init__(self, task, minimal=False):
        self.task, self.minimal = task, minimal
        self.states, self.steps = [], []

    def begin(self, u, obs):
        self.states, self.steps = [record_state(self.task, u, obs, self.minimal)], []

    def step(self, u, obs, action, reward, terminated, truncated, info):
        self.steps.append(record_step(u, obs, action, reward, terminated, truncated, info, self.minimal))
        self.states.append(record_state(self.task, u, obs, self.minimal))

    def episode(self):
        ep = {k: np.stack([s[k] for s in self.states]) for k in self.states[0]}
        ep.update({k: np.stack([s[k] for s in self.steps]) for k in self.steps[0]})
        return ep


def stack_episodes(eps, meta, compact: bool = False):
    """List of per-episode dicts (variable T) -> padded arrays [E, Tmax(+1), ...] plus T [E].

    ``compact``: arrays recorded at t = 0 only ([1, ...] in every episode) stay [E, 1, ...] (the held-out set)."""
    out = dict(meta)
    T = np.array([len(e["actions"]) for e in eps], np.int32)
    out["T"] = T
    tmax = int(T.max())
    for k in eps[0]:
        arrs = [e[k] for e in eps]
        if compact and {a.shape[0] for a in arrs} == {1}:
            n = 1
        else:
            n = tmax + 1 if arrs[0].shape[0] == len(eps[0]["actions"]) + 1 else tmax
        fill = np.nan if np.issubdtype(arrs[0].dtype, np.floating) else 0
        buf = np.full((len(eps), n) + arrs[0].shape[1:], fill, dtype=arrs[0].dtype)
        for i, a in enumerate(arrs):
            buf[i, : a.shape[0]] = a
        out[k] = buf
    return out


def common_meta(u, task, robot):
    return {
        "task": np.array(task),
        "robot": np.array(robot),
        "robot_uids": np.array(u.robot_uids),
        "joint_names": np.array(joint_names(u)),
        "link_names": np.array(link_names(u)),
        "actor_names": np.array(list(u.get_state_dict()["actors"].keys())),
        "action_low": np.asarray(u.action_space.low, np.float32).reshape(-1),
        "action_high": np.asarray(u.action_space.high, np.float32).reshape(-1),
        "control_mode": np.array(u.control_mode),
        "maniskill_version": np.array(mani_skill.__version__),
        "sapien_version": np.array(sapien.__version__),
    }


def save(name, d):
    FIXTURES.mkdir(parents=True, exist_ok=True)
    path = FIXTURES / name
    np.savez_compressed(path, **d)
    print(f"wrote {path.relative_to(REPO)} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)
