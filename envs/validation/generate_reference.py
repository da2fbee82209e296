"""Generate ground-truth reference fixtures from real ManiSkill 3.0.1 (SAPIEN 3.0.3, CPU PhysX).

The MJX ports under ``envs/`` are validated against these fixtures in CI, where ManiSkill is not installed.
This script is built from three modules: ``maniskill_record.py`` (the env, and what is recorded per state and
step), ``maniskill_planner.py`` (motion-planned demos, ``plan_and_convert``, also what ``plan_demos.py``, the
worker of ``rdrl demos --motion-planning``, runs) and ``maniskill_constants.py``. They and the other scripts of
this folder that import it (``import generate_reference as G``) import ManiSkill, so they run under the separate
ManiSkill venv:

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
import sys

# maniskill_record first: it points MS_ASSET_DIR at the shared assets before ManiSkill is imported
# isort: off
from maniskill_record import (  # noqa: F401  (REPO, TASK_SHORT, goal_pos, Recorder: used by the scripts as G.<name>)
    FIXTURES,
    REPO,
    ROBOTS,
    TASK_SHORT,
    TASKS,
    Recorder,
    common_meta,
    goal_pos,
    joint_names,
    link_names,
    make_env,
    mani_skill,
    np,
    np1,
    pose7,
    sapien,
    save,
    stack_episodes,
    torch,
)
from maniskill_constants import gen_constants
from maniskill_planner import gen_demos, plan_and_convert  # noqa: F401  (plan_and_convert: G.plan_and_convert)
# isort: on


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
        "panda": {
            "tcp": "panda_hand_tcp",
            "hand": "panda_hand",
            "left_finger": "panda_leftfinger",
            "right_finger": "panda_rightfinger",
            "left_finger_pad": "panda_leftfinger_pad",
            "right_finger_pad": "panda_rightfinger_pad",
        },
        "xarm6": {
            "tcp": "eef",
            "hand": "robotiq_arg2f_base_link",
            "left_finger": "left_inner_finger_pad",
            "right_finger": "right_inner_finger_pad",
            "left_inner_finger": "left_inner_finger",
            "right_inner_finger": "right_inner_finger",
            "link6": "link6",
        },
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
            print(
                f"  sweep {task} {robot} ep{ep}: min tcp z {e['tcp_pose'][:, 2].min():.3f}, "
                f"cube moved {np.abs(cube0 - cube0[0]).max():.2e}"
            )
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
                gen_demos(task, robot, n_success=args.n_demos, max_tries=args.max_tries, max_steps=args.max_demo_steps)


if __name__ == "__main__":
    sys.exit(main())
