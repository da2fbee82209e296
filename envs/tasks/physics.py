"""PhysX drive emulation for closed-linkage grippers (the xArm6's Robotiq 2F-85), used by ``CubeTaskEnv``.

Why (evidence in ``lab/notes/xarm6_gripper.md``).  ManiSkill drives each Robotiq side through
one joint, the outer knuckle (stiffness 1e5, damping 2000, force limit 0.1 N m, PhysX joint friction 1), and closes
the four-bar loop with a maximal-coordinate D6 joint.  CPU PhysX 5.3.1 solves that with TGS, 15 position
iterations of h = dt / 15 and one velocity iteration, and three things in that solve set how fast the gripper
moves; none of them is an exact implicit drive, which is what ``envs.tasks.drives.JointDrives.armature`` integrates:

  * **Joint friction** (``DyFeatherstoneArticulation.cpp``, ``setupInternalConstraintsRecursive`` and
    ``solveInternalJointConstraintRecursive``): every iteration, before the drive, a friction row tries to stop the
    joint with an impulse capped at ``coefficient * |F_trans| * h``, where ``|F_trans| = |force| + |torque|`` of
    the spatial force the joint transmits to its subtree in the *unconstrained* motion of the step (Coriolis and
    centripetal loads, no drives, no loop, no contacts; torque about the child link's centre of mass), computed
    once at the start of the step.  TGS does not accumulate it (``frictionForceCoefficient = 0``), so every one of
    the 16 iterations applies it afresh.  With coefficient 1 and a 0.1 N m drive this caps a closing gripper at
    ~8-9 rad/s: the centripetal load of the spinning finger grows as omega^2.
  * **The drive's force limit** applies to the impulse accumulated over the step (``maxForce * dt``,
    ``eDRIVE_LIMITS_ARE_FORCES``); a saturated drive spends it in the first iteration, so the gripper runs fast
    early in the step and friction brakes it over the rest: positions move by ~the mean of the velocities with and
    without friction, not by ``dt`` times the final one.
  * **Substepped implicit drive**: each iteration is an implicit spring-damper step of h; for these light links
    it is the overdamped limit, err -> err * (1 - h kp / (kd + h kp)) per iteration, 0.611 per physics step against
    0.667 for one implicit step of dt, and the final velocity is (kp / kd) * err.

``LinkageDrive`` emulates that solve in closed form for each side as one degree of freedom along the four-bar
manifold (effective inertia ``s^T M s``, ``s`` the joint pattern of a parallelogram: the passive joints follow the
driven one with coefficients +-1), in free space.  The MuJoCo solve then runs the driven joint as a stiff implicit
*velocity servo* aimed at the emulated end-of-step velocity, force-limited at the drive's limit plus the friction
cap (so a finger blocked by a cube squeezes with the drive's 0.1 N m, as in PhysX), and the position difference
between PhysX's substep integration and Euler's ``dt * v'`` is added along the manifold, scaled by how much of the
emulated free motion the solve realised (0 when a cube blocks the fingers).  The arm's own velocity change in the
step shakes the 13-27 g fingers (a hand accelerated along the closing direction opens one side and closes the
other): the sides are emulated a second time with that reaction in their start velocity, once the first MuJoCo
solve has given the arm's motion (``servo(..., dv_arm)``), so that the capped drive and friction act on it as in
PhysX.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import math as mjx_math

from envs.robots.base import LinkageDrive


class TransmittedForce:
    """|force| + |torque about the child's centre of mass| that each driven joint transmits to its subtree in the
    unconstrained motion (``qacc_u``, no gravity): PhysX's ``getTransmittedForce(link).magnitude()``.

    In MuJoCo's com-based frame every spatial vector is taken at the same point (the root's subtree centre of mass),
    so a subtree's force is the plain sum of its bodies' ``cinert * cacc + cvel x* (cinert * cvel)``.
    """

    def __init__(self, m: mujoco.MjModel, joints):
        parent = np.asarray(m.body_parentid)

        def ancestors(b):
            out = []
            while b > 0:
                out.append(b)
                b = parent[b]
            return out

        self.child = np.array([m.jnt_bodyid[j] for j in joints])
        sub = [[b for b in range(m.nbody) if c in ancestors(b)] for c in self.child]
        self.bodies = np.array(sorted({b for s in sub for b in s}))
        self.in_sub = np.array([[b in s for b in self.bodies] for s in sub], np.float64)  # [joints, bodies]
        dof_body = np.asarray(m.dof_bodyid)
        self.anc_dofs = np.array(
            [[dof_body[i] in ancestors(b) for i in range(m.nv)] for b in self.bodies], np.float64
        )  # [bodies, nv]
        self.root = np.asarray(m.body_rootid)[self.child]

    def __call__(self, d, qacc_u: jax.Array) -> jax.Array:
        per_dof = d.cdof_dot * d.qvel[:, None] + d.cdof * qacc_u[:, None]  # [nv, 6]
        cacc = jnp.asarray(self.anc_dofs) @ per_dof  # [bodies, 6]: (angular, linear), no gravity (PhysX: disabled)
        cinert, cvel = d._impl.cinert[self.bodies], d.cvel[self.bodies]

        def frc(i, a, v):
            return mjx_math.inert_mul(i, a) + mjx_math.motion_cross_force(v, mjx_math.inert_mul(i, v))

        f = jnp.asarray(self.in_sub) @ jax.vmap(frc)(cinert, cacc, cvel)  # [joints, 6]: (torque, force) at ref
        ref = d.subtree_com[self.root]
        com = d.xipos[self.child]
        torque = f[:, :3] + jnp.cross(ref - com, f[:, 3:])
        return jnp.linalg.norm(f[:, 3:], axis=-1) + jnp.linalg.norm(torque, axis=-1)


def emulate_side(
    theta, omega, target, inertia, kp, kd, force_limit, friction_cap, dt, iterations, vel_iterations, dq_max=None
):
    """PhysX TGS on one linkage dof (all arguments may be arrays of sides).

    Per position iteration of h = dt / iterations: friction (stop the joint, impulse <= friction_cap), the
    implicit drive on the impulse accumulated this step (clamped to force_limit * dt), a speculative contact that
    stops the closing motion where it would reach an obstacle (``dq_max``: the position change left before the
    fingers touch one; None: free space), position += h * omega; then ``vel_iterations`` friction-only
    iterations.  Returns (end velocity, position change over the step, whether the drive ends the step at its
    force limit, and the impulses of the drive, of friction and of the speculative contact over the step).
    """
    h = dt / iterations
    a = h * (h * kp + kd)
    x = 1.0 / (1.0 + a / inertia)
    cap = force_limit * dt
    err0 = target - theta

    def friction(w, jf):
        f = jnp.clip(-w * inertia, -friction_cap, friction_cap)
        return w + f / inertia, jf + f

    def it(carry, _):
        w, acc, dq, jf, js = carry
        w, jf = friction(w, jf)
        new = jnp.clip(acc - x * a * w + x * kp * h * (err0 - dq), -cap, cap)
        w = w + (new - acc) / inertia
        if dq_max is not None:
            stop = jnp.minimum(w, (dq_max - dq) / h)
            js, w = js + inertia * (stop - w), stop
        return (w, new, dq + h * w, jf, js), None

    zero = jnp.zeros_like(theta)
    (w, acc, dq, jf, js), _ = jax.lax.scan(it, (omega, zero, zero, zero, zero), None, length=iterations)
    for _ in range(vel_iterations):
        w, jf = friction(w, jf)
    return w, dq, jnp.abs(acc) >= cap * (1.0 - 1e-6), acc, jf, js


class PadGaps:
    """How far each side may close before its pad touches an obstacle (a cube), as PhysX's speculative contacts
    see it: PhysX generates contacts within ``contact_offset`` (2 cm in ManiSkill) and stops a pad at the surface
    inside the step, where MuJoCo only sees a contact once the geoms overlap, so a finger closing at ~8 rad/s
    (5 mm per substep) would go up to a substep's travel into the cube and knock it about.

    Box pad against box obstacle, along the pad's closing normal (its thin axis, pointing at the other pad): the
    separating-axis gap, counted only where the obstacle overlaps the pad's face and lies on the closing side;
    divided by the rate at which the side's manifold coordinate moves the pad centre along that normal."""

    def __init__(self, m: mujoco.MjModel, spec: LinkageDrive, pads, obstacles):
        self.pads = np.asarray(pads)
        self.obst = np.asarray(obstacles)
        self.pad_half = np.asarray(m.geom_size)[self.pads]  # [sides, 3]
        self.obst_half = np.asarray(m.geom_size)[self.obst]  # [obstacles, 3]
        parent = np.asarray(m.body_parentid)
        dof_body = np.asarray(m.dof_bodyid)
        rows = []
        for side, g in zip(spec.sides, self.pads, strict=True):
            anc, b = set(), int(m.geom_bodyid[g])
            while b > 0:
                anc.add(b)
                b = parent[b]
            rows.append([(j, c) for j, c in side if dof_body[j] in anc])  # the side's dofs that move the pad
        self.rate_dofs = rows
        self.root = np.asarray(m.body_rootid)[np.asarray(m.geom_bodyid)[self.pads]]

    def __call__(self, d) -> jax.Array:
        cp, Rp = d.geom_xpos[self.pads], d.geom_xmat[self.pads]  # [sides, 3], [sides, 3, 3]
        co, Ro = d.geom_xpos[self.obst], d.geom_xmat[self.obst]
        other = cp[::-1]
        out = []
        for i in range(len(self.pads)):
            y = Rp[i][:, 1]
            n = y * jnp.sign(jnp.dot(y, other[i] - cp[i]))
            rel = co - cp[i]  # [obstacles, 3]

            def support(axis):  # [obstacles]: the obstacle boxes' half extent along a world axis
                return jnp.sum(self.obst_half * jnp.abs(jnp.einsum("k,okj->oj", axis, Ro)), -1)

            inside = rel @ n > 0
            for k in (0, 2):
                a = Rp[i][:, k]
                inside &= jnp.abs(rel @ a) <= self.pad_half[i, k] + support(a)
            gap = rel @ n - self.pad_half[i, 1] - support(n)
            ref = d.subtree_com[self.root[i]]
            u = sum(c * (d.cdof[j, 3:] + jnp.cross(d.cdof[j, :3], cp[i] - ref)) for j, c in self.rate_dofs[i])
            rate = jnp.dot(n, u)
            dq = jnp.where(inside & (rate > 1e-6), jnp.maximum(gap, 0.0) / jnp.maximum(rate, 1e-6), 1e3)
            out.append((jnp.min(dq), jnp.min(jnp.where(inside, gap, 1e3))))
        return jnp.stack([o[0] for o in out]), jnp.stack([o[1] for o in out])


