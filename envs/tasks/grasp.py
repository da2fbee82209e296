"""Sticking friction for a cube held between both pads (the xArm6's Robotiq).

Why (``lab/notes/xarm6_gripper.md``, up to *Sticking grasp and arm drift modelled*).  PhysX's patch friction
keeps anchor points and corrects their drift at position level, so a cube held between two pads does not move in the
gripper's frame: <= 1.9 mm over holds of up to 185 control steps in ManiSkill's own StackCube recordings.  MuJoCo's
friction is soft: under a steady load the cube creeps through the pads at a velocity set by the friction force and the
constraint regulariser, 0.15-0.2 mm per control step at our contact settings, 18-37 mm over a long hold, and the
long-hold StackCube demos fail because the cube arrives off target.  Stiffer soft friction runs out first
(``impratio`` above 10 or a larger ``solreffriction`` damping diverges at a 0.01 s physics step).

The model, applied after each physics substep: if both pads pinch the cube (active contacts with normal force
on each side, pushing from roughly opposite sides) and nothing else touches it, the cube is given the rigid-body
motion of the gripper over the substep (its pose relative to the grasp's anchor frame kept from the substep
before: the midpoint of the pads, oriented as the gripper base, ``CubeTaskEnv.grasp_anchor``), provided the
force and torque that this takes fit the pads' friction (static friction, Coulomb):

    |f_t + m (v_rig - v) / dt|          <= mu (F_L + F_R)
    |I (w_rig - w) / dt|                <= mu (F_L + F_R) r

``f_t``: the tangential force the pads' contacts already exert (it carries the weight), ``m``, ``I``: the cube's
mass and inertia, ``v``, ``w``: its velocities after MuJoCo's substep, ``F_L``, ``F_R``: the pads' normal forces,
``mu``: the pad-cube contact's friction, ``r``: the lever of the pads' friction about the cube (the pad's
smaller in-plane half extent: a conservative torsional radius).  Where the test fails the cube slides as MuJoCo
integrates it, and a cube that also touches the table or another cube (or comes within 1 mm of it) is left to
MuJoCo's contacts (a cube being placed, or still on the table while the pads close).  The reaction of the
correction on the gripper (at most ``m |dv|`` per substep, millinewton-seconds against the arm's 1000 N m s/rad
drives) is not applied.

``StickyGrasp.squeeze`` (the smaller pad force on a pinched cube) also feeds the other PhysX behaviour a held
cube shows, its squeeze-driven arm drift (``RobotSpec.grasp_drift``, applied by ``CubeTaskEnv._substep``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src.support import contact_force_dim


class ContactForces(NamedTuple):
    """Per contact of ``d._impl.contact``, from the last solve (zero where inactive): ``normal`` its normal force
    (N); ``normal_vec`` and ``tangent`` the normal and tangential forces and ``world`` their sum, as world
    vectors acting on ``geom[1]`` (from ``geom[0]``)."""

    normal: jax.Array
    normal_vec: jax.Array
    tangent: jax.Array
    world: jax.Array


def contact_forces(sys, d) -> ContactForces:
    """Every contact's force in the world frame, one pass over MJX's per-dimension contact groups (the sticky
    grasp, the squeeze and ``is_grasping``'s pairwise forces all read it)."""
    c = d._impl.contact
    n = c.dist.shape[0]
    normal, normal_vec, tangent, world = jnp.zeros(n), jnp.zeros((n, 3)), jnp.zeros((n, 3)), jnp.zeros((n, 3))
    for dim in np.unique(np.asarray(c.dim)):
        f, idx = contact_force_dim(sys, d, int(dim))
        if idx.size == 0:
            continue
        frame = c.frame[idx]  # rows: normal (from geom[0] to geom[1]), two tangents
        normal = normal.at[idx].set(f[:, 0])
        normal_vec = normal_vec.at[idx].set(f[:, :1] * frame[:, 0])
        tangent = tangent.at[idx].set(jnp.einsum("ci,cij->cj", f[:, 1:3], frame[:, 1:3]))
        world = world.at[idx].set(jnp.einsum("ci,cij->cj", f[:, :3], frame))
    return ContactForces(normal, normal_vec, tangent, world)


class StickyGrasp:
    """``__call__(d0, d1, anchor_pose) -> d1``: the substep ``d0 -> d1`` with every held cube stuck to the gripper;
    ``hold`` also returns ``squeeze(d1)``; ``squeeze(d)``: the pads' grip on a cube (for PhysX's squeeze-driven arm
    drift, ``RobotSpec.grasp_drift``).

    ``pads``: the two pad geoms; ``cubes``: per cube its (geom, free-joint qpos address, dof address, body);
    ``anchor_pose(qpos) -> (pos, quat)``: the world pose of the frame a held cube moves with."""

    def __init__(self, sys, m: mujoco.MjModel, pads: Sequence[int], cubes: Sequence[tuple]):
        if len(pads) != 2 or min(pads) < 0:
            raise ValueError(f"StickyGrasp needs two pad geoms, got {list(pads)}")
        self.sys = sys
        self.pads = tuple(int(p) for p in pads)
        self.cubes = [tuple(int(x) for x in c) for c in cubes]
        half = np.asarray(m.geom_size)[list(self.pads)]
        self.radius = float(np.min(half[:, [0, 2]]))  # the pad's in-plane half extents (its y is the thin axis)
        self.mass = [float(m.body_mass[b]) for _, _, _, b in self.cubes]
        self.inertia = [np.asarray(m.body_inertia[b], np.float64) for _, _, _, b in self.cubes]
        for _, _, _, b in self.cubes:
            if np.any(np.abs(np.asarray(m.body_iquat[b]) - np.array([1.0, 0, 0, 0])) > 1e-9):
                raise ValueError("StickyGrasp assumes cubes whose principal axes are the body axes")
        self.dt = float(m.opt.timestep)
        # a cube this close to another surface counts as touching it: the Robotiq pads close along an arc and lift
        # a cube on the table by ~0.3 mm as they pinch it, and a cube stuck there would hover at an off-centre
        # grasp (held-out gripper-on-cube steps: outer knuckle 10 % -> 29 % off ManiSkill's motion)
        self.clearance = 1e-3

    def _pinch(self, d, forces, geom):
        """For one cube: each pad's normal force on it, the pads' summed tangential force on it, whether the two
        pads pinch it (both press, from roughly opposite sides: their pushes within 60 degrees of antiparallel;
        PushCube's closed gripper presses one face with both pads), and whether anything else touches it (within
        ``clearance``)."""
        c = d._impl.contact
        normal, normal_vec, tangent, _ = forces
        on_cube = (c.dist < 0) & ((c.geom[:, 0] == geom) | (c.geom[:, 1] == geom))
        sign = jnp.where(c.geom[:, 1] == geom, 1.0, -1.0)[:, None]  # the forces as they act on the cube
        on_pad = [on_cube & ((c.geom[:, 0] == p) | (c.geom[:, 1] == p)) for p in self.pads]
        f = [jnp.sum(jnp.where(m_, normal, 0.0)) for m_ in on_pad]
        push = [jnp.sum(jnp.where(m_[:, None], sign * normal_vec, 0.0), 0) for m_ in on_pad]
        either = on_pad[0] | on_pad[1]
        f_t = jnp.sum(jnp.where(either[:, None], sign * tangent, 0.0), 0)
        opposed = jnp.dot(push[0], push[1]) < -0.5 * jnp.linalg.norm(push[0]) * jnp.linalg.norm(push[1])
        pinched = (f[0] > 0) & (f[1] > 0) & opposed
        near = (c.dist < self.clearance) & ((c.geom[:, 0] == geom) | (c.geom[:, 1] == geom))
        others = jnp.any(near & ~either)
        mu = jnp.max(jnp.where(either, c.friction[:, 0], 0.0))
        return f, f_t, pinched, others, mu

    def squeeze(self, d, forces=None) -> jax.Array:
        """How hard the pads pinch a cube in ``d``'s last solve: per pinched cube the smaller of the two pads'
        normal forces on it (0 where not pinched), the largest over cubes (N).  ``forces``: ``contact_forces(sys, d)``
        where the caller has them already."""
        if d._impl.contact.dist.shape[0] == 0:
            return jnp.zeros(())
        forces = contact_forces(self.sys, d) if forces is None else forces
        out = jnp.zeros(())
        for geom, _, _, _ in self.cubes:
            f, _, pinched, _, _ = self._pinch(d, forces, geom)
            out = jnp.maximum(out, jnp.where(pinched, jnp.minimum(f[0], f[1]), 0.0))
        return out

    def __call__(self, d0, d1, anchor_pose):
        return self.hold(d0, d1, anchor_pose)[0]

    def hold(self, d0, d1, anchor_pose):
        """``(d1 with every held cube stuck, squeeze(d1))`` from one evaluation of the contact forces: the env's
        substep needs both, and the forces are most of the model's cost.  (The squeeze reads contact fields and
        the solve's forces, which the transport leaves alone, so it is that of the returned data too.)"""
        if d1._impl.contact.dist.shape[0] == 0:
            return d1, jnp.zeros(())
        forces = contact_forces(self.sys, d1)
        h0p, h0q = anchor_pose(d0.qpos)
        h1p, h1q = anchor_pose(d1.qpos)
        inv0 = mjx_math.quat_inv(h0q)
        dq = mjx_math.quat_mul(h1q, inv0)
        axis, angle = mjx_math.quat_to_axis_angle(dq)
        w_world = axis * angle / self.dt
        qpos, qvel = d1.qpos, d1.qvel
        for (geom, a, v, _), mass, inertia in zip(self.cubes, self.mass, self.inertia, strict=True):
            (f_l, f_r), f_t, pinched, others, mu = self._pinch(d1, forces, geom)
            c0p, c0q = d0.qpos[a : a + 3], d0.qpos[a + 3 : a + 7]
            c1p = h1p + mjx_math.rotate(mjx_math.rotate(c0p - h0p, inv0), h1q)
            c1q = mjx_math.normalize(mjx_math.quat_mul(dq, c0q))
            v_rig = (c1p - c0p) / self.dt
            w_rig = mjx_math.rotate(w_world, mjx_math.quat_inv(c1q))  # free joints keep angular velocity local
            force = mass * (v_rig - qvel[v : v + 3]) / self.dt
            torque = jnp.asarray(inertia) * (w_rig - qvel[v + 3 : v + 6]) / self.dt
            cap = mu * (f_l + f_r)
            stick = (
                pinched
                & ~others
                & (jnp.linalg.norm(f_t + force) <= cap)
                & (jnp.linalg.norm(torque) <= cap * self.radius)
            )
            qpos = jnp.where(stick, qpos.at[a : a + 3].set(c1p).at[a + 3 : a + 7].set(c1q), qpos)
            qvel = jnp.where(stick, qvel.at[v : v + 3].set(v_rig).at[v + 3 : v + 6].set(w_rig), qvel)
        return d1.replace(qpos=qpos, qvel=qvel), self.squeeze(d1, forces)
