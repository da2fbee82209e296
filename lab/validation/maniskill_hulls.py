"""The collision shapes PhysX uses for the xArm6 + Robotiq in ManiSkill 3.0.1 (lab/notes/xarm6_gripper.md,
*Finger shapes fitted to PhysX's hulls*): every link's convex hull (or box) in its link frame, written for
``collision_fit`` to compare with the MJX primitives.  Runs under the ManiSkill interpreter, like
``maniskill_contacts.py``:

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python lab/validation/maniskill_hulls.py \
        --out runs/xarm6_hulls.npz

The vertices are read off the live SAPIEN shapes (``get_vertices() * get_scale()``), so they are the hulls PhysX
collides with, in the frame SAPIEN loaded them in (the meshes' COLLADA files as they are, not the rotated
``.convex.stl`` caches beside them).  The output is derived from ManiSkill's assets: keep it under ``runs/``
(ignored), never commit it.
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


def link_shapes(robot) -> dict:
    """``{link: vertices [N, 3]}`` for convex-mesh shapes and ``{link + ':box': half_size [3]}`` for boxes, in the
    link frame; a shape with a non-identity local pose is an error (none has one in 3.0.1)."""
    out = {}
    for link in robot.get_links():
        for comp in link._objs[0].entity.components:
            for s in getattr(comp, "collision_shapes", ()):
                pose = s.local_pose
                if np.abs(np.asarray(pose.p)).max() > 0 or np.abs(np.asarray(pose.q) - [1, 0, 0, 0]).max() > 0:
                    raise SystemExit(f"{link.name}: a collision shape with local pose {pose} (not handled)")
                if hasattr(s, "get_vertices"):
                    out[link.name] = np.asarray(s.get_vertices() * s.get_scale(), np.float64)
                elif hasattr(s, "half_size"):
                    out[link.name + ":box"] = np.asarray(s.half_size, np.float64)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("runs/xarm6_hulls.npz"))
    a = p.parse_args(argv)
    env = G.make_env("PickCube-v1", "xarm6")
    env.reset(seed=0)
    shapes = link_shapes(env.unwrapped.agent.robot)
    env.close()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(a.out, **shapes)
    for k, v in shapes.items():
        desc = (
            f"box half {np.round(v, 4)}"
            if k.endswith(":box")
            else f"{len(v)} vertices, {np.round(v.min(0), 4)} .. {np.round(v.max(0), 4)}"
        )
        print(f"{k}: {desc}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