class SideState(NamedTuple):
    """What the emulation of one substep needs, per side unless stated (``LinkageServo.prepare``)."""

    Mr: jax.Array  # the robot's mass matrix [nr, nr]
    inertia: jax.Array  # s^T M s along the side's manifold
    theta: jax.Array  # the driven joint's position
    omega: jax.Array  # its velocity after the step's free (Coriolis) motion
    cap: jax.Array  # the friction impulse cap per iteration
    dq_max: jax.Array | None  # the position change left before a pad touches an obstacle (None: no obstacles)
    gap: jax.Array | None  # the pad's gap to the nearest obstacle


class LinkageServo:
    """Per-substep glue between ``LinkageDrive`` and ``envs.tasks.drives.JointDrives.armature`` (built once per env)."""

    def __init__(
        self,
        spec: LinkageDrive,
        m: mujoco.MjModel,
        nr: int,
        kp,
        kd,
        force_limit,
        pads=None,
        obstacles=(),
        yield_above: float = 0.0,
    ):
        self.spec = spec
        self.yield_above = yield_above
        self.gaps = PadGaps(m, spec, pads, obstacles) if pads is not None and len(obstacles) else None
        self.nr = nr
        self.driven = np.array(spec.driven)
        self.s = jnp.asarray(spec.patterns(nr))  # [sides, nr]
        self.kp, self.kd, self.flim = (np.asarray(x)[self.driven] for x in (kp, kd, force_limit))
        self.ftrans = TransmittedForce(m, spec.driven)
        self.side_joints = np.array([[j for j, _ in side] for side in spec.sides])  # [sides, k]
        self.side_coef = jnp.asarray([[c for _, c in side] for side in spec.sides])
        jnt = [int(np.nonzero(np.asarray(m.jnt_dofadr) == j)[0][0]) for j in self.driven]
        self.range = np.asarray(m.jnt_range)[jnt]  # [sides, 2]: the driven joints' limits

    def prepare(self, d, M: jax.Array, dt: float) -> SideState:
        """What the emulation needs from ``d`` (after ``fwd_velocity``, free of drives; M its mass matrix), computed
        once per substep."""
        nr, sp = self.nr, self.spec
        Mr = M[:nr, :nr]
        free = (d.qfrc_passive - d.qfrc_bias)[:nr]  # gravity is compensated: -Coriolis
        qacc_u = jnp.zeros(d.qvel.shape[0]).at[:nr].set(jnp.linalg.solve(Mr, free))
        F = self.ftrans(d, qacc_u)
        inertia = jnp.einsum("si,ij,sj->s", self.s, Mr, self.s)
        theta, v = d.qpos[self.driven], d.qvel[self.driven]
        omega = v + dt * (self.s @ free) / inertia
        cap = sp.friction * F * (dt / sp.iterations)
        dq_max, gap = (None, None) if self.gaps is None else self.gaps(d)
        return SideState(Mr, inertia, theta, omega, cap, dq_max, gap)

    def servo(self, prep: SideState, q_t: jax.Array, dt: float, dv_arm: jax.Array | None = None):
        """Emulates every side from ``prepare``'s values; ``dv_arm`` [nr] (zero off the arm): the arm's velocity
        change over the step, whose reaction moves each free side by ``-s^T M dv_arm / (s^T M s)`` at the start of
        the step (the arm's stiff drives act in PhysX's first iterations).

        Returns per side (end velocity w, the friction the step may spend as a force, position change dq, the net
        force along the manifold that reaches w in free space, and whether the emulated drive ends saturated)."""
        Mr, inertia, theta, omega, cap, dq_max, gap = prep
        if dv_arm is not None:
            omega = omega - (self.s @ (Mr @ dv_arm)) / inertia
        n, nv = self.spec.iterations, self.spec.velocity_iterations
        w, dq, sat, j_drive, j_fric, j_spec = emulate_side(
            theta, omega, q_t[self.driven], inertia, self.kp, self.kd, self.flim, cap, dt, n, nv, dq_max
        )
        # the force a saturated side gets: its drive and friction, and the speculative contact only while MuJoCo
        # has no contact of its own there (pad still clear of the obstacle)
        f = j_drive + j_fric + (0.0 if gap is None else jnp.where(gap > 0, j_spec, 0.0))
        return w, (n + nv) * cap / dt, dq, f / dt, sat

    def drive(self, kp, kd, v_t, flim, f_exp_fn, w, extra_limit, f_net, sat):
        """Drive settings of the MuJoCo solve.  A side whose emulated drive ends the step unsaturated becomes an
        implicit velocity servo aimed at w, force-limited at the drive's limit plus the friction the step may spend
        (stiff against disturbances, as PhysX's implicit drive; a finger blocked by a cube squeezes with the
        drive's limit).  A side whose drive ends saturated gets the emulated net force as a plain force (as in
        PhysX, a saturated drive is not stiff).  Returns (kp, kd, v_t, flim, f_exp, forced joints, forced force).
        """
        i = self.driven
        kp, kd = kp.at[i].set(0.0), kd.at[i].set(self.spec.servo_damping)
        v_t, flim = v_t.at[i].set(w), flim.at[i].add(extra_limit)
        forced = jnp.zeros(self.nr, bool).at[i].set(sat)
        f_forced = jnp.zeros(self.nr).at[i].set(f_net)
        return kp, kd, v_t, flim, f_exp_fn(kp, kd, v_t), forced, f_forced

    def blocked(self, over: jax.Array, f_real: jax.Array, forced: jax.Array) -> jax.Array:
        """``over`` (joints whose realised implicit force exceeded the limit in a solve) restricted, on the driven
        joints, to the sides that were velocity servos in that solve (``forced``: those that got a plain force;
        their "implicit force" means nothing) and missed their target by more than ``servo_slack``: with kp = 0
        the servo's realised force is ``servo_damping * (w - v')``, so the limit alone would flag a 5e-5 rad/s
        miss, and the saturated force that follows (+-limit, signed by the explicit estimate) kicks a side that
        was meant to hold still by ~8 rad/s in one substep."""
        i = self.driven
        miss = jnp.abs(f_real[i]) / self.spec.servo_damping
        return over.at[i].set(over[i] & ~forced[i] & (miss > self.spec.servo_slack))

    def position_shift(self, qvel, w, dq, dt, scale=0.5):
        """PhysX's substep integration minus Euler's dt * v', along each side's manifold, scaled by the realised
        fraction of the emulated motion (~0 for a finger the MuJoCo solve found blocked; 1 when the emulation
        itself ends at rest, e.g. stopped at a cube's surface by the speculative contact)."""
        v = qvel[self.driven]
        frac = jnp.clip((v * w + scale**2) / (w * w + scale**2), 0.0, 1.0)
        return ((frac * (dq - dt * w))[:, None] * self.s).sum(0)

    def project(self, qpos, qvel, M):
        """Puts each side back on its manifold, within the driven joint's limits: the mass-weighted least-squares
        point (``argmin (q - s t)^T M (q - s t)`` over the side's joints) for positions, and likewise the
        velocities (momentum along the manifold kept).  PhysX closes the loop and enforces the limits at position
        level within each substep (ManiSkill's reset leaves both violated by ~0.02 rad and the first physics step
        snaps them shut, without velocity); MuJoCo's soft loop and limit constraints take ~3 control steps.
        With ``yield_above`` > 0, a side further than that many radians off its manifold (any joint) is left as
        it is: a loaded loop that yields through a soft equality (``PhysicsOptions.loop_yield_above``)."""
        out_q, out_v = qpos, qvel
        for i in range(len(self.driven)):
            j, c = self.side_joints[i], self.side_coef[i]
            Ms = M[np.ix_(j, j)]
            den = c @ Ms @ c
            t_free = (c @ Ms @ qpos[j]) / den
            t = jnp.clip(t_free, self.range[i, 0], self.range[i, 1])
            w = (c @ Ms @ qvel[j]) / den
            q_new, v_new = t * c, w * c
            if self.yield_above > 0:  # 0: every side, always (the default program, unchanged)
                keep = jnp.max(jnp.abs(qpos[j] - t_free * c)) > self.yield_above
                q_new, v_new = jnp.where(keep, qpos[j], q_new), jnp.where(keep, qvel[j], v_new)
            out_q, out_v = out_q.at[j].set(q_new), out_v.at[j].set(v_new)
        return out_q, out_v
