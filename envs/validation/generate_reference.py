"""Generate ground-truth reference fixtures from real ManiSkill 3.0.1 (SAPIEN 3.0.3, CPU PhysX).

The MJX ports under ``envs/`` are validated against these fixtures in CI, where ManiSkill is not installed.
This script and ``plan_demos.py`` (the worker of ``rdrl demos --motion-planning``, built on ``plan_and_convert``
here) are the only places that import ManiSkill; they must run under the separate ManiSkill venv:

    python3 -m venv .venv-ms
    WITH_MPLIB_NUMPY1=1 bash ../shared/tools/install-maniskill-cpu.sh .venv-ms/bin/python
    MS_ASSET_DIR=$PWD/../shared/maniskill_assets \\
        .venv-ms/bin/python envs/validation/generate_reference.py all

Sub-commands (each takes ``--robots panda xarm6``):
    fk         fk_{robot}.npz            random joint configurations -> world poses of every link
    rollouts   {task}_{robot}_{random,sweep}.npz
    demos      {task}_{robot}_demo.npz   motion-planned demos (ManiSkill's planner, pd_joint_pos) converted
                                         to pd_joint_vel in-process and re-recorded; only successes are kept
    constants  constants_{robot}.json    controller/sim/link constants read off the live ManiSkill objects
    all        everything above
    verify     replay every stored rollout's actions from its seed and report the largest obs/reward mismatch

Output goes to ``envs/validation/fixtures/`` (see the README.md there for every key).
All numbers come out of PhysX / torch in float32, so they are stored as float32: float64 would add no
precision. numpy must be < 2 for the motion planner (mplib segfaults with numpy 2).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
FIXTURES = HERE / "fixtures"
os.environ.setdefault("MS_ASSET_DIR", str((REPO / ".." / "shared" / "maniskill_assets").resolve()))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import mani_skill  # noqa: E402
import mani_skill.envs  # noqa: E402 - registers the ManiSkill tasks with gymnasium
import sapien  # noqa: E402

ROBOTS = {"panda": "panda", "xarm6": "xarm6_robotiq"}
TASKS = ["PickCube-v1", "PushCube-v1", "StackCube-v1"]
TASK_SHORT = {"PickCube-v1": "PickCube", "PushCube-v1": "PushCube", "StackCube-v1": "StackCube"}
CUBE_NAME = {"PickCube-v1": "cube", "PushCube-v1": "obj", "StackCube-v1": "cubeA"}


# --------------------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------------------------------
# fk
# --------------------------------------------------------------------------------------------------------------
def gen_fk(robot, n=200, seed=0):
    env = make_env("PickCube-v1", robot)
    env.reset(seed=seed)
    u = env.unwrapped
    art = u.agent.robot
    jn, ln = joint_names(u), link_names(u)
    lim = np1(art.get_qlimits()).astype(np.float64)
    rng = np.random.default_rng(seed)
    links = art.get_links()
    qs, poses, settled = [], [], []
    dof = len(jn)
    zero = torch.zeros((1, dof))
    for i in range(n):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        if robot == "panda":
            if i % 4 == 0:  # fingers equal, as the mimic controller keeps them
                q[8] = q[7]
        else:
            # the Robotiq linkage is closed by drives: sample the driven outer-knuckle angle g and let the
            # simulator settle the passive joints; every 5th config is fully open, every 5th fully closed
            g = rng.uniform(0.0, 0.81)
            if i % 5 == 1:
                g = 0.0
            elif i % 5 == 2:
                g = 0.81
            q[6:] = [g, g, g, g, -g, -g]
            # settle: arm velocity target 0 (gravity is disabled on robot links), gripper target g
            art.set_qpos(torch.as_tensor(q[None], dtype=torch.float32))
            art.set_qvel(zero)
            u.agent.controller.reset()
            u.agent.controller.set_action(torch.tensor([[0.0] * 6 + [g]]))
            for _ in range(40):
                u.agent.controller.before_simulation_step()
                u.scene.step()
            q = np1(art.get_qpos()).astype(np.float64)
            settled.append(g)
        art.set_qpos(torch.as_tensor(q[None], dtype=torch.float32))
        art.set_qvel(zero)
        qs.append(np1(art.get_qpos()).astype(np.float32))
        poses.append(np.stack([pose7(link.pose) for link in links]))
    poses = np.stack(poses)
    d = {
        "robot": np.array(robot),
        "robot_uids": np.array(u.robot_uids),
        "joint_names": np.array(jn),
        "joint_limits": lim.astype(np.float32),
        "link_names": np.array(ln),
        "root_pose": pose7(art.pose),
        "qpos": np.stack(qs),
        "link_poses": poses,
        "maniskill_version": np.array(mani_skill.__version__),
        "sapien_version": np.array(sapien.__version__),
    }
    named = {
        "panda": {"tcp": "panda_hand_tcp", "hand": "panda_hand", "left_finger": "panda_leftfinger",
                  "right_finger": "panda_rightfinger", "left_finger_pad": "panda_leftfinger_pad",
                  "right_finger_pad": "panda_rightfinger_pad"},
        "xarm6": {"tcp": "eef", "hand": "robotiq_arg2f_base_link", "left_finger": "left_inner_finger_pad",
                  "right_finger": "right_inner_finger_pad", "left_inner_finger": "left_inner_finger",
                  "right_inner_finger": "right_inner_finger", "link6": "link6"},
    }[robot]
    for key, lname in named.items():
        d[key + "_pose"] = poses[:, ln.index(lname)]
        d[key + "_link_name"] = np.array(lname)
    if settled:
        d["gripper_drive_target"] = np.array(settled, np.float32)
    env.close()
    save(f"fk_{robot}.npz", d)


# --------------------------------------------------------------------------------------------------------------
# random / sweep rollouts
# --------------------------------------------------------------------------------------------------------------
def sweep_actions(robot, ep, T=50):
    """Smooth open-loop joint-velocity sinusoids (normalised units), gripper fixed open."""
    rng = np.random.default_rng(1000 + ep)
    n_arm = 7 if robot == "panda" else 6
    t = np.arange(T)
    amp = rng.uniform(0.15, 0.3, n_arm)
    per = rng.uniform(25, 50, n_arm)  # steps
    phase = rng.uniform(0, 2 * np.pi, n_arm)
    arm = amp * np.sin(2 * np.pi * t[:, None] / per + phase)
    arm -= arm.mean(0)  # no net drift: the arm returns near its start and stays above the table
    grip = np.full((T, 1), 1.0 if robot == "panda" else 0.0)  # panda: +1 = open (0.04); xarm6: 0 = open
    return np.concatenate([arm, grip], 1).astype(np.float32)


def gen_rollouts(task, robot, kind):
    eps, seeds = [], []
    n_eps = 3 if kind == "random" else 2
    for ep in range(n_eps):
        seed = {"random": 100, "sweep": 200}[kind] + ep
        # a fresh env per episode: a reused env is not bit-identical after reset (stale contact data feeds the
        # reset observation's is_grasped, and PhysX carries solver/contact caches across episodes)
        env = make_env(task, robot, max_episode_steps=50)
        u = env.unwrapped
        obs, _ = env.reset(seed=seed)
        rec = Recorder(task)
        rec.begin(u, obs)
        if kind == "random":
            rng = np.random.default_rng(seed)
            lo, hi = u.action_space.low.reshape(-1), u.action_space.high.reshape(-1)
            acts = rng.uniform(lo, hi, (50, lo.shape[0])).astype(np.float32)
        else:
            acts = sweep_actions(robot, ep)
        for t in range(50):
            obs, rew, term, trunc, info = env.step(torch.as_tensor(acts[t])[None])
            rec.step(u, obs, acts[t], rew, term, trunc, info)
        e = rec.episode()
        if kind == "sweep":
            cube0 = e["actor__" + ("cubeA" if task == "StackCube-v1" else "cube")][:, :3]
            print(f"  sweep {task} {robot} ep{ep}: min tcp z {e['tcp_pose'][:, 2].min():.3f}, "
                  f"cube moved {np.abs(cube0 - cube0[0]).max():.2e}")
        eps.append(e)
        seeds.append(seed)
        if ep < n_eps - 1:
            env.close()
    meta = common_meta(u, task, robot)
    meta["seed"] = np.array(seeds, np.int64)
    meta["kind"] = np.array(kind)
    meta["max_episode_steps"] = np.int32(50)
    env.close()
    save(f"{TASK_SHORT[task]}_{robot}_{kind}.npz", stack_episodes(eps, meta))


# --------------------------------------------------------------------------------------------------------------
# motion-planned demos
# --------------------------------------------------------------------------------------------------------------
class ActionLog(gym.Wrapper):
    """Logs every action the planner sends (pd_joint_pos) so it can be converted afterwards."""

    def __init__(self, env):
        super().__init__(env)
        self.actions, self.success = [], []

    def reset(self, **kw):
        self.actions, self.success = [], []
        return self.env.reset(**kw)

    def step(self, action):
        self.actions.append(np.asarray(np1(action), np.float32))
        out = self.env.step(action)
        self.success.append(bool(np1(out[-1]["success"])))
        return out


class StepRecorder(gym.Wrapper):
    """Records every pd_joint_vel step ManiSkill's converter takes."""

    def __init__(self, env, task, minimal=False):
        super().__init__(env)
        self.rec = Recorder(task, minimal)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.rec.begin(self.env.unwrapped, obs)
        return obs, info

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(action)
        self.rec.step(self.env.unwrapped, obs, np.asarray(np1(action), np.float32), rew, term, trunc, info)
        return obs, rew, term, trunc, info


