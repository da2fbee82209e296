"""Where a policy's closed loops in ManiSkill and in MJX part, step by step (the diagnosis of a ``sim_to_sim`` gap).

    python -m lab.validation.sim_to_sim_trace --actor demos/PushCube-panda-expert-actor.npz \\
        --seeds 100007 100009 100000 --out /tmp/s2s/trace.json [--physics iterations=50,ls_iterations=50]

1. ManiSkill (this file under ManiSkill's interpreter, ``sim_to_sim.maniskill_python``, hidden mode ``--record``, no
   jax): the numpy policy closed loop, a fresh env per seed as in ``sim_to_sim_worker``, with ``get_state_dict()``
   after reset and every control step and, per physics substep, the contact forces :data:`FORCES` (PhysX's reports).
2. MJX closed loop from the same initial states (``state_from_maniskill``, JAX policy), the same forces per substep.
   Per episode: the first step (1-based) whose joint gap (max over the 9 joints) passes 1e-3 / 1e-2 rad and whose
   cube-position gap passes 1 mm / 1 cm, beside each simulator's first robot-cube and robot-table contact step
   (``first_step_minus_ms_first_contact``: against ManiSkill's first cube contact).
3. Teacher-forced one step: MJX put in ManiSkill's state after step t, stepped once with ManiSkill's action t,
   against ManiSkill's state after t + 1 (the per-step model error, free of chaos), by ManiSkill's contacts in the
   step (``free``, ``cube_only``, ``table_only``, ``cube_and_table``; ``free_slide``: the cube moves and no robot
   touches it in either simulator). Cube / TCP errors are split along and across ManiSkill's displacement in the
   step (``along`` > 0: MJX moved it further). The control table does the same on MJX's own loop (state out and back
   in): the floor the conversion leaves (MuJoCo's warm start is lost).
``--physics`` overrides MJX's ``PhysicsOptions`` (what-ifs). The JSON keeps the whole trace (``trace``).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

DT, THR = 0.01, 0.01  # physics substep (s); a contact force above THR N counts as touching
# per physics substep (N): robot-cube, robot-table normal force sums, the robot's push on the cube (world), cube-table
FORCES = ("robot_cube", "robot_table", "push_x", "push_y", "push_z", "cube_table")


def record_maniskill(a) -> None:
    """ManiSkill interpreter only: the closed loop per seed, per-step state dicts and per-substep contact forces."""
    # the package's actor_numpy and maniskill_record, by path: the project is not installed under this interpreter
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "envs" / "validation"))
    import actor_numpy
    import maniskill_record as R
    import torch

    torch.set_num_threads(1)
    policy, out, eps = actor_numpy.load(a.actor), {"seed": np.array(a.seeds)}, []
    for seed in a.seeds:
        env = R.make_env(f"{a.task}-v1", a.robot, max_episode_steps=a.steps)
        u, (obs, _) = env.unwrapped, env.reset(seed=seed)
        robot = {link._objs[0].entity.name for link in u.agent.robot.get_links()}
        cube, table, forces = u.obj._objs[0].name, u.scene.actors["table-workspace"]._objs[0].name, []

        def after_substep():  # FORCES of this substep (PhysX reports normal impulses, on bodies[0])
            f = np.zeros(len(FORCES))
            for c in u.scene.sub_scenes[0].get_contacts():
                names = [b.entity.name for b in c.bodies]
                imp = sum((p.impulse for p in c.points), np.zeros(3)) / DT
                mag = sum(float(np.linalg.norm(p.impulse)) for p in c.points) / DT
                if cube in names and set(names) & robot:
                    f[0] += mag
                    f[2:5] += imp if names[0] == cube else -imp
                elif table in names and set(names) & robot:
                    f[1] += mag
                elif cube in names and table in names:
                    f[5] += mag
            forces.append(f)

        u._after_simulation_step = after_substep
        ep = {"obs": [R.np1(obs)], "actions": [], "states": [u.get_state_dict()]}
        for _ in range(a.steps):
            ep["actions"].append(policy(ep["obs"][-1]))
            ep["obs"].append(R.np1(env.step(torch.as_tensor(ep["actions"][-1][None]))[0]))
            ep["states"].append(u.get_state_dict())
        ep["force"] = np.array(forces).reshape(a.steps, -1, len(FORCES))
        env.close()
        eps.append(ep)
    out.update({k: np.array([e[k] for e in eps], np.float32) for k in ("obs", "actions", "force")})
    for g in ("actors", "articulations"):
        for n in eps[0]["states"][0][g]:
            out[f"state__{g}__{n}"] = np.array([[R.np1(s[g][n]) for s in e["states"]] for e in eps], np.float32)
    np.savez(a.record, **out)


def mjx_side(a, raw):
    """(closed loop, teacher-forced, control) arrays of MJX; see the module docstring."""
    import jax
    import jax.numpy as jnp
    import mujoco

    import envs
    from envs.maniskill import GOAL_ACTOR, state_from_maniskill, state_to_maniskill
    from envs.tasks.grasp import contact_forces
    from envs.tasks.scene import parse_physics
    from envs.validation.sim_to_sim import load_jax_policy

    env = envs.make(a.task, a.robot, episode_length=a.steps, physics=parse_physics(a.physics))
    policy, _ = load_jax_policy(a.actor)
    opts = env.xla_cpu_options if jax.default_backend() == "cpu" else None
    gid = lambda n: mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    robot_geoms = np.concatenate([*env.finger_geom_ids, [gid(g) for g in env.robot.gripper_geoms]])
    cube_geom, table_geom = env.cube_geom[env.cubes[0]], gid("table")

    def force(d):  # FORCES of the last substep's solve (normal forces; the robot's push on the cube as a vector)
        g, cf = d._impl.contact.geom, contact_forces(env.sys, d)
        pair = lambda o, gs: ((g[:, 0] == o) & jnp.isin(g[:, 1], gs)) | ((g[:, 1] == o) & jnp.isin(g[:, 0], gs))  # noqa
        on_cube = jnp.where(g[:, 1] == cube_geom, 1.0, -1.0)[:, None] * cf.normal_vec  # normal_vec acts on geom[1]
        rc, rt, ct = pair(cube_geom, robot_geoms), pair(table_geom, robot_geoms), pair(cube_geom, np.r_[table_geom])
        fn = lambda m: jnp.sum(jnp.where(m, cf.normal, 0.0))  # noqa: E731
        return jnp.concatenate(
            [jnp.stack([fn(rc), fn(rt)]), jnp.sum(jnp.where(rc[:, None], on_cube, 0.0), 0), fn(ct)[None]]
        )

    def step(s, act):  # env.step's physics (Panda: no sticky grasp, no drift) with the force per substep
        (q_t, v_t), d = env.robot.action_to_targets(act), s.pipeline_state
        sq = jnp.zeros(()) if env._drift is None else env._squeeze(d)

        def body(c, _):
            c = env._substep(*c, q_t, v_t)
            return c, force(c[0])

        (d, _), f = jax.lax.scan(body, (d, sq), None, length=env.substeps)
        info = env._evaluate(d, env._grasp_flags(d))
        return s.replace(pipeline_state=d, obs=env._obs(d, info)), f

    def flat(s):  # [25]: robot qpos (ManiSkill's order), tcp xyz, cube pose xyz + wxyz, cube lin + ang velocity
        sd = state_to_maniskill(env, s)
        return jnp.concatenate(
            [
                sd["articulations"][env.robot.name][13 : 13 + env.robot.nq],
                env.tcp_pose(s.pipeline_state)[:3],
                sd["actors"][env.cubes[0]],
            ]
        )

    f_step = jax.jit(jax.vmap(step), compiler_options=opts)
    f_from = jax.jit(jax.vmap(lambda sd: state_from_maniskill(env, sd)), compiler_options=opts)
    f_flat = jax.jit(jax.vmap(flat))
    f_pol = jax.jit(jax.vmap(policy))
    f_to = jax.jit(jax.vmap(lambda s: state_to_maniskill(env, s)))

    def sd_at(t):
        return {
            "actors": {k: raw[f"state__actors__{k}"][:, t] for k in (env.cubes[0], GOAL_ACTOR[a.task])},
            "articulations": {env.robot.name: raw[f"state__articulations__{env.robot.name}"][:, t]},
        }

    s, out = f_from(sd_at(0)), {k: [] for k in ("loop", "lf", "tf", "tff", "ctl")}
    out["loop"].append(np.asarray(f_flat(s)))
    for t in range(a.steps):
        act = f_pol(s.obs)
        ctl = f_step(f_from(f_to(s)), act)[0]  # control: MJX's own state out and back in
        tf, tff = f_step(f_from(sd_at(t)), jnp.asarray(raw["actions"][:, t]))  # teacher-forced from ManiSkill
        s, lf = f_step(s, act)
        for k, v in (("loop", f_flat(s)), ("lf", lf), ("tf", f_flat(tf)), ("tff", tff), ("ctl", f_flat(ctl))):
            out[k].append(np.asarray(v))
    return (*(np.stack(out[k], 1) for k in ("loop", "lf", "tf", "tff", "ctl")), env.robot.nq)


def first(mask):  # 1-based first True along the last axis, None if never
    i = np.argmax(mask, -1) + 1
    return [int(v) if m else None for v, m in zip(i, mask.any(-1))]


def one_step_table(pred, ref, prev, force, pred_force, nq):
    """Errors of ``pred`` [E, T, 25] against ``ref`` (the next states) from ``prev``, by the reference's contacts."""

    def split(k):  # error [.., 3], |xy move| of ref, error along / across that move, of the xyz at index k
        move, err = ref[..., k : k + 3] - prev[..., k : k + 3], pred[..., k : k + 3] - ref[..., k : k + 3]
        n = np.linalg.norm(move[..., :2], axis=-1)
        u = move[..., :2] / np.maximum(n, 1e-9)[..., None]
        return err, n, (err[..., :2] * u).sum(-1), u[..., 0] * err[..., 1] - u[..., 1] * err[..., 0]

    dq, (cerr, n, along, across), (terr, tn, talong, _) = np.abs(pred - ref)[..., :nq], split(nq + 3), split(nq)
    dot = np.abs((pred[..., nq + 6 : nq + 10] * ref[..., nq + 6 : nq + 10]).sum(-1))
    rot = np.degrees(2 * np.arccos(np.clip(dot, 0, 1)))
    cube, table = force[..., 0].max(-1) > THR, force[..., 1].max(-1) > THR
    classes = {
        "free": ~cube & ~table,
        "cube_only": cube & ~table,
        "table_only": ~cube & table,
        "cube_and_table": cube & table,
        "free_slide": ~cube & (pred_force[..., 0].max(-1) <= THR) & (n > 1e-4),
    }
    rows = {}
    for name, m in classes.items():
        mv, tm = m & (n > 1e-4), m & (tn > 1e-4)
        r = {
            "steps": int(m.sum()),
            "arm_joint_err_rad_median": q(dq[..., :7][m].max(-1), 50),
            "arm_joint_err_rad_p95": q(dq[..., :7][m].max(-1), 95),
            "tcp_along_mm_mean": q(1e3 * talong[tm], None),
            "tcp_z_err_mm_mean": q(1e3 * terr[..., 2][m], None),
            "ref_force_N_median": [q(force[..., i].mean(-1)[m], 50) for i in (0, 1)],
            "pred_force_N_median": [q(pred_force[..., i].mean(-1)[m], 50) for i in (0, 1)],
            **{
                f"cube_pos_err_mm_{k}": q(1e3 * np.linalg.norm(cerr[m], axis=-1), p)
                for k, p in (("median", 50), ("p95", 95))
            },
            "cube_z_err_mm_mean": q(1e3 * cerr[..., 2][m], None),
            "cube_rot_err_deg_p95": q(rot[m], 95),
        }
        if mv.any():
            r.update(
                {
                    "cube_move_mm_median": q(1e3 * n[mv], 50),
                    "along_mm_mean": q(1e3 * along[mv], None),
                    "along_mm_sem": float(1e3 * along[mv].std() / np.sqrt(mv.sum())),
                    "across_mm_mean": q(1e3 * across[mv], None),
                    "across_abs_mm_median": q(1e3 * np.abs(across[mv]), 50),
                    "move_ratio_median": q(1 + along[mv] / n[mv], 50),
                    "frac_pred_further": float((along[mv] > 0).mean()),
                }
            )
        rows[name] = r
    return rows


