"""A tiny unrolled forward kinematics for the few frames the tasks read (TCP, finger links).

Why not ``mjx.kinematics``: on XLA:CPU, putting ``mjx.kinematics`` after the substep scan made the step's
compile several times slower (tens of seconds), and it computes every body, geom and site.  Observations
only need the TCP pose and the finger orientations; cubes are read straight from their free-joint qpos.
This follows MuJoCo's own recursion (body pos/quat in the parent frame, then hinge rotation / slide
translation about the joint axis at the body origin) for the ancestors of the requested bodies.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product of wxyz quaternions."""
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    return jnp.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_rotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotates vector ``v`` by unit quaternion ``q``."""
    w, u = q[0], q[1:]
    return v + 2.0 * jnp.cross(u, jnp.cross(u, v) + w * v)


def quat_to_mat(q: jax.Array) -> jax.Array:
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class ChainFK:
    """Forward kinematics for ``bodies`` (and their ancestors) of a MuJoCo model with hinge/slide joints
    at body origins.  ``__call__(qpos) -> {body_id: (pos, quat)}``; pure, jit/vmap friendly."""

    def __init__(self, m: mujoco.MjModel, bodies: Sequence[int]):
        need = set()
        for b in bodies:
            while b > 0:
                need.add(int(b))
                b = int(m.body_parentid[b])
        self.order = sorted(need)  # MuJoCo orders bodies parents-first
        self.parent = {b: int(m.body_parentid[b]) for b in self.order}
        self.pos = {b: np.array(m.body_pos[b]) for b in self.order}
        self.quat = {b: np.array(m.body_quat[b]) for b in self.order}
        self.joints = {}
        for b in self.order:
            js = []
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if np.any(m.jnt_pos[j] != 0):
                    raise ValueError("ChainFK assumes joints at the body origin")
                t = m.jnt_type[j]
                if int(t) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                    raise ValueError("ChainFK supports hinge and slide joints only")
                js.append((int(t), int(m.jnt_qposadr[j]), np.array(m.jnt_axis[j])))
            self.joints[b] = js

    def __call__(self, qpos: jax.Array) -> dict[int, tuple[jax.Array, jax.Array]]:
        out = {0: (jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]))}
        for b in self.order:
            ppos, pquat = out[self.parent[b]]
            pos = ppos + quat_rotate(pquat, jnp.asarray(self.pos[b]))
            quat = quat_mul(pquat, jnp.asarray(self.quat[b]))
            for t, adr, axis in self.joints[b]:
                q = qpos[adr]
                if t == int(mujoco.mjtJoint.mjJNT_HINGE):
                    rot = jnp.concatenate([jnp.cos(q / 2)[None], jnp.sin(q / 2) * jnp.asarray(axis)])
                    quat = quat_mul(quat, rot)
                else:
                    pos = pos + quat_rotate(quat, jnp.asarray(axis) * q)
            out[b] = (pos, quat / jnp.linalg.norm(quat))
        return out