def planner_solutions(robot):
    if robot == "panda":
        from mani_skill.examples.motionplanning.panda import solutions as S
    else:
        from mani_skill.examples.motionplanning.xarm6 import solutions as S
    return {"PickCube-v1": S.solvePickCube, "PushCube-v1": S.solvePushCube, "StackCube-v1": S.solveStackCube}


@contextlib.contextmanager
def planner_limits(vel=None, acc=None):
    """ManiSkill's solutions build their planner with joint velocity / acceleration limits of 0.9 x mplib's
    (1 rad/s, 1 rad/s^2) and expose no argument for them; inside this block they use ``vel`` / ``acc`` instead
    (fractions of mplib's limits, so rad/s and rad/s^2). ``None`` keeps ManiSkill's 0.9."""
    from mani_skill.examples.motionplanning.base_motionplanner.motionplanner import BaseMotionPlanningSolver as B

    original = B.setup_planner

    def setup_planner(self):
        self.joint_vel_limits = self.joint_vel_limits if vel is None else vel
        self.joint_acc_limits = self.joint_acc_limits if acc is None else acc
        return original(self)

    B.setup_planner = setup_planner
    try:
        yield
    finally:
        B.setup_planner = original


def plan_and_convert(task, robot, seed, plan_env=None, max_episode_steps=1000, minimal=False, vel=None, acc=None,
                     within=None):
    """One reset seed: ManiSkill's planner solution in a ``pd_joint_pos`` env, converted to ``pd_joint_vel`` with
    ManiSkill's converter in fresh envs reset with the same seed, every ``pd_joint_vel`` step recorded.

    ``plan_env`` (an ``ActionLog``-wrapped ``pd_joint_pos`` env) may be reused across seeds; ``None`` makes a fresh
    one (then the episode depends on ``seed`` alone, see the fixtures README on reused envs). ``minimal`` records
    only what a demonstration file holds (``record_state``); ``vel`` / ``acc`` go to ``planner_limits``.
    Returns ``(status, ep, init_state, planner_T)``, status one of ``"ok"``, ``"planner_failed"`` (the planner
    gave up, raised, or did not reach success) and ``"conversion_failed"`` (no success after conversion);
    ``ep`` is ``Recorder.episode()`` (None unless the planner succeeded).

    ``within`` (a step count, or ``math.inf``): the episode must succeed within its first ``within`` steps and is
    cut after its last successful step among them (so all of it is kept when it fits and ends successful).
    Status ``"too_long"`` when success comes only later; a plan whose first success comes later than ``within``
    ``pd_joint_pos`` steps is then not even converted (ep None; the converter keeps or adds steps, never drops).
    """
    from mani_skill.trajectory.utils.actions.conversion import from_pd_joint_pos

    solve = planner_solutions(robot)[task]
    own = plan_env is None
    if own:
        plan_env = ActionLog(make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=max_episode_steps))
    try:
        try:
            with planner_limits(vel, acc):
                res = solve(plan_env, seed=seed, debug=False, vis=False)
        except Exception as e:  # planner failure
            print(f"  seed {seed}: planner error {e}", file=sys.stderr)
            res = -1
        reached = (any(plan_env.success) if within else bool(np1(res[-1]["success"]))) if res != -1 else False
        if not reached:
            return "planner_failed", None, None, len(plan_env.actions)
        if within and plan_env.success.index(True) + 1 > within:
            return "too_long", None, None, len(plan_env.actions)
        acts = np.stack(plan_env.actions)
    finally:
        if own:
            plan_env.close()
    # convert exactly as mani_skill.trajectory.replay_trajectory -c pd_joint_vel does (from_pd_joint_pos),
    # recording every pd_joint_vel step
    ori = make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=max_episode_steps)
    tgt = StepRecorder(make_env(task, robot, control_mode="pd_joint_vel", max_episode_steps=max_episode_steps), task,
                       minimal)
    ori.reset(seed=seed)
    tgt.reset(seed=seed)
    s_ori = ori.unwrapped.get_state()
    s_tgt = tgt.unwrapped.get_state()
    assert torch.allclose(s_ori, s_tgt), "reset states differ between control modes"
    init = np1(s_tgt).astype(np.float32)
    from_pd_joint_pos("pd_joint_vel", list(acts), ori, tgt)
    ep = tgt.rec.episode()
    ori.close()
    tgt.close()
    if within:
        ok = np.nonzero(ep["success"][: int(min(within, len(ep["success"])))])[0]
        if not len(ok):
            return ("too_long" if ep["success"].any() else "conversion_failed"), ep, init, len(acts)
        t = int(ok[-1]) + 1  # steps up to and including the last success within the limit
        ep = {k: v[: t + 1] if len(v) == len(ep["obs"]) else v[:t] for k, v in ep.items()}
        return "ok", ep, init, len(acts)
    return ("ok" if bool(ep["success"][-1]) else "conversion_failed"), ep, init, len(acts)


