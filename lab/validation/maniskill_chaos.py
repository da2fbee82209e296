"""How chaotic is an open-loop replay in ManiSkill itself?  The held-out xArm6 demos replayed in ManiSkill 3.0.1
(CPU PhysX) from their reset seeds with every initial robot joint angle moved by N(0, scale) rad, the same
perturbation ``what_if --perturb`` applies to the MJX replays (the same draws: seed k's generator, one row of
ManiSkill-ordered joints per demo in turn) (lab/notes/xarm6_gripper.md, *PhysX loses its own PushCube demos*).
If PhysX keeps its own demos' outcomes under such changes, the MJX replay's spread is a fidelity gap; if PhysX
loses them too, the gate on open-loop replay measures chaos as much as fidelity.  Runs under the ManiSkill
interpreter, like ``generate_holdout.py``:

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python lab/validation/maniskill_chaos.py \
        --task PushCube --perturb 4

Prints, per replay, the successes at the end and at any step, and the cube's final distance from where the
recorded episode left it; ``--out FILE.json`` keeps the per-demo outcomes.  ``--pad-friction MU`` replays with
the Robotiq pads' friction coefficient set to MU after the reset (ManiSkill's is 2.0; PhysX averages it with the
table's 0.3): the PhysX side of the pad-table friction what-if (lab/notes/xarm6_gripper.md, *A yielding loop*).
``--position-iterations N`` replays with the robot's and the cubes' TGS position iterations set to N after the reset
(ManiSkill's 15; PhysX solves an island with the largest count among its bodies): how much of PhysX's behaviour is its
unconverged solve.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the package's ManiSkill recorder (envs/validation/generate_reference.py) and this folder's modules, by path: the
# ManiSkill interpreter does not have the project installed
sys.path[:0] = [str(HERE.parents[1] / "envs" / "validation"), str(HERE)]

import generate_reference as G  # noqa: E402  (sets MS_ASSET_DIR, imports ManiSkill)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from linkage_offsets import loop_offsets  # noqa: E402  (numpy only: importable here)
from sets import HELD_OUT, HELD_OUT_SETS  # noqa: E402  (no dependencies: importable here)


def set_pad_friction(robot, mu: float) -> int:
    """Sets the static and dynamic friction of every pad link's collision shapes; returns how many were set."""
    n = 0
    for link in robot._objs[0].links:
        if link.name.endswith("inner_finger_pad"):
            for shape in link.collision_shapes:
                shape.physical_material.set_static_friction(mu)
                shape.physical_material.set_dynamic_friction(mu)
                n += 1
    return n


def set_position_iterations(u, n: int) -> int:
    """Sets the TGS position iterations of the robot articulation and of every dynamic actor (the cubes) to n;
    returns how many bodies were set."""
    import sapien

    u.agent.robot._objs[0].set_solver_position_iterations(n)
    count = 1
    for actor in u.scene.actors.values():
        for obj in actor._objs:
            body = obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            if body is not None and not body.kinematic:
                body.set_solver_position_iterations(n)
                count += 1
    return count