def q(x, p):  # mean (p None) or percentile p; None if empty
    return None if np.size(x) == 0 else float(np.mean(x) if p is None else np.percentile(x, p))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PushCube", choices=["PushCube"])
    p.add_argument("--robot", default="panda", choices=["panda"])
    p.add_argument("--actor", required=True)
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--out", help="the trace (.json)")
    p.add_argument("--physics", default="", help="MJX physics overrides (what-ifs): iterations=50,ls_iterations=50")
    p.add_argument("--record", help=argparse.SUPPRESS)  # the ManiSkill side (its own interpreter)
    p.add_argument("--maniskill-python", default=None)
    a = p.parse_args(argv)
    if a.record:
        return record_maniskill(a) or 0
    from envs.validation.sim_to_sim import maniskill_python

    args = sys.argv[1:] if argv is None else list(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rec = os.path.join(tmp, "ms.npz")
        cmd = [maniskill_python(a.maniskill_python), __file__, *args, "--record", rec]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        raw = dict(np.load(rec))
    loop, lf, tf, tff, ctl, nq = mjx_side(a, raw)  # forces lf, tff: [E, T, substeps, FORCES]
    ms = np.concatenate(
        [
            raw["state__articulations__panda"][..., 13 : 13 + nq],
            raw["obs"][..., 2 * nq : 2 * nq + 3],
            raw["state__actors__cube"],
        ],
        -1,
    )  # the layout of MJX's flat()
    gq = np.abs(loop[..., :nq] - ms[..., :nq]).max(-1)[:, 1:]
    gc = np.linalg.norm(loop[..., nq + 3 : nq + 6] - ms[..., nq + 3 : nq + 6], axis=-1)[:, 1:]
    ms_touch, mj_touch = raw["force"][..., 0].max(-1) > THR, lf[..., 0].max(-1) > THR
    keys = {
        "joint_gap_1e-3": gq > 1e-3,
        "joint_gap_1e-2": gq > 1e-2,
        "cube_gap_1mm": gc > 1e-3,
        "cube_gap_1cm": gc > 1e-2,
        "ms_contact": ms_touch,
        "mjx_contact": mj_touch,
        "ms_table_contact": raw["force"][..., 1].max(-1) > THR,
        "mjx_table_contact": lf[..., 1].max(-1) > THR,
    }
    per = {
        "seed": raw["seed"].tolist(),
        **{k: first(v) for k, v in keys.items()},
        "joint_gap_at_ms_contact": [float(gq[e, c - 1]) if c else None for e, c in enumerate(first(ms_touch))],
    }
    d = lambda x: np.linalg.norm(x[:, -1, nq + 3 : nq + 5] - raw["state__actors__goal_region"][:, -1, :2], axis=-1)  # noqa
    per.update(ms_final_dist=d(ms).round(4).tolist(), mjx_final_dist=d(loop).round(4).tolist())
    rel = {
        k: [v - c for v, c in zip(per[k], per["ms_contact"]) if v is not None and c is not None]
        for k in ("joint_gap_1e-3", "joint_gap_1e-2", "cube_gap_1mm", "cube_gap_1cm")
    }
    res = {
        "command": " ".join(["python -m lab.validation.sim_to_sim_trace", *args]),
        "contact_threshold_N": THR,
        "per_episode": per,
        "first_step_minus_ms_first_contact": {k: {"values": v, "median": q(v, 50)} for k, v in rel.items()},
        "one_step_from_maniskill": one_step_table(tf, ms[:, 1:], ms[:, :-1], raw["force"], tff, nq),
        "one_step_control_mjx_roundtrip": one_step_table(ctl, loop[:, 1:], loop[:, :-1], lf, lf, nq),
        "trace": {
            "ms": ms.round(6).tolist(),
            "mjx": loop.round(6).tolist(),
            "teacher_forced": tf.round(6).tolist(),
            "forces": FORCES,
            "ms_force": raw["force"].round(3).tolist(),
            "mjx_force": lf.round(3).tolist(),
            "tf_force": tff.round(3).tolist(),
            "actions": raw["actions"].round(5).tolist(),
            "layout": f"qpos[{nq}], tcp xyz, cube xyz, cube wxyz, cube lin vel, cube ang vel",
        },
    }
    if a.out:
        pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.out).write_text(json.dumps(res) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "trace"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