def gen_demos(task, robot, n_success=10, max_tries=40, time_budget=900, max_steps=400):
    plan_env = ActionLog(make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=1000))
    eps, seeds, plan_T, init_states = [], [], [], []
    tried = plan_ok = n_too_long = 0
    t0 = time.time()
    seed = 0
    while len(eps) < n_success and tried < max_tries and time.time() - t0 < time_budget:
        tried += 1
        seed += 1
        status, ep, init, n_plan = plan_and_convert(task, robot, seed, plan_env)
        if status == "planner_failed":
            print(f"  seed {seed}: planner failed")
            continue
        plan_ok += 1
        ok = status == "ok"
        print(f"  seed {seed}: planned {n_plan} steps -> pd_joint_vel {len(ep['actions'])} steps, "
              f"success {ok} (any {bool(ep['success'].any())})", flush=True)
        if not ok:
            continue
        if len(ep["actions"]) > max_steps:  # rare planner detours (up to 2000 steps) would bloat the padded file
            print(f"  seed {seed}: dropped, longer than {max_steps} steps")
            n_too_long += 1
            continue
        eps.append(ep)
        seeds.append(seed)
        plan_T.append(n_plan)
        init_states.append(init)
    meta = common_meta(make_env(task, robot).unwrapped, task, robot)
    meta.update(
        seed=np.array(seeds, np.int64),
        kind=np.array("demo"),
        planner_T=np.array(plan_T, np.int32),
        initial_state_flat=np.stack(init_states) if init_states else np.zeros((0,)),
        n_tried=np.int32(tried),
        n_planner_success=np.int32(plan_ok),
        n_dropped_too_long=np.int32(n_too_long),
        max_demo_steps=np.int32(max_steps),
        max_episode_steps=np.int32(1000),
    )
    plan_env.close()
    print(f"{task} {robot}: {len(eps)} successful converted demos of {tried} seeds ({plan_ok} planner successes, "
          f"{n_too_long} dropped as too long)")
    if eps:
        save(f"{TASK_SHORT[task]}_{robot}_demo.npz", stack_episodes(eps, meta))
    return len(eps), tried, plan_ok