def replay(task, d, e, noise, pad_friction=None, position_iterations=None):
    """One demo's actions from its reset seed, the robot's initial qpos moved by ``noise`` (None: unmoved), the
    pads' friction set to ``pad_friction`` (None: ManiSkill's), the solver's position iterations to
    ``position_iterations`` (None: ManiSkill's 15): (success at the end, success at any step, the first cube's
    final position, the goal's position, the largest four-bar loop opening in rad)."""
    env = G.make_env(f"{task}-v1", "xarm6", max_episode_steps=int(d["max_episode_steps"]))
    env.reset(seed=int(d["seed"][e]))
    u = env.unwrapped
    robot = u.agent.robot
    if pad_friction is not None and set_pad_friction(robot, pad_friction) != 2:
        raise RuntimeError("expected two Robotiq pad shapes to set the friction of")
    if position_iterations is not None and set_position_iterations(u, position_iterations) < 2:
        raise RuntimeError("expected the robot and at least one cube to set the position iterations of")
    if noise is not None:
        q = robot.get_qpos()
        robot.set_qpos(q + torch.as_tensor(noise, dtype=q.dtype)[None])
        robot.set_qvel(torch.zeros_like(q))
    ever = False
    info = {}
    qpos = []  # after each step, for the four-bar's largest opening (linkage_offsets' measure)
    for t in range(int(d["T"][e])):
        _, _, _, _, info = env.step(torch.as_tensor(d["actions"][e, t])[None])
        ever = ever or bool(G.np1(info["success"]))
        qpos.append(G.np1(robot.get_qpos()))
    loop_open = loop_offsets(np.array(qpos)[None], [j.name for j in robot.get_active_joints()], [len(qpos) - 1])[0]
    cube = "cubeA" if task == "StackCube" else "cube"
    pos = G.np1(u.scene.actors[cube].pose.p).astype(float)
    goal = G.goal_pos(f"{task}-v1", u)  # None for StackCube, whose goal is the other cube
    goal = np.full(3, np.nan) if goal is None else goal.astype(float)
    env.close()
    return bool(G.np1(info["success"])), ever, pos, goal, loop_open


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PushCube", choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--perturb", type=int, default=4, metavar="K", help="perturbed replays (seeds 0..K-1)")
    p.add_argument("--scale", type=float, default=1e-6, help="std of the initial joint-angle change (rad)")
    p.add_argument("--out", type=Path, help="write the per-demo outcomes here (JSON)")
    p.add_argument(
        "--set",
        default="holdout",
        choices=HELD_OUT,
        help="the held-out set whose demos are replayed (default %(default)s)",
    )
    p.add_argument(
        "--pad-friction",
        type=float,
        default=None,
        metavar="MU",
        help="the pads' friction coefficient for these replays (default: ManiSkill's, 2.0)",
    )
    p.add_argument(
        "--position-iterations",
        type=int,
        default=None,
        metavar="N",
        help="the robot's and the cubes' TGS position iterations (default: ManiSkill's, 15)",
    )
    a = p.parse_args(argv)
    if a.perturb < 0 or not a.scale >= 0:
        p.error("--perturb takes a count >= 0 and --scale a size >= 0")
    if a.pad_friction is not None and not a.pad_friction >= 0:
        p.error("--pad-friction takes a coefficient >= 0")
    if a.position_iterations is not None and not 1 <= a.position_iterations <= 255:
        p.error("--position-iterations takes a count in 1..255 (PhysX's range)")
    with np.load(HELD_OUT_SETS[a.set] / f"{a.task}_xarm6_demo.npz", allow_pickle=False) as f:
        d = {k: f[k] for k in f.files}
    E = len(d["T"])
    nq = d["qpos"].shape[-1]
    cube = [k for k in d if k.startswith("track__cube")][0]
    rec_end = np.array([d[cube][e, int(d["T"][e]), :3] for e in range(E)])
    reports = []
    for seed in [None, *range(a.perturb)]:
        rng = None if seed is None else np.random.default_rng(seed)
        t0 = time.time()
        rows = [
            replay(
                a.task,
                d,
                e,
                None if rng is None else a.scale * rng.standard_normal(nq),
                a.pad_friction,
                a.position_iterations,
            )
            for e in range(E)
        ]
        end, ever, pos, goal, loop = (np.array(x) for x in zip(*rows))
        dist_mm = 1000 * np.linalg.norm(pos - rec_end, axis=1)
        tag = "unperturbed" if seed is None else f"perturbed (seed {seed}, {a.scale:g} rad)"
        tag += "" if a.pad_friction is None else f", pad friction {a.pad_friction:g}"
        tag += "" if a.position_iterations is None else f", {a.position_iterations} position iterations"
        print(
            f"{a.task} ManiSkill replay {tag}: success at the end {end.sum()}/{E}, at some step {ever.sum()}/{E}; "
            f"cube's final distance from the recording median {np.median(dist_mm):.2f} mm, "
            f"max {dist_mm.max():.2f} mm; four-bar opening median {np.median(loop):.2f} rad, max {loop.max():.2f} "
            f"({time.time() - t0:.0f} s)",
            flush=True,
        )
        reports.append(
            {
                "seed": seed,
                "scale": 0.0 if seed is None else a.scale,
                "pad_friction": a.pad_friction,
                "position_iterations": a.position_iterations,
                "success_end": end.tolist(),
                "success_any": ever.tolist(),
                "cube_final_dist_mm": dist_mm.round(3).tolist(),
                "cube_final_xyz": pos.round(5).tolist(),
                "goal_xyz": goal.round(5).tolist(),
                "loop_open_max_rad": loop.round(4).tolist(),
            }
        )
    if a.out:
        a.out.write_text(json.dumps({"task": a.task, "robot": "xarm6", "replays": reports}, indent=1))


if __name__ == "__main__":
    main()
