"""What-if replays of the held-out xArm6 demos (lab/notes/xarm6_gripper.md, *The drift follows the squeeze*): which
changes to the MJX port would close the replay gap, measured before anyone models them.

    python -m lab.validation.what_if --task StackCube --maniskill-arm --physics grasp_drift=0

``--set fixtures`` replays the development set instead of the held-out one (the same tools, for comparing the
two sets' spreads).  ``--maniskill-arm``: on every held, steady step (the steps ``parity.command_drift``
integrates) the arm's velocity target is ManiSkill's realised arm velocity instead of the recorded command
(PhysX's squeeze-driven arm drift, replayed rather than modelled).  Prints success at the end, ``cube_track`` and
``held_cube_slip``; ``--heights LO:HI`` also each demo's lowest and highest cube-centre height over those control
steps (PushCube's descent, steps 15:50: where the pads press the cube into the table).

The notes' other early what-if, a cube kept rigid with the gripper base while both pads touch it (no friction cone), is
now a model of the port (``envs.tasks.grasp.StickyGrasp``), as is the arm drift (``xarm6.GRASP_DRIFT``);
``--physics sticky_grasp=0,grasp_drift=0`` gives the port these what-ifs were first measured against.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

import jax.numpy as jnp
import numpy as np

from envs.tasks import scene
from envs.validation import parity
from envs.validation.host import host_info
from lab.validation.sets import DEMO_SETS


def maniskill_arm_actions(fx, robot, control_dt: float, steady_tol: float = 1e-3) -> np.ndarray:
    """The recorded actions with the arm's part replaced, on held steady steps, by the action whose velocity target
    is ManiSkill's realised arm velocity ``(q[t+1] - q[t]) / control_dt`` (``pd_joint_vel`` is affine per joint)."""
    n = robot.arm_dofs
    zero = np.asarray(robot.action_to_targets(jnp.zeros(robot.action_size))[1])[:n]
    scale = np.asarray(robot.action_to_targets(jnp.ones(robot.action_size))[1])[:n] - zero
    acts = np.array(fx["actions"], copy=True)
    v_cmd = parity.velocity_targets(robot, acts)
    for e, T in enumerate(fx["T"]):
        v_ms, _, use = parity.held_steady_steps(fx, v_cmd, e, n, control_dt, steady_tol)
        acts[e, : int(T), :n] = np.where(use[:, None], (v_ms - zero) / scale, acts[e, : int(T), :n])
    return acts


def perturbed(fx, robot_name: str, nq: int, scale: float, seed: int):
    """The demos with every episode's initial robot joint angles moved by N(0, scale) rad (ManiSkill's articulation
    state: root pose 7, root velocity 6, then qpos), for a replay count's spread under tiny changes."""
    fx = dict(fx)
    key = f"articulation__{robot_name}"
    art = np.array(fx[key], copy=True)
    rng = np.random.default_rng(seed)
    art[:, 0, 13 : 13 + nq] += scale * rng.standard_normal((art.shape[0], nq)).astype(art.dtype)
    fx[key] = art
    return fx


def cube_heights(cube_xyz, lo: int, hi: int) -> dict:
    """Per demo, the first cube's lowest and highest centre height (m) over control steps ``lo .. hi-1`` of a
    replay (``cube_xyz`` [E, T+1, n_cubes, 3], NaN-padded): a cube resting on the table sits at 0.02, one the pads
    press into it lower (*What presses PushCube's cube into the table* in the notes)."""
    z = np.asarray(cube_xyz)[:, lo + 1 : hi + 1, 0, 2]
    return {"steps": [lo, hi], "min_m": np.nanmin(z, 1).tolist(), "max_m": np.nanmax(z, 1).tolist()}


SETS = DEMO_SETS