# --------------------------------------------------------------------------------------------------------------
# constants
# --------------------------------------------------------------------------------------------------------------
def jsonable(x):
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, sapien.Pose):
        return {"p": jsonable(x.p), "q_wxyz": jsonable(x.q)}
    return x


def material_dict(m):
    return {"static_friction": m.static_friction, "dynamic_friction": m.dynamic_friction,
            "restitution": m.restitution}


def shape_dict(s):
    d = {"type": type(s).__name__, "local_pose": jsonable(s.local_pose),
         "material": material_dict(s.physical_material)}
    for attr in ("half_size", "radius", "half_length", "scale"):
        if hasattr(s, attr):
            d[attr] = jsonable(getattr(s, attr))
    if hasattr(s, "vertices"):
        v = np.asarray(s.vertices)
        d["n_vertices"] = int(v.shape[0])
        d["vertices_aabb"] = [v.min(0).tolist(), v.max(0).tolist()]
    try:
        d["collision_groups"] = list(s.collision_groups)
    except Exception:
        pass
    try:
        d["contact_offset"], d["rest_offset"] = s.contact_offset, s.rest_offset
        d["patch_radius"], d["min_patch_radius"] = s.patch_radius, s.min_patch_radius
    except Exception:
        pass
    return d


def body_dict(b):
    d = {"mass": b.mass, "inertia_diag": jsonable(b.inertia), "cmass_local_pose": jsonable(b.cmass_local_pose)}
    for attr in ("disable_gravity", "linear_damping", "angular_damping", "kinematic"):
        if hasattr(b, attr):
            d[attr] = jsonable(getattr(b, attr))
    d["collision_shapes"] = [shape_dict(s) for s in b.collision_shapes]
    return d


