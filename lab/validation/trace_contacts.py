"""Per-substep contact trace of one held-out xArm6 demo (lab/notes/xarm6_gripper.md, *What presses PushCube's cube
into the table*): where a replay leaves ManiSkill's path, which contacts act on the cube, how deep, and with what
normal force.

    python -m lab.validation.trace_contacts --task PushCube --demo 22 --steps 22:29 --physics iterations=30
    python -m lab.validation.trace_contacts --task PushCube --demo 22 --steps 22:29 --at-maniskill-states
    python -m lab.validation.trace_contacts --task PushCube --first-touch

The demo is stepped from its recorded initial state with the recorded actions up to the window's first step, then
one physics substep at a time through the window.  Per substep: the task's first cube's centre height, ManiSkill's
at the control step's end (``track__<cube>``), its table-plane position, and every active contact on it (geom pair,
signed distance at the substep's collision pass, normal force of its solve, contact normal).

``--at-maniskill-states`` steps nothing: it poses the MJX model at ManiSkill's recorded state after each control
step (robot joints from ``qpos``, the cube from ``track__<cube>``) and prints MuJoCo's signed distance from every
robot geom within 5 mm of the cube, with the direction of separation: how far PhysX itself lets our collision
shapes overlap the cube, and which way.  ``--first-touch`` does that once per held-out demo, at the step ManiSkill's
cube first moves, and names how the robot meets it (``touch_kind``: pads on its top, pads behind it, a finger's
side; *PhysX loses its own PushCube demos* in the notes).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.tasks import grasp, scene
from envs.validation import parity
from lab.validation.sets import HELD_OUT_SETS


def contact_rows(names, geom1, geom2, dist, normal_force, normal, geom, min_force: float = 1e-3):
    """The contacts on geom id ``geom`` whose normal force exceeds ``min_force`` N, deepest first, as text:
    ``"pad-cube d=-0.9mm F=11N n=(0.00,0.00,-1.00)"``.  ``names[g]``: geom g's name; the other arrays are per
    contact (``normal`` [n, 3]: the contact frame's first axis)."""
    geom1, geom2 = np.asarray(geom1), np.asarray(geom2)
    dist, normal_force, normal = np.asarray(dist), np.asarray(normal_force), np.asarray(normal)
    keep = np.flatnonzero(((geom1 == geom) | (geom2 == geom)) & (normal_force > min_force))
    rows = []
    for i in keep[np.argsort(dist[keep], kind="stable")]:
        n = ",".join(f"{x:.2f}" for x in normal[i])
        rows.append(f"{names[geom1[i]]}-{names[geom2[i]]} d={1000 * dist[i]:.1f}mm F={normal_force[i]:.0f}N n=({n})")
    return rows


def _held_out_demo(task: str, demo: int, lo: int, hi: int, root=parity.HOLDOUT):
    """The held-out demo file, once ``demo`` and the window ``lo .. hi-1`` are checked against it (before the
    minute-long env build)."""
    fx = parity.load(task, "xarm6", "demo", root)
    if not 0 <= demo < len(fx["T"]):
        raise ValueError(f"--demo {demo}: the held-out {task} set has demos 0..{len(fx['T']) - 1}")
    if not 0 <= lo < hi <= int(fx["T"][demo]):
        raise ValueError(f"--steps {lo}:{hi}: demo {demo} has control steps 0..{int(fx['T'][demo]) - 1}")
    return fx


def trace(task: str, demo: int, lo: int, hi: int, physics: str = "", root=parity.HOLDOUT, geom: str = ""):
    """Yields one line per substep of control steps ``lo .. hi-1`` of held-out demo ``demo``: the cube's height and
    the contacts on ``geom`` (a geom name, e.g. ``table``; empty: the cube)."""
    fx = _held_out_demo(task, demo, lo, hi, root)
    opts = {"physics": scene.parse_physics(physics)} if physics else {}
    r = parity.Runner(task, "xarm6", fixtures=root, **opts)
    env, m = r.env, r.env.mj_model
    sd = jax.tree.map(lambda x: np.asarray(x)[demo : demo + 1, 0], parity.state_dicts(fx, env))
    s, _ = r.from_ms(sd, np.zeros(1, np.float32))
    s = jax.tree.map(lambda x: x[0], s)
    acts = np.nan_to_num(fx["actions"][demo])
    for t in range(lo):
        s = r._step_one(s, jnp.asarray(acts[t]))
    substep = jax.jit(env._substep)
    forces = jax.jit(lambda d: grasp.contact_forces(env.sys, d))
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
    cube = env.cubes[0]
    adr, gid = env.cube_qadr[cube], env.cube_geom[cube]
    if geom:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
        if gid < 0:
            raise ValueError(f"--geom {geom!r}: the {task} scene has no such geom (try 'table' or a finger's geom)")
    ref = fx[f"track__{cube}"][demo] if f"track__{cube}" in fx else None
    d = s.pipeline_state
    squeeze = jnp.zeros(()) if env._drift is None else env._squeeze(d)
    for t in range(lo, hi):
        q_t, v_t = env.robot.action_to_targets(jnp.asarray(acts[t]))
        for k in range(env.substeps):
            d, squeeze = substep(d, squeeze, q_t, v_t)
            c, f = d._impl.contact, forces(d)
            rows = contact_rows(names, c.geom1, c.geom2, c.dist, f.normal, np.asarray(c.frame)[:, 0], gid)
            p = np.asarray(d.qpos[adr : adr + 3])
            ms = f" ManiSkill z={1000 * ref[t + 1][2]:.1f}mm" if ref is not None else ""
            yield (
                f"t={t} k={k} {cube} z={1000 * p[2]:.1f}mm{ms} xy=({1000 * p[0]:.0f},{1000 * p[1]:.0f})mm | "
                + "; ".join(rows)
            )


def _posed_at_maniskill(task: str, fx=None, root=parity.HOLDOUT):
    """(runner, fixtures, pose) for posing the MJX model at ManiSkill's recorded states of the held-out demos
    (``fx``: the demo file, when the caller has read it already): ``pose(demo, t)`` sets MuJoCo data (returned)
    to the robot joints and first-cube pose after control step ``t - 1`` (``t`` indexes ``qpos`` /
    ``track__<cube>``)."""
    fx = parity.load(task, "xarm6", "demo", root) if fx is None else fx
    if not any(k.startswith("track__") for k in fx):
        raise ValueError(f"the held-out {task} demos record no cube track (track__<cube>)")
    r = parity.Runner(task, "xarm6", fixtures=root)
    env, m = r.env, r.env.mj_model
    nq, cube = env.robot.nq, env.cubes[0]
    base = parity.state_dicts(fx, env)
    d = mujoco.MjData(m)

    def pose(demo: int, t: int):
        sd = jax.tree.map(lambda x: np.array(np.asarray(x)[demo : demo + 1, 0]), base)
        q = sd["articulations"][env.robot.name]
        q[0, 13 : 13 + nq], q[0, 13 + nq :] = fx["qpos"][demo, t], 0.0
        c = sd["actors"][cube]
        c[0, :7], c[0, 7:] = fx[f"track__{cube}"][demo, t], 0.0
        s, _ = r.from_ms(sd, np.zeros(1, np.float32))
        d.qpos[:] = np.asarray(s.pipeline_state.qpos[0])
        mujoco.mj_forward(m, d)
        return d

    return r, fx, pose


def _near_cube(r, d, within: float):
    """(geom name, signed distance, unit direction of separation) for every robot geom within ``within`` m of the
    first cube in MuJoCo data ``d``."""
    env, m = r.env, r.env.mj_model
    cube, fromto = env.cube_geom[env.cubes[0]], np.zeros(6)
    out = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == 0 or g in env.cube_geom.values():
            continue
        dist = mujoco.mj_geomDistance(m, d, g, cube, 2 * within, fromto)
        if dist < within:
            u = (fromto[3:] - fromto[:3]) / (np.linalg.norm(fromto[3:] - fromto[:3]) + 1e-12)
            out.append((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g), float(dist), u))
    return out