def run(task, maniskill_arm=False, physics="", perturb=0, scale=1e-6, heights=None, demo_set="holdout", seed0=0):
    """One replay of the held-out demos (``demo_set="fixtures"``: the development set's), or with ``perturb`` > 0
    that many replays from initial states moved by ``scale`` rad (seeds seed0..seed0+perturb-1): a list of reports.
    ``heights=(lo, hi)`` adds ``cube_heights`` over those control steps to each report."""
    opts = {"physics": scene.parse_physics(physics)} if physics else {}
    r = parity.Runner(task, "xarm6", fixtures=SETS[demo_set], **opts)
    fx = parity.load(task, "xarm6", "demo", SETS[demo_set])
    with tempfile.TemporaryDirectory() as tmp:
        if maniskill_arm:
            if "is_grasped" not in fx:
                raise SystemExit(f"--maniskill-arm needs a task with a grasp; {task}'s demos record none")
            control_dt = r.env.substeps * float(r.env.sys.opt.timestep)
            fx["actions"] = maniskill_arm_actions(fx, r.env.robot, control_dt)

        def replay():
            out = r.demo_replay()
            out["physics"] = r.env.physics.as_dict()  # as resolved: the robot's defaults under --physics
            if heights is not None:
                out["cube_heights"] = cube_heights(r.cube_xyz, *heights)
            return out

        if not (maniskill_arm or perturb):
            return [replay()]
        r.fixtures = pathlib.Path(tmp)  # the replay reads the rewritten demos from here
        outs = []
        for seed in range(seed0, seed0 + max(perturb, 1)):
            out = perturbed(fx, r.env.robot.name, r.env.robot.nq, scale, seed) if perturb else fx
            np.savez(r.fixtures / f"{task}_xarm6_demo.npz", **out)
            outs.append(replay())
        return outs


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="StackCube", choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--maniskill-arm", action="store_true")
    p.add_argument("--physics", default="", metavar="NAME=VALUE,...")
    p.add_argument(
        "--perturb",
        type=int,
        default=0,
        metavar="K",
        help="replay K times from initial joint angles moved by --scale rad (the count's spread)",
    )
    p.add_argument("--scale", type=float, default=1e-6)
    p.add_argument("--first-seed", type=int, default=0, help="perturbation seeds start here (more replays later)")
    p.add_argument(
        "--set",
        dest="demo_set",
        choices=sorted(SETS),
        default="holdout",
        help="which demos to replay: the held-out set (default) or the fixtures the port was tuned on",
    )
    p.add_argument(
        "--heights",
        metavar="LO:HI",
        default=None,
        help="also print each demo's lowest / highest cube-centre height over control steps LO .. HI-1",
    )
    p.add_argument("--out", type=pathlib.Path, default=None, help="write every replay's report here (JSON)")
    a = p.parse_args(argv)
    if a.perturb < 0 or not a.scale >= 0 or a.first_seed < 0:
        p.error("--perturb takes a count >= 0, --scale a size >= 0 and --first-seed a seed >= 0")
    heights = None
    if a.heights is not None:
        try:
            lo, hi = (int(x) for x in a.heights.split(":"))
        except ValueError:
            p.error(f"--heights takes LO:HI, got {a.heights!r}")
        if not 0 <= lo < hi:
            p.error(f"--heights takes LO:HI with 0 <= LO < HI, got {a.heights!r}")
        heights = (lo, hi)
    outs = run(a.task, a.maniskill_arm, a.physics, a.perturb, a.scale, heights, a.demo_set, a.first_seed)
    if a.out is not None:
        meta = {
            "task": a.task,
            "set": a.demo_set,
            "physics": a.physics,
            "scale": a.scale,
            "perturbed": bool(a.perturb),
            "first_seed": a.first_seed,
            "host": host_info(),
        }
        a.out.write_text(json.dumps({**meta, "replays": outs}, indent=1))
    nan = float("nan")
    for i, out in enumerate(outs):
        ct, hs = out.get("cube_track", {}), out.get("held_cube_slip", {})
        tag = f" perturbed (seed {a.first_seed + i}, {a.scale:g} rad)" if a.perturb else ""
        print(
            f"{a.task} ({a.demo_set}) maniskill_arm={a.maniskill_arm} {a.physics or 'default physics'}{tag}: "
            f"success at the end {out['success_final']:.3f} of {out['demos']}, cube within 1 cm "
            f"{ct.get('within_tol', nan):.3f}, held-cube slip median {1000 * hs.get('replay_median_m', nan):.1f} "
            f"mm, worst {1000 * hs.get('replay_worst_m', nan):.1f} mm",
            flush=True,
        )
        if "cube_heights" in out:
            h = out["cube_heights"]
            lo_mm = " ".join(f"{1000 * z:.1f}" for z in h["min_m"])
            hi_mm = " ".join(f"{1000 * z:.0f}" for z in h["max_m"])
            print(
                f"  cube centre over steps {h['steps'][0]}:{h['steps'][1]}, lowest (mm): {lo_mm}\n"
                f"  highest (mm): {hi_mm}",
                flush=True,
            )
    if len(outs) > 1:
        counts = sorted(round(o["success_final"] * o["demos"]) for o in outs)
        print(
            f"success at the end over {len(outs)} replays: min {counts[0]}, median {counts[len(counts) // 2]}, "
            f"max {counts[-1]} of {outs[0]['demos']}"
        )


if __name__ == "__main__":
    main()