def gen_constants(robot):
    out = {"robot": robot, "robot_uids": ROBOTS[robot], "maniskill_version": mani_skill.__version__,
           "sapien_version": sapien.__version__}
    env = make_env("PickCube-v1", robot)
    env.reset(seed=0)
    u = env.unwrapped
    a = u.agent
    art = a.robot
    out["sim_freq"], out["control_freq"] = u.sim_freq, u.control_freq
    out["sim_config"] = jsonable(u.sim_config.dict()) if hasattr(u.sim_config, "dict") else str(u.sim_config)
    out["joint_names"] = joint_names(u)
    out["link_names"] = link_names(u)
    out["joint_limits"] = jsonable(np1(art.get_qlimits()))
    out["root_pose_after_reset"] = jsonable(np1(art.pose.raw_pose))
    out["keyframes"] = {k: {"qpos": jsonable(v.qpos), "pose": jsonable(v.pose)} for k, v in a.keyframes.items()}
    out["ee_link_name"] = a.ee_link_name
    out["balance_passive_force_note"] = ("ManiSkill's CombinedController default balance_passive_force=True is "
                                         "implemented on CPU by disabling gravity on every robot link")
    out["robot_links_gravity_disabled"] = [bool(link._objs[0].disable_gravity) for link in art.get_links()]
    # controllers
    ctrl = {}
    for uid, c in a.controller.controllers.items():
        cfg = c.config
        cd = {"class": type(c).__name__, "joint_names": [j.name for j in c.joints],
              "active_joint_indices": jsonable(c.active_joint_indices)}
        for f in ("lower", "upper", "stiffness", "damping", "force_limit", "friction", "normalize_action",
                  "use_delta", "use_target", "interpolate", "drive_mode", "mimic"):
            if hasattr(cfg, f):
                cd[f] = jsonable(getattr(cfg, f))
        cd["action_low"] = jsonable(c.single_action_space.low)
        cd["action_high"] = jsonable(c.single_action_space.high)
        if hasattr(c, "action_space_low"):
            cd["unnormalized_low"] = jsonable(c.action_space_low)
            cd["unnormalized_high"] = jsonable(c.action_space_high)
        ctrl[uid] = cd
    out["pd_joint_vel_controllers"] = ctrl
    out["action_space_low"] = jsonable(u.action_space.low)
    out["action_space_high"] = jsonable(u.action_space.high)
    # joints as PhysX reports them after the controller set the drives
    px_names = {id(link._objs[0]): link.name for link in art.get_links()}  # PhysX names are "scene-0-<robot>_<link>"

    def lname(link):
        return None if link is None else px_names.get(id(link), link.name)

    joints = {}
    for j in art.get_active_joints():
        pj = j._objs[0]
        joints[j.name] = {
            "type": pj.type, "stiffness": pj.stiffness, "damping": pj.damping, "force_limit": pj.force_limit,
            "friction": pj.friction, "armature": jsonable(pj.armature), "drive_mode": str(pj.drive_mode),
            "limits": jsonable(pj.limit), "parent_link": lname(pj.parent_link),
            "child_link": lname(pj.child_link), "pose_in_parent": jsonable(pj.pose_in_parent),
            "pose_in_child": jsonable(pj.pose_in_child),
        }
    out["active_joints"] = joints
    all_j = []
    for j in art.get_joints():
        pj = j._objs[0]
        all_j.append({"name": j.name, "type": pj.type, "parent_link": lname(pj.parent_link),
                      "child_link": lname(pj.child_link), "pose_in_parent": jsonable(pj.pose_in_parent),
                      "pose_in_child": jsonable(pj.pose_in_child)})
    out["all_joints"] = all_j
    out["links"] = {link.name: body_dict(link._objs[0]) for link in art.get_links()}
    out["articulation_solver"] = {}
    pa = art._objs[0]
    for attr in ("sleep_threshold", "solver_position_iterations", "solver_velocity_iterations"):
        if hasattr(pa, attr):
            out["articulation_solver"][attr] = jsonable(getattr(pa, attr))
    if robot == "xarm6":
        out["robotiq_closed_loop_note"] = ("the inner finger pad is tied to the inner knuckle by two PhysX drives "
                                           "(scene.create_drive) with all linear limits 0, created in "
                                           "XArm6Robotiq._after_loading_articulation; see the p_f/p_p offsets there")
    env.close()
    # task objects
    tasks = {}
    for task in TASKS:
        env = make_env(task, robot)
        env.reset(seed=0)
        u = env.unwrapped
        td = {"obs_dim": int(env.observation_space.shape[-1]), "action_dim": int(u.action_space.shape[-1])}
        for name, actor in u.scene.actors.items():
            ad = {"body_type": actor.px_body_type}
            comp = actor._objs[0].find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
            if comp is not None:
                ad["collision_shapes"] = [shape_dict(s) for s in comp.collision_shapes]
                if hasattr(comp, "mass"):
                    ad.update({"mass": comp.mass, "inertia_diag": jsonable(comp.inertia),
                               "cmass_local_pose": jsonable(comp.cmass_local_pose)})
                for attr in ("linear_damping", "angular_damping", "disable_gravity"):
                    if hasattr(comp, attr):
                        ad[attr] = jsonable(getattr(comp, attr))
            ad["pose_after_reset_seed0"] = jsonable(np1(actor.pose.raw_pose))
            td["actor__" + name] = ad
        for attr in ("cube_half_size", "goal_thresh", "goal_radius", "cube_spawn_half_size", "cube_spawn_center",
                     "max_goal_height", "robot_init_qpos_noise"):
            if hasattr(u, attr):
                td[attr] = jsonable(getattr(u, attr))
        td["reward_normalizer"] = {"PickCube-v1": 5, "PushCube-v1": 4, "StackCube-v1": 8}[task]
        tasks[task] = td
        env.close()
    out["tasks"] = tasks
    try:
        m = u.scene.px.default_physical_material if hasattr(u.scene.px, "default_physical_material") else None
        out["default_material"] = (material_dict(m) if m is not None
                                   else jsonable(u.sim_config.default_materials_config.dict()))
    except Exception:
        out["default_material"] = jsonable(u.sim_config.default_materials_config.dict())
    FIXTURES.mkdir(parents=True, exist_ok=True)
    path = FIXTURES / f"constants_{robot}.json"
    path.write_text(json.dumps(out, indent=1, default=str))
    print(f"wrote {path.relative_to(REPO)}")


