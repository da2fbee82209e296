"""Forward kinematics against ManiSkill's: every link's pose over the FK fixture's configurations (``fk_<robot>.npz``,
recorded by ``generate_reference.py``), the check behind ``python -m envs.validation``'s "fk" entry."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.tasks.kinematics import quat_rotate
from envs.validation.parity import FIXTURES


def fk_errors(robot: str = "panda"):
    """Max position (m) / rotation (rad) error of TCP, hand, fingers, pads (+ all links) over the FK
    fixture's configurations, and how often the TCP quaternion sign differs from ManiSkill's."""
    env = envs.make("PickCube", robot)
    with np.load(FIXTURES / f"fk_{robot}.npz") as f:
        fx = {k: f[k] for k in f.files}
    names = [str(n) for n in fx["link_names"]]
    m = env.mj_model
    import mujoco

    bodies, sites = {}, {}
    for i, n in enumerate(names):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        if b > 0:  # 0 is MuJoCo's world body (xarm6's URDF has a "world" link at the robot root)
            bodies[i] = b
            continue
        for cand in (n, n.replace("finger_pad", "finger") + "_pad"):
            s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, cand)
            if s >= 0:
                sites[i] = s
                break
    from envs.tasks.kinematics import ChainFK, quat_mul

    fk = ChainFK(m, list(bodies.values()) + [int(m.site_bodyid[s]) for s in sites.values()])

    @jax.jit
    @jax.vmap
    def poses(qr):
        qpos = jnp.asarray(m.qpos0, jnp.float32).at[: env.nr].set(env.robot.qpos_from_maniskill(qr))
        out = fk(qpos)
        res = []
        for i in range(len(names)):
            if i in bodies:
                p, q = out[bodies[i]]
            elif i in sites:
                s = sites[i]
                bp, bq = out[int(m.site_bodyid[s])]
                p = bp + quat_rotate(bq, jnp.asarray(m.site_pos[s]))
                q = quat_mul(bq, jnp.asarray(m.site_quat[s]))
            else:
                p, q = jnp.full(3, jnp.nan), jnp.full(4, jnp.nan)
            res.append(jnp.concatenate([p, q]))
        d = env._data0.replace(qpos=qpos)
        return jnp.stack(res), env.tcp_pose(d)

    P, tcp = poses(jnp.asarray(fx["qpos"]))
    P, tcp = np.asarray(P, np.float64), np.asarray(tcp, np.float64)
    ref = fx["link_poses"].astype(np.float64)
    known = sorted(set(bodies) | set(sites))
    pos_err = np.abs(P[:, known, :3] - ref[:, known, :3]).max()
    dot = np.abs(np.sum(P[:, known, 3:] * ref[:, known, 3:], -1))
    # angle via the vector part of q_rel (accurate near 0, unlike arccos of the dot product)
    qa, qb = P[:, known, 3:], ref[:, known, 3:]
    w = np.sum(qa * qb, -1)
    vec = qa[..., :1] * qb[..., 1:] - qb[..., :1] * qa[..., 1:] - np.cross(qa[..., 1:], qb[..., 1:])
    rot_err = (2 * np.arctan2(np.linalg.norm(vec, axis=-1), np.abs(w))).max()
    tcp_ref = fx["tcp_pose"].astype(np.float64)
    return {
        "configs": int(len(fx["qpos"])),
        "links_compared": [names[i] for i in known],
        "max_pos_err_m": float(pos_err),
        "max_rot_err_rad": float(rot_err),
        "tcp_pos_err_m": float(np.abs(tcp[:, :3] - tcp_ref[:, :3]).max()),
        "tcp_quat_err_signed": float(np.abs(tcp[:, 3:] - tcp_ref[:, 3:]).max()),
        "min_abs_dot": float(dot.min()),
    }
