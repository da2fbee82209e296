"""One control step from every recorded state, in ManiSkill itself (lab/notes/xarm6_gripper.md, *The gripper's one-step
response*).

Replays each episode of an xArm6 fixture in ManiSkill 3.0.1 (CPU PhysX) from its seed and, at every step, saves the
state, steps once with the arm's command as recorded (``orig``), with the arm held at its current joint velocity
(``hold``: no arm acceleration) and with the arm stopped (``zero``), restoring the state between them; the gripper
command is the recorded one in all three.  ``python -m envs.validation.one_step`` takes the same steps in MJX from
the same states and compares.  A one-step error cannot accumulate, so it separates a wrong response from a drifted
state; the three arm commands separate the gripper's own dynamics from its coupling to the arm.  Runs under the
ManiSkill interpreter, like ``generate_reference.py``:

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python envs/validation/one_step_maniskill.py \
        --task PickCube --kind random --out runs/one_step_PickCube_random.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import generate_reference as G  # noqa: E402  (sets MS_ASSET_DIR, imports ManiSkill)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from arm_commands import MODES, arm_command  # noqa: E402  (the MJX side's twin: one file, numpy only)


def one_steps(task, d, e):
    """{mode: [T, dof] ManiSkill qpos after one step from each recorded state of episode ``e``}."""
    T = int(d["T"][e])
    env = G.make_env(f"{task}-v1", "xarm6", max_episode_steps=T + 1)
    env.reset(seed=int(d["seed"][e]))
    u = env.unwrapped
    robot = u.agent.robot
    out = {m: [] for m in MODES}
    for t in range(T):
        sd = u.get_state_dict()
        sd = {g: {k: v.clone() for k, v in sd[g].items()} for g in sd}
        qvel = robot.get_qvel()[0].numpy()
        for m in MODES[::-1]:  # "orig" last: the replay goes on from its result
            u.set_state_dict(sd)
            env.step(torch.as_tensor(arm_command(m, d["actions"][e, t], qvel))[None])
            out[m].append(robot.get_qpos()[0].numpy().copy())
        err = np.abs(out["orig"][-1] - d["qpos"][e, t + 1]).max()
        if err > 1e-4:  # set_state_dict must restore everything the step depends on
            raise SystemExit(f"episode {e} step {t}: restored state steps {err:.2e} rad away from the recording")
    env.close()
    return {m: np.asarray(v, np.float32) for m, v in out.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PickCube", choices=("PickCube", "PushCube", "StackCube"))
    p.add_argument("--kind", default="random", help="fixture kind (random, sweep, demo)")
    p.add_argument("--set", default="fixtures", choices=("fixtures", "holdout"))
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    d = dict(np.load(HERE / args.set / f"{args.task}_xarm6_{args.kind}.npz"))
    res = {}
    for e in range(len(d["seed"])):
        for m, q in one_steps(args.task, d, e).items():
            res[f"{m}{e}"] = q
        print(f"episode {e}: {int(d['T'][e])} steps", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, task=args.task, kind=args.kind, set=args.set, **res)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
