"""How far the Robotiq's four-bar loops leave their parallelogram, in ManiSkill's recordings and in MJX replays.

    python -m lab.validation.linkage_offsets --task PushCube --set holdout2 [--replay] [--physics ...]

On the constraint manifold each side's inner finger joint is minus its outer knuckle (``envs/robots/xarm6.py``,
"Four-bar loops"), so ``|inner_finger + outer_knuckle|`` is the angle by which the loop is open. ManiSkill closes
each loop with a PhysX D6 joint solved iteratively, which opens under load: in every xArm6 PushCube demo of all
three validation sets it opens by 0.2-0.65 rad once the closed pads are pressed onto the table, where MJX projects
both sides back onto the manifold every substep (lab/notes/xarm6_gripper.md, *Pads jammed on the table*).
Reset noise alone (N(0, 0.02) on each joint) opens it by < 0.1 rad.
"""

from __future__ import annotations

import argparse

import numpy as np

SIDES = (
    ("left_outer_knuckle_joint", "left_inner_finger_joint"),
    ("right_outer_knuckle_joint", "right_inner_finger_joint"),
)


def loop_offsets(qpos: np.ndarray, joint_names, T) -> np.ndarray:
    """Per episode, the largest loop opening over its steps 0..T[e] and both sides (rad).

    ``qpos`` [E, T+1, n] in the order of ``joint_names`` (ManiSkill's; NaN padding past T[e] is ignored). A
    robot without these joints (the Panda) raises ``ValueError``."""
    names = [str(n) for n in joint_names]
    missing = [j for side in SIDES for j in side if j not in names]
    if missing:
        raise ValueError(f"no Robotiq four-bar joints {missing} among {names}")
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 3 or qpos.shape[-1] != len(names) or len(T) != qpos.shape[0]:
        raise ValueError(f"qpos {qpos.shape}: want [E={len(T)}, T+1, {len(names)}]")
    out = np.zeros(qpos.shape[0])
    for e, n in enumerate(np.asarray(T, dtype=int)):
        q = qpos[e, : n + 1]
        out[e] = max(np.abs(q[:, names.index(o)] + q[:, names.index(i)]).max() for o, i in SIDES)
    return out


def main(argv=None):
    from envs.tasks import scene
    from envs.validation import parity
    from lab.validation.sets import DEMO_SETS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PushCube", choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--set", default="holdout2", choices=sorted(DEMO_SETS))
    p.add_argument("--replay", action="store_true", help="also replay the demos in MJX (a minute or more)")
    p.add_argument("--physics", default="", metavar="NAME=VALUE,...", help="MJX physics for --replay")
    a = p.parse_args(argv)
    root = DEMO_SETS[a.set]
    fx = parity.load(a.task, "xarm6", "demo", root)
    ms = loop_offsets(fx["qpos"], fx["joint_names"], fx["T"])
    print(f"{a.task} ({a.set}) ManiSkill loop opening (rad), per demo: {np.round(ms, 2).tolist()}")
    if a.replay:
        opts = {"physics": scene.parse_physics(a.physics)} if a.physics else {}
        r = parity.Runner(a.task, "xarm6", fixtures=root, **opts)
        _, q, succ, _ = r.replay("demo")
        mj = loop_offsets(q, fx["joint_names"], fx["T"])
        end = [bool(succ[e, int(t) - 1] > 0.5) for e, t in enumerate(fx["T"])]
        print(f"{a.task} ({a.set}) MJX loop opening (rad), per demo:       {np.round(mj, 2).tolist()}")
        print(f"MJX success at the end: {sum(end)} of {len(end)}")


if __name__ == "__main__":
    main()