def _rows_text(rows) -> str:
    return "; ".join(f"{n} {1000 * dist:.1f}mm dir=({u[0]:.2f},{u[1]:.2f},{u[2]:.2f})" for n, dist, u in rows)


def maniskill_overlaps(task: str, demo: int, lo: int, hi: int, within: float = 0.005, root=parity.HOLDOUT):
    """Yields one line per control step ``lo .. hi-1``: the robot geoms within ``within`` m of the first cube at
    ManiSkill's recorded state after that step (needs the held-out demos' ``track__<cube>``)."""
    r, _, pose = _posed_at_maniskill(task, _held_out_demo(task, demo, lo, hi, root), root)
    for t in range(lo + 1, hi + 1):
        yield f"t={t - 1} (state after it) " + _rows_text(_near_cube(r, pose(demo, t), within))


def touch_kind(rows) -> str:
    """How the robot first meets the cube: ``"top"`` (some geom presses along the vertical: pads coming down onto
    its top face), ``"pads behind"`` (only pads, along the table plane) or ``"finger side"`` (a finger body, not a
    pad, along the table plane); ``"none"`` without any geom in reach."""
    if not rows:
        return "none"
    if any(abs(u[2]) > 0.7 for _, _, u in rows):
        return "top"
    return "pads behind" if all("pad" in n for n, _, _ in rows) else "finger side"


