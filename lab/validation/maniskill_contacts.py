"""PhysX's contacts on the cube in a held-out xArm6 demo, replayed in ManiSkill 3.0.1 itself
(lab/notes/xarm6_gripper.md, *What presses PushCube's cube into the table*): the counterpart of ``trace_contacts`` on
the reference side.  Runs under the ManiSkill interpreter, like ``generate_holdout.py``:

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python lab/validation/maniskill_contacts.py \
        --task PushCube --demo 22 --steps 22:31

The demo's actions are replayed from its reset seed (bit-for-bit the recorded episode: ``add_tracks`` checks the
same replay against the stored joint positions).  After each control step in the window: the cube's height and x,
and per PhysX contact pair on the cube (last physics substep) its point count, smallest separation (negative:
penetration) and force (the points' impulses over the 0.01 s substep).  ``--body table-workspace`` lists the
pairs on that body instead, with the Robotiq's four-bar opening and outer knuckles (*Pads jammed on the table*); ``--set
holdout2`` replays the third set's demos.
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
from linkage_offsets import SIDES  # noqa: E402  (numpy only: importable under the ManiSkill interpreter)
from sets import HELD_OUT, HELD_OUT_SETS  # noqa: E402  (no dependencies: importable here)

SIM_DT = 0.01


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PushCube", choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--demo", type=int, required=True)
    p.add_argument("--steps", required=True, metavar="LO:HI", help="report after control steps LO .. HI-1")
    p.add_argument("--min-force", type=float, default=0.05, help="leave out pairs below this force (N)")
    p.add_argument("--set", default="holdout", choices=HELD_OUT, help="the held-out demo set")
    p.add_argument(
        "--body",
        default="",
        help="list the contacts on this body instead of the cube's "
        "(e.g. table-workspace); each line also gives the Robotiq's loop opening and outer knuckles",
    )
    a = p.parse_args(argv)
    with np.load(HELD_OUT_SETS[a.set] / f"{a.task}_xarm6_demo.npz", allow_pickle=False) as f:
        d = {k: f[k] for k in ("seed", "T", "actions", "max_episode_steps")}
    try:
        lo, hi = (int(x) for x in a.steps.split(":"))
    except ValueError:
        p.error(f"--steps takes LO:HI, got {a.steps!r}")
    if not 0 <= a.demo < len(d["T"]) or not 0 <= lo < hi <= int(d["T"][a.demo]):
        p.error(f"demo {a.demo}, steps {lo}:{hi}: outside the held-out {a.task} set")
    cube_name = "cubeA" if a.task == "StackCube" else "cube"
    env = G.make_env(f"{a.task}-v1", "xarm6", max_episode_steps=int(d["max_episode_steps"]))
    env.reset(seed=int(d["seed"][a.demo]))
    u = env.unwrapped
    cube = u.scene.actors[cube_name]
    physx = u.scene.sub_scenes[0]
    target = a.body or cube_name
    robot = u.agent.robot
    bodies = set(u.scene.actors) | {link.name for link in robot.get_links()}
    if target not in bodies:
        p.error(f"--body {target!r}: the {a.task} scene has no such actor or link (one of {sorted(bodies)})")
    joint = {j.name: i for i, j in enumerate(robot.get_active_joints())}
    for t in range(hi):
        env.step(torch.as_tensor(d["actions"][a.demo, t])[None])
        if t < lo:
            continue
        pos = G.np1(cube.pose.p)
        rows = []
        for c in physx.get_contacts():
            names = [b.entity.name.removeprefix("scene-0_") for b in c.bodies]
            if target not in names or not c.points:
                continue
            force = sum(float(np.linalg.norm(q.impulse)) for q in c.points) / SIM_DT
            if force >= a.min_force:
                sep = min(q.separation for q in c.points)
                rows.append(f"{names[0]}-{names[1]} n={len(c.points)} sep={1000 * sep:.2f}mm F={force:.1f}N")
        loop = ""
        if a.body:  # the four-bar's opening (inner finger + outer knuckle: 0 on the manifold) and the knuckles
            q = G.np1(robot.get_qpos())
            loop = (
                " ".join(
                    f"{o.split('_')[0]} loop {q[joint[i]] + q[joint[o]]:+.3f} knuckle {q[joint[o]]:.3f}"
                    for o, i in SIDES
                )
                + " "
            )
        print(
            f"t={t} {cube_name} z={1000 * pos[2]:.1f}mm x={1000 * pos[0]:.1f}mm {loop}| " + "; ".join(rows), flush=True
        )
    env.close()


if __name__ == "__main__":
    main()
