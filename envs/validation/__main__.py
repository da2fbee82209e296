"""``python -m envs.validation [--tasks ...] [--robot panda]``: parity of the MJX ports with ManiSkill.

Prints a per-task table, a per-joint tracking table (every arm and gripper joint on its own row, so that one
joint's regression is not hidden by the others) and writes ``envs/validation/parity_{robot}.json``.  Uses only
recorded files (no ManiSkill needed): ``fixtures/`` (the set the ports were developed against) and, where it exists
for the robot, ``holdout/`` (new seeds, gripper sweeps and steps, >= 24 demos per task; the gripper models were
tuned on its PushCube demos), reported side by side (``--sets`` picks).  ``--set-dir DIR`` adds other held-out sets
that ``generate_holdout.py`` wrote (the three recorded after ``holdout/`` are in ``lab/validation/``).
``--physics`` checks other MJX settings (speed tuning is allowed only where these gates still pass); write those
reports elsewhere with ``--out``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import time

import jax

from envs.tasks import scene
from envs.validation import fk_check, parity
from envs.validation.host import host_info


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--tasks", nargs="+", default=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--robot", default="panda")
    p.add_argument(
        "--physics",
        default="",
        metavar="NAME=VALUE,...",
        help="PhysicsOptions overrides, e.g. iterations=4,ls_iterations=8,max_contact_points=-1 "
        "(default: none, i.e. PhysicsOptions' defaults)",
    )
    p.add_argument("--out", type=pathlib.Path, default=None)
    sets = ["fixtures", *parity.HELD_OUT_SETS]
    p.add_argument(
        "--sets",
        nargs="+",
        choices=sets,
        default=sets,
        help="validation sets to run (default: all; the held-out ones where their files exist)",
    )
    p.add_argument(
        "--set-dir",
        nargs="+",
        type=pathlib.Path,
        default=[],
        metavar="DIR",
        help="more held-out sets, each a directory of generate_holdout.py's files (e.g. "
        "lab/validation/holdout2), reported under the directory's name",
    )
    a = p.parse_args(argv)
    try:
        physics = scene.parse_physics(a.physics)
    except ValueError as e:
        p.error(str(e))
    held_out = {**{n: r for n, r in parity.HELD_OUT_SETS.items() if n in a.sets}, **{d.name: d for d in a.set_dir}}
    t0 = time.time()
    report = {
        "robot": a.robot,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "host": host_info(),
        "fk": fk_check.fk_errors(a.robot),
        "tasks": {},
    }
    fk = report["fk"]
    print(
        f"FK ({fk['configs']} configs): max pos err {fk['max_pos_err_m']:.2e} m, "
        f"max rot err {fk['max_rot_err_rad']:.2e} rad, "
        f"TCP quat (signed) {fk['tcp_quat_err_signed']:.2e}",
        flush=True,
    )
    for task in a.tasks:
        r = parity.Runner(task, a.robot, **({"physics": physics} if physics else {}))
        if "fixtures" in a.sets:
            row = {"physics": r.env.physics.as_dict()}
            row["identical_state"] = r.identical_state_errors()
            row["sweep_tracking"] = r.joint_tracking("sweep")
            row["random_tracking"] = r.joint_tracking("random")
            row["demo_replay"] = r.demo_replay()
            report["tasks"][task] = row
            print(json.dumps({task: row}), flush=True)
        for name, root in held_out.items():
            kinds = [k for k in HOLDOUT_KINDS if parity.available(task, a.robot, k, root)]
            if not kinds:
                continue
            r.fixtures = root  # same compiled step, other files
            rollouts = [k for k in kinds if k != "demo"]  # a demos-only set (the Panda's) has no per-step states
            row = {"identical_state": r.identical_state_errors(rollouts)} if rollouts else {}
            for k in kinds:
                row[f"{k}_tracking" if k != "demo" else "demo_replay"] = (
                    r.demo_replay() if k == "demo" else r.joint_tracking(k)
                )
            report.setdefault(name, {})[task] = row
            print(json.dumps({f"{name} {task}": row}), flush=True)
            r.fixtures = parity.FIXTURES
    report["wall_s"] = time.time() - t0
    hdr = (
        f"{'task':<10} {'obs err':>9} {'rew err':>9} {'succ mm':>7} {'sweep rel':>9} {'sweep rad':>9} "
        f"{'rand rad':>9} {'demo any':>8} {'demo end':>8} {'grasp agr':>9}"
    )
    print(hdr)
    for task, row in report["tasks"].items():
        i, s, rn, dm = row["identical_state"], row["sweep_tracking"], row["random_tracking"], row["demo_replay"]
        ga = dm["grasp_flag_agreement"]
        print(
            f"{task:<10} {i['obs']:9.2e} {i['reward_dense']:9.2e} {i['success_mismatch']:7d} {s['max_rel']:9.4f} "
            f"{s['max_abs_rad']:9.4f} {rn['max_abs_rad']:9.4f} {dm['success_any']:8.2f} {dm['success_final']:8.2f} "
            f"{'n/a' if ga is None else f'{ga:.3f}':>9}"
        )
    for name, rows in (("fixtures", report["tasks"]), *((n, report.get(n, {})) for n in held_out)):
        for task, row in rows.items():
            print(per_joint_table(f"{name} {task}", row))
            dm = row.get("demo_replay")
            if dm is not None:
                print(
                    f"  demo replay: {dm['succeeded_any']}/{dm['demos']} succeed at some step, "
                    f"{dm['success_final']:.2f} at the end"
                )
                ct = dm.get("cube_track")
                if ct is not None:  # holdout demos with ManiSkill's cube poses (generate_holdout.py tracks)
                    left = sorted(r["left_at_step"] for r in ct["episodes"] if r["left_at_step"] is not None)
                    print(
                        f"  cube on ManiSkill's path until its success: {ct['within_tol']:.2f} of episodes within "
                        f"{1000 * ct['tol_m']:.0f} mm (median worst {1000 * ct['median_max_err_m']:.1f} mm); "
                        f"left at steps {left}"
                    )
                cd = dm.get("maniskill_command_drift")
                if cd is not None and cd["episodes_drifting"]:  # ManiSkill's arm off its command while holding
                    keep = dm["demos"] - len(cd["episodes_drifting"])
                    print(
                        f"  ManiSkill's arm leaves its command by > {1000 * cd['tol_rad']:.0f} mrad while holding "
                        f"the cube in episodes {cd['episodes_drifting']}; success at the end in the other {keep}: "
                        f"{cd['success_final_where_maniskill_follows']:.2f} "
                        "(lab/notes/xarm6_gripper.md, *ManiSkill's own arm leaves its command*)"
                    )
                hs = dm.get("held_cube_slip")
                if hs is not None and "replay_worst_m" in hs:  # the held cube's motion in the gripper's frame
                    print(
                        f"  held cube moves in the gripper's frame: ManiSkill <= {1000 * hs['maniskill_worst_m']:.1f}"
                        f" mm, replay median {1000 * hs['replay_median_m']:.1f} mm, worst "
                        f"{1000 * hs['replay_worst_m']:.1f} mm "
                        "(lab/notes/xarm6_gripper.md, *The drift follows the squeeze*)"
                    )
    out = a.out or pathlib.Path(__file__).parent / f"parity_{a.robot}.json"
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {out}")


HOLDOUT_KINDS = ("gsweep", "gstep", "gcube", "demo")


def per_joint_table(title: str, row: dict) -> str:
    """Joints as rows, one column per tracked rollout kind: worst |error| / motion in %, and the worst |error|."""
    kinds = [k[: -len("_tracking")] for k in row if k.endswith("_tracking")]
    if not kinds:
        return ""
    joints = list(row[f"{kinds[0]}_tracking"]["per_joint"])
    lines = [
        f"per-joint tracking, {title}: worst |q_mjx - q_ms| / motion in % (worst |error| in rad or m)",
        f"  {'joint':<27}" + "".join(f"{k:>20}" for k in kinds),
    ]
    for j in joints:
        cells = []
        for k in kinds:
            c = row[f"{k}_tracking"]["per_joint"][j]
            cells.append(f"{100 * c['max_rel']:8.2f} ({c['max_abs']:.4f})")
        lines.append(f"  {j:<27}" + "".join(f"{c:>20}" for c in cells))
    return "\n".join(lines)


if __name__ == "__main__":
    main()