def first_touch(task: str, within: float = 0.003, moved: float = 1e-3, root=parity.HOLDOUT):
    """Yields one line per held-out demo: the control step at which ManiSkill's cube has first moved ``moved`` m,
    the robot geoms within ``within`` m of it at ManiSkill's state then, and ``touch_kind`` of them."""
    r, fx, pose = _posed_at_maniskill(task, root=root)
    track = fx[f"track__{r.env.cubes[0]}"][..., :3]
    for demo, T in enumerate(fx["T"]):
        shift = np.linalg.norm(track[demo, : T + 1] - track[demo, 0], axis=1)
        t = int(np.argmax(shift > moved)) if (shift > moved).any() else int(T)
        rows = _near_cube(r, pose(demo, t), within)
        yield f"demo {demo} T={T} cube moves at {t}: {touch_kind(rows)} | {_rows_text(rows)}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PushCube", choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--demo", type=int, help="held-out demo index")
    p.add_argument("--steps", metavar="LO:HI", help="control steps LO .. HI-1")
    p.add_argument("--physics", default="", metavar="NAME=VALUE,...")
    p.add_argument(
        "--at-maniskill-states",
        action="store_true",
        help="no stepping: MuJoCo's distances from the robot's geoms to the cube at ManiSkill's states",
    )
    p.add_argument(
        "--first-touch",
        action="store_true",
        help="per held-out demo: which geoms touch the cube, and how, when ManiSkill's cube first moves",
    )
    p.add_argument(
        "--set",
        default="holdout",
        choices=sorted(HELD_OUT_SETS),
        help="the held-out set whose demos are traced (default %(default)s)",
    )
    p.add_argument("--geom", default="", help="list the contacts on this geom instead of the cube's (e.g. table)")
    a = p.parse_args(argv)
    root = HELD_OUT_SETS[a.set]
    if a.first_touch:
        for line in first_touch(a.task, root=root):
            print(line, flush=True)
        return
    if a.demo is None or a.steps is None:
        p.error("--demo and --steps are needed unless --first-touch")
    if a.at_maniskill_states and a.physics:
        p.error("--physics sets the MJX step; --at-maniskill-states takes no step")
    try:
        lo, hi = (int(x) for x in a.steps.split(":"))
    except ValueError:
        p.error(f"--steps takes LO:HI, got {a.steps!r}")
    try:
        lines = (
            maniskill_overlaps(a.task, a.demo, lo, hi, root=root)
            if a.at_maniskill_states
            else trace(a.task, a.demo, lo, hi, a.physics, root, a.geom)
        )
        for line in lines:
            print(line, flush=True)
    except ValueError as e:
        p.error(str(e))


if __name__ == "__main__":
    main()
