"""Probe of ManiSkill's held-cube arm drift (lab/notes/xarm6_gripper.md, *The drift follows the squeeze*): replays one
held-out xArm6 demo in CPU PhysX from its seed, changes one property of the scene at a chosen step, and reports how far
the arm's joint velocities then leave their ``pd_joint_vel`` command while the gripper holds the cube.

It answers "what in PhysX's scene does the drift depend on?" without touching the MJX port: the cube's mass,
inertia, gravity and damping, the joints' friction, and the gripper drive's force limit (the squeeze).

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python lab/validation/probe_grasp_drift.py \
        --task StackCube --episode 10 --change grip_force_x10

Run it under the ManiSkill venv (see ``generate_reference.py``).  The command velocities are recomputed here from
the actions with ManiSkill's own controller limits, so the MJX package is not needed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the package's ManiSkill recorder (envs/validation/generate_reference.py) and this folder's modules, by path: the
# ManiSkill interpreter does not have the project installed
sys.path[:0] = [str(HERE.parents[1] / "envs" / "validation"), str(HERE)]

import generate_reference as G  # noqa: E402  (sets MS_ASSET_DIR, imports ManiSkill)
import numpy as np  # noqa: E402
import torch  # noqa: E402

FINGERS = ("left_outer_knuckle_joint", "right_outer_knuckle_joint")


def _scale_body(body, mass=1.0, inertia=1.0):
    body.mass = body.mass * mass
    body.inertia = body.inertia * inertia


def _set_friction(joints, names, value):
    for n in names:
        joints[n].set_friction(value)


# name -> what it does to (cube body, {joint name: joint}, agent); each changes one thing
CHANGES = {
    "none": lambda b, j, a: None,
    "cube_no_gravity": lambda b, j, a: setattr(b, "disable_gravity", True),
    "cube_mass_x10": lambda b, j, a: _scale_body(b, mass=10, inertia=10),
    "cube_mass_x0.1": lambda b, j, a: _scale_body(b, mass=0.1, inertia=0.1),
    "cube_inertia_x100": lambda b, j, a: _scale_body(b, inertia=100),
    "cube_inertia_x0.01": lambda b, j, a: _scale_body(b, inertia=0.01),
    "cube_angular_damping_10": lambda b, j, a: setattr(b, "angular_damping", 10.0),
    "finger_friction_0": lambda b, j, a: _set_friction(j, FINGERS, 0.0),
    "all_joint_friction_0": lambda b, j, a: _set_friction(j, list(j), 0.0),
    "grip_force_x10": lambda b, j, a: [j[n].set_drive_properties(1e5, 2000, 1.0) for n in FINGERS],
    "grip_force_x0.2": lambda b, j, a: [j[n].set_drive_properties(1e5, 2000, 0.02) for n in FINGERS],
}


def command_velocities(u, actions):
    """The arm's joint-velocity targets of normalised ``pd_joint_vel`` actions (ManiSkill maps [-1, 1] onto the
    arm controller's [lower, upper])."""
    arm = u.agent.controller.controllers["arm"].config
    lo, hi = float(np.min(arm.lower)), float(np.max(arm.upper))
    return lo + (np.clip(actions[..., :6], -1, 1) + 1) / 2 * (hi - lo)


def probe(task, episode, change, at_step=200, until_step=262, cube="cubeA"):
    d = dict(np.load(HERE.parents[1] / "envs" / "validation" / "holdout" / f"{task}_xarm6_demo.npz"))
    if change not in CHANGES:
        raise SystemExit(f"unknown --change {change!r}; pick one of {', '.join(CHANGES)}")
    T = int(d["T"][episode])
    until_step = min(until_step, T)
    if not at_step < until_step:
        raise SystemExit(f"episode {episode} has {T} steps: --at-step must be below {until_step}")
    env = G.make_env(f"{task}-v1", "xarm6", max_episode_steps=int(d["max_episode_steps"]))
    env.reset(seed=int(d["seed"][episode]))
    u = env.unwrapped
    cube_actor = u.scene.actors[cube if cube in u.scene.actors else "cube"]
    v_cmd = command_velocities(u, d["actions"][episode])
    dev = []
    for t in range(until_step):
        if t == at_step:
            CHANGES[change](cube_actor._bodies[0], {j.name: j for j in u.agent.robot.active_joints}, u.agent)
        q0 = G.np1(u.agent.robot.get_qpos())[:6]
        env.step(torch.as_tensor(d["actions"][episode, t])[None])
        q1 = G.np1(u.agent.robot.get_qpos())[:6]
        if t >= at_step + 5:  # past the change's own transient
            dev.append((q1 - q0) / u.control_timestep - v_cmd[t])
    dev = np.array(dev)
    held = bool(u.agent.is_grasping(cube_actor)[0])
    env.close()
    return {
        "change": change,
        "mean_dev_rad_s": [round(float(x), 5) for x in dev.mean(0)],
        "max_abs_dev_rad_s": [round(float(x), 5) for x in np.abs(dev).max(0)],
        "still_grasped": held,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="StackCube", choices=["PickCube", "StackCube"])
    p.add_argument("--episode", type=int, default=10)
    p.add_argument("--change", nargs="+", default=["none"], help=f"one or more of: {', '.join(CHANGES)}")
    p.add_argument("--at-step", type=int, default=200, help="control step at which the change is made")
    p.add_argument("--until-step", type=int, default=262)
    a = p.parse_args(argv)
    for c in a.change:
        r = probe(a.task, a.episode, c, a.at_step, a.until_step)
        print(
            f"{c:>24}: mean (v - v_cmd) per arm joint {r['mean_dev_rad_s']} rad/s, worst "
            f"{r['max_abs_dev_rad_s']}, still grasped: {r['still_grasped']}",
            flush=True,
        )


if __name__ == "__main__":
    main()