# --------------------------------------------------------------------------------------------------------------
# verify: replay every rollout fixture's actions from its reset seed and compare with what was stored
# --------------------------------------------------------------------------------------------------------------
def verify(robot):
    worst = 0.0
    for path in sorted(FIXTURES.glob(f"*_{robot}_*.npz")):
        d = np.load(path)
        task = str(d["task"])
        err = 0.0
        for e in range(len(d["T"])):
            env = make_env(task, robot, max_episode_steps=int(d["max_episode_steps"]))  # fresh, as recorded
            obs, _ = env.reset(seed=int(d["seed"][e]))
            err = max(err, float(np.abs(np1(obs) - d["obs"][e, 0]).max()))
            for t in range(int(d["T"][e])):
                obs, rew, *_ = env.step(torch.as_tensor(d["actions"][e, t])[None])
                err = max(err, float(np.abs(np1(obs) - d["obs"][e, t + 1]).max()))
                r, r0 = float(np1(rew)), float(d["reward_normalized"][e, t])
                if not (r == r0 or (np.isnan(r) and np.isnan(r0))):  # xarm6 StackCube rewards can be -inf
                    err = max(err, abs(r - r0) if np.isfinite(r - r0) else np.inf)
            env.close()
        print(f"{path.name}: max |replay - stored| over obs and reward = {err:.3g}", flush=True)
        worst = max(worst, err)
    return worst


# --------------------------------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["fk", "rollouts", "demos", "constants", "all", "verify"])
    ap.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=list(ROBOTS))
    ap.add_argument("--tasks", nargs="+", default=TASKS, choices=TASKS)
    ap.add_argument("--kinds", nargs="+", default=["random", "sweep"], choices=["random", "sweep"])
    ap.add_argument("--n-demos", type=int, default=10)
    ap.add_argument("--max-tries", type=int, default=40)
    ap.add_argument("--max-demo-steps", type=int, default=400)
    args = ap.parse_args(argv)
    for robot in args.robots:
        if args.what == "verify":
            verify(robot)
        if args.what in ("constants", "all"):
            gen_constants(robot)
        if args.what in ("fk", "all"):
            gen_fk(robot)
        if args.what in ("rollouts", "all"):
            for task in args.tasks:
                for kind in args.kinds:
                    gen_rollouts(task, robot, kind)
        if args.what in ("demos", "all"):
            for task in args.tasks:
                gen_demos(task, robot, n_success=args.n_demos, max_tries=args.max_tries,
                          max_steps=args.max_demo_steps)


if __name__ == "__main__":
    sys.exit(main())
