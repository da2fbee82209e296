"""One MJX control step from every recorded ManiSkill state, against ManiSkill's own one step
(lab/notes/xarm6_gripper.md, *The gripper's one-step response*).  The ManiSkill side comes from
``one_step_maniskill.py`` (``orig``: the recorded action, ``hold``: the arm held at its velocity, ``zero``: the arm
stopped); without that file only ``orig`` is compared, against the recording itself (its next state is ManiSkill's
one step).

    python -m envs.validation.one_step --task PickCube --kind random [--maniskill runs/one_step_PickCube_random.npz]

Prints, per arm command, the worst gripper and arm joint errors after one step and the steps whose gripper error
exceeds ``--tol``, with the gripper's state there.
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from envs.validation import parity
from envs.validation.arm_commands import MODES, arm_command


def one_step(runner: parity.Runner, fx, e: int, actions: np.ndarray) -> np.ndarray:
    """MJX robot qpos [T, dof] (ManiSkill's order) after one control step from each recorded state of episode
    ``e`` under ``actions`` [T, A], in batches of ``parity.BATCH`` states."""
    env, T = runner.env, len(actions)
    out = []
    for lo in range(0, T, parity.BATCH):
        ts = np.arange(lo, min(lo + parity.BATCH, T))
        sd = jax.tree.map(lambda x: parity._pad(np.asarray(x)[e, ts]), parity.state_dicts(fx, env))
        s, _ = runner.from_ms(sd, np.zeros(parity.BATCH, np.float32))
        s = runner.step(s, jnp.asarray(parity._pad(actions[ts])))
        out.append(np.asarray(s.obs[:, : env.robot.nq])[: len(ts)])
    return np.concatenate(out)


def errors(runner: parity.Runner, fx, maniskill=None, modes=MODES):
    """{mode: (MJX - ManiSkill qpos after one step [E, T, dof])}; ``maniskill``: ``one_step_maniskill``'s arrays,
    or None for ``orig`` against the recording."""
    n_arm = runner.env.robot.arm_dofs
    out = {}
    for m in modes if maniskill is not None else ("orig",):
        errs = []
        for e in range(fx["actions"].shape[0]):
            T = int(fx["T"][e])
            acts = arm_command(m, np.nan_to_num(fx["actions"][e, :T]), fx["qvel"][e, :T], n_arm)
            ref = fx["qpos"][e, 1 : T + 1] if maniskill is None else maniskill[f"{m}{e}"]
            errs.append(one_step(runner, fx, e, acts) - ref)
        out[m] = errs
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PickCube", choices=("PickCube", "PushCube", "StackCube"))
    p.add_argument("--kind", default="random")
    p.add_argument("--set", default="fixtures", choices=("fixtures", "holdout"))
    p.add_argument("--maniskill", type=pathlib.Path, default=None, help="one_step_maniskill.py's file")
    p.add_argument("--tol", type=float, default=0.05, help="gripper error (rad) that lists a step")
    args = p.parse_args(argv)
    root = parity.FIXTURES if args.set == "fixtures" else parity.HOLDOUT
    runner = parity.Runner(args.task, "xarm6", fixtures=root)
    fx = parity.load(args.task, "xarm6", args.kind, root)
    ms = None if args.maniskill is None else dict(np.load(args.maniskill))
    n_arm = runner.env.robot.arm_dofs
    for m, errs in errors(runner, fx, ms).items():
        g = [np.abs(x[:, n_arm:]).max(1) for x in errs]
        a = max(float(np.abs(x[:, :n_arm]).max()) for x in errs)
        bad = [(e, t) for e, ge in enumerate(g) for t in np.nonzero(ge > args.tol)[0]]
        print(
            f"{m}: gripper one-step error max {max(float(x.max()) for x in g):.3f} rad, "
            f"> {args.tol} at {len(bad)} of {sum(len(x) for x in g)} steps; arm max {a:.4f} rad"
        )
        for e, t in bad:
            print(
                f"   episode {e} step {t}: gripper q {np.round(fx['qpos'][e, t, n_arm:], 3)}, "
                f"v {np.round(fx['qvel'][e, t, n_arm:], 1)}, command {fx['actions'][e, t, -1]:.3f}"
            )


if __name__ == "__main__":
    main()
