"""The robot's joint drives inside one MJX physics substep, emulating PhysX's (ManiSkill's simulator).

PhysX drives every joint with an implicit, force-limited spring-damper f = kp (q_t - q') + kd (v_t - v') at the
*new* state, and solves it with an unconverged TGS iteration. MuJoCo has neither a clamped implicit drive nor that
solver, so :class:`JointDrives` writes the drive into the substep itself, one of two ways (``RobotSpec.
drive_scheme``): ``resolve`` (the Panda's first port: re-solve the velocity update with the drive implicit) or
``armature`` (the drive as added inertia the constraint solve sees; optional TGS emulation of the arm,
``drive_solver_iterations``, and of the Robotiq's closed linkage, :mod:`envs.tasks.physics`). The evidence for
each modelling choice is in the methods' docstrings and ``lab/notes/xarm6_gripper.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import smooth as mjx_smooth
from mujoco.mjx._src import solver as mjx_solver

from envs.robots.base import RobotSpec
from envs.tasks.physics import LinkageServo

SCHEMES = ("resolve", "armature")


class DriveSettings(NamedTuple):
    """The drives of one constraint solve: explicit force estimate, force limit, damping D = kd + dt kp, and the
    linkage sides that get a plain force instead (``forced``, None without a linkage) with that force."""

    f_exp: jax.Array
    flim: jax.Array
    D: jax.Array
    forced: jax.Array | None = None
    f_forced: jax.Array | None = None


class JointDrives:
    """The drives of one robot in one scene: gains and limits, the scheme, and the linkage servo if any.

    ``pads`` / ``obstacles``: the gripper's pad geoms and the geoms they may close on (the linkage servo's gap
    checks); ``mj_model``: the scene's compiled MuJoCo model (``sys`` is its MJX copy).
    """

    def __init__(self, sys, robot: RobotSpec, *, pads, obstacles, mj_model, yield_above: float = 0.0):
        if robot.drive_scheme not in SCHEMES:
            raise ValueError(f"unknown drive_scheme {robot.drive_scheme!r}; valid: {', '.join(SCHEMES)}")
        if robot.drive_solver_iterations is not None and robot.drive_scheme != "armature":
            raise ValueError("drive_solver_iterations needs drive_scheme='armature'")
        self.sys, self.nr, self.scheme = sys, robot.nq, robot.drive_scheme
        self.solver_iterations = robot.drive_solver_iterations
        self.kp = jnp.asarray(robot.drive_kp)
        self.kd = jnp.asarray(robot.drive_kd)
        self.flim = jnp.asarray(robot.drive_force_limit)
        self.arm_mask = jnp.arange(robot.nq) < robot.arm_dofs
        self.linkage = None
        if getattr(robot, "linkage_drive", None) is not None:
            if robot.drive_scheme != "armature":
                raise ValueError("linkage_drive needs drive_scheme='armature'")
            self.linkage = LinkageServo(
                robot.linkage_drive,
                mj_model,
                self.nr,
                robot.drive_kp,
                robot.drive_kd,
                robot.drive_force_limit,
                pads=pads,
                obstacles=obstacles,
                yield_above=yield_above,
            )

    def substep(self, d: mjx.Data, q_t: jax.Array, v_t: jax.Array, f_ext: jax.Array | None = None) -> mjx.Data:
        """One physics substep of the whole scene under the drives' position / velocity targets.  ``f_ext``: an
        extra generalised force on the robot joints [nq] for this substep (``armature`` only)."""
        if self.scheme == "armature":
            return self.armature(d, q_t, v_t, f_ext)
        if f_ext is not None:
            raise ValueError("f_ext needs drive_scheme='armature'")
        return self.resolve(d, q_t, v_t)

    def armature(self, d: mjx.Data, q_t: jax.Array, v_t: jax.Array, f_ext: jax.Array | None = None) -> mjx.Data:
        """The same clamped implicit drive, written so that *equality constraints* see it (xArm6/Robotiq).

        ``resolve`` re-solves the velocity update with the constraint forces of the explicit
        estimate held fixed; on a closed linkage (the Robotiq's four-bar ``connect``s) the stiff implicit
        knuckle drive and the light passive links then disagree and the loops drift apart by centimetres.
        Linearly implicit damping is exactly added inertia: (M + dt D) a = tau + b - D v with
        D = kd + dt kp, so an unsaturated drive adds ``dt * D`` to the diagonal of M and applies ``b - D v``
        and MuJoCo's constraint/contact solve sees the implicit drive; a saturated drive applies
        +-force_limit and adds nothing.  Position stage (kinematics, M, collisions, constraint rows) runs
        once; the constraint solve runs twice: (1) saturation predicted from the diagonal of M as if the
        joint moved freely, |b - D v| M_ii / (M_ii + dt D) > limit; (2) joints whose realized implicit force
        b - D (v + dt a) exceeds the limit (blocked by contacts, e.g. fingers on a cube) are switched to
        saturated and the solve is repeated.  With a linkage, the second solve's gripper settings come from a
        second emulation that knows the arm's velocity change of the first solve (``LinkageServo.servo``), and
        only servo sides that missed their target by more than ``servo_slack`` count as blocked.
        """
        nr, dt, sys = self.nr, self.sys.opt.timestep, self.sys
        q, v = d.qpos[:nr], d.qvel[:nr]
        D = self.kd + dt * self.kp
        f_exp = self.kp * (q_t - q) + self.kd * v_t - D * v
        d = d.replace(qfrc_applied=jnp.zeros(sys.nv))
        d = mjx_forward.fwd_position(sys, d)
        d = mjx_forward.fwd_velocity(sys, d)
        d = mjx_forward.fwd_actuation(sys, d)
        M = d._impl.M
        mdiag = jnp.diagonal(M)[:nr]
        base = DriveSettings(f_exp, self.flim, D)
        if self.linkage is not None:  # closed-linkage gripper: PhysX's TGS emulated per side (envs.tasks.physics)
            fexp_fn = lambda kp, kd, vt: kp * (q_t - q) + kd * vt - (kd + dt * kp) * v  # noqa: E731
            link = self.linkage.prepare(d, M, dt)

            def linkage_drive(dv_arm):
                # the sides' emulated step (w, dq) and the drive settings of the solve that realises it
                with jax.named_scope("linkage_tgs"):
                    w, extra, dq, f_net, sat = self.linkage.servo(link, q_t, dt, dv_arm)
                    kp, kd, _, fl, fe, forced, ff = self.linkage.drive(
                        self.kp, self.kd, v_t, self.flim, fexp_fn, w, extra, f_net, sat
                    )
                return (w, dq), DriveSettings(fe, fl, kd + dt * kp, forced, ff)

            (w_link, dq_link), base = linkage_drive(None)
        f_exp, D = base.f_exp, base.D

        def drive(sat, cfg):
            # (robot joint force, added inertia) of the drives, given which of them saturate
            f_sat = jnp.sign(cfg.f_exp) * cfg.flim
            if cfg.forced is not None:  # linkage sides whose emulated drive saturates: their net force, no damping
                sat, f_sat = sat | cfg.forced, jnp.where(cfg.forced, cfg.f_forced, f_sat)
            f = jnp.where(sat, f_sat, cfg.f_exp)
            return (f if f_ext is None else f + f_ext), jnp.where(sat, 0.0, dt * cfg.D)

        def solve(sat, cfg, f_extra=0.0, warm=None):
            f, added = drive(sat, cfg)
            f = f + f_extra
            extra = jnp.zeros(sys.nv).at[:nr].set(added)
            dd = d.tree_replace({"_impl.M": M + jnp.diag(extra)})
            if warm is not None:  # the solver starts from ``warm`` where that costs less than qacc_smooth
                dd = dd.replace(qacc_warmstart=warm)
            dd = mjx_smooth.factor_m(sys, dd)
            dd = dd.replace(qfrc_applied=jnp.zeros(sys.nv).at[:nr].set(f))
            dd = mjx_forward.fwd_acceleration(sys, dd)
            with jax.named_scope("solve"):  # the name mjx.forward gives its own constraint solve
                dd = mjx_solver.solve(sys, dd)
            return dd

        sat1 = jnp.abs(f_exp * mdiag / (mdiag + dt * D + 1e-12)) > base.flim
        tgs = self.solver_iterations is not None
        if tgs:
            Mr = M[:nr, :nr]
            free = (d.qfrc_passive - d.qfrc_bias)[:nr]
            with jax.named_scope("drive_tgs"):
                v_tgs, dq_tgs = self.tgs_free_velocity(Mr, free, q, v, q_t, v_t)
            solve_exact = solve

            def solve(sat, cfg, warm=None):
                # an extra arm force that moves the free-space solution of this solve onto PhysX's:
                # f = (M + dt D)(v_tgs - v_exact) / dt on the arm joints, so contacts see it as a force
                f, added = drive(sat, cfg)
                A = Mr + jnp.diag(added)
                v_exact = v + dt * jnp.linalg.solve(A, f + free)
                dv = jnp.where(self.arm_mask, v_tgs - v_exact, 0.0)
                return solve_exact(sat, cfg, A @ dv / dt, warm)

        d1 = solve(sat1, base)
        f_real = f_exp - dt * D * d1.qacc[:nr]
        over = jnp.abs(f_real) > base.flim
        if self.linkage is None:
            d2 = mjx.euler(sys, solve(sat1 | over, base))
        else:
            # the arm's velocity change in the first solve shakes the light fingers (PhysX's articulation couples
            # them through the hand): the sides are emulated again with it, for the second solve, which starts
            # where the first ended (2 Newton iterations alone do not close a four-bar loop that starts off its
            # manifold with a joint past its limit, as ManiSkill's reset leaves it)
            (w_link, dq_link), cfg2 = linkage_drive(jnp.where(self.arm_mask, dt * d1.qacc[:nr], 0.0))
            d2 = mjx.euler(sys, solve(sat1 | self.linkage.blocked(over, f_real, base.forced), cfg2, warm=d1.qacc))
        if tgs:
            # PhysX integrates positions every substep (q += h v_k): shift the arm joints by the difference
            # between that and Euler's dt * v' (free-space emulation, ~1e-4 rad)
            d2 = d2.replace(qpos=d2.qpos.at[:nr].add(jnp.where(self.arm_mask, dq_tgs, 0.0)))
        if self.linkage is not None:
            qpos = d2.qpos.at[:nr].add(self.linkage.position_shift(d2.qvel, w_link, dq_link, dt))
            qpos, qvel = self.linkage.project(qpos, d2.qvel, M)
            d2 = d2.replace(qpos=qpos, qvel=qvel)
        return d2

    def tgs_free_velocity(self, Mr, free, q, v, q_t, v_t):
        """Robot velocity after one physics step in free space as PhysX's unconverged TGS solve gives it,
        and its position correction relative to Euler's ``q + dt v'``.

        PhysX (TGS, ``solver_position_iterations`` N = 15 in ManiSkill) does not solve the coupled implicit
        drives exactly: it takes N substeps of h = dt / N, and in each one visits every joint drive once
        (Gauss-Seidel, root to leaf), giving joint j the implicit spring-damper impulse
        ``(kp h (q_t - q_j - h v_j) + kd h (v_t - v_j)) / (1 + r_j (kd h + kp h^2))`` with r_j = [M^-1]_jj
        (the joint's response with every other joint free), after which the whole chain responds through
        M^-1, and it integrates positions every substep.  A drive's impulse over the step is clamped to
        force_limit * dt.  On the Panda the light wrist joints snap to their targets while the heavy base
        joint (~3-5 kg m^2 about joint 1, kd = 100) lags: the recorded sweep episode 1 lags our exact
        solve by up to 4.9 mrad on joint 1 (4.7 % of its motion).  Measured in ManiSkill itself: raising
        the articulation's position iterations 15 -> 50 -> 255 moves joint 1 by 3.3 % / 4.4 % of its motion,
        towards our exact answer (255: 0.33 % from it).  This emulation (numpy first) reproduces the
        recorded sweeps to 0.18 % and the two contact-free random-action episodes to 0.3 % (clamping the
        accumulated impulse matched better than clamping each substep's, 0.7 %).  Coriolis forces act first,
        as in PhysX's unconstrained velocity (gravity is compensated by gravcomp).
        """
        nr, dt = self.nr, self.sys.opt.timestep
        n_it = int(self.solver_iterations)
        h = dt / n_it
        kp, kd, cap = self.kp, self.kd, self.flim * dt
        Minv = jnp.linalg.inv(Mr)
        denom = 1.0 + jnp.diagonal(Minv) * (h * kd + h * h * kp)

        def substep(carry, _):
            qs, vs, acc = carry
            for j in range(nr):
                dp = (kp[j] * h * (q_t[j] - qs[j] - h * vs[j]) + kd[j] * h * (v_t[j] - vs[j])) / denom[j]
                new = jnp.clip(acc[j] + dp, -cap[j], cap[j])
                vs = vs + Minv[:, j] * (new - acc[j])
                acc = acc.at[j].set(new)
            return (qs + h * vs, vs, acc), None

        v0 = v + dt * (Minv @ free)  # free: the robot's passive minus bias forces
        (q_tgs, v_tgs, _), _ = jax.lax.scan(substep, (q, v0, jnp.zeros(nr)), None, length=n_it)
        return v_tgs, (q_tgs - q) - dt * v_tgs

    def resolve(self, d: mjx.Data, q_t: jax.Array, v_t: jax.Array) -> mjx.Data:
        """One 0.01 s substep with PhysX-style joint drives.

        PhysX solves each drive implicitly: f = kp (q_t - q') + kd (v_t - v') at the *new* state
        (q' = q + dt v'), clamped to the force limit.  With kd = 100 and link inertias down to ~1e-2 kg m^2
        an explicit drive would blow up at dt = 0.01, and MuJoCo's ``implicitfast`` cannot clamp (it keeps
        the damping derivative even when the force saturates).  So we (1) apply the explicit estimate as
        ``qfrc_applied`` (the contact solve sees it), (2) re-solve the velocity update implicitly,
        (3) for drives whose implicit force exceeds the limit, re-solve with that joint's force fixed at
        the limit (no implicit damping), which is exactly a clamped implicit drive.
        """
        nr, dt = self.nr, self.sys.opt.timestep
        q, v = d.qpos[:nr], d.qvel[:nr]
        D = self.kd + dt * self.kp  # f(v') = b - D v'
        b = self.kp * (q_t - q) + self.kd * v_t
        f0 = jnp.clip(b - D * v, -self.flim, self.flim)
        d = d.replace(qfrc_applied=jnp.zeros(self.sys.nv).at[:nr].set(f0))
        d = mjx.forward(self.sys, d)
        M = mjx.full_m(self.sys, d)
        base = (d.qfrc_smooth + d.qfrc_constraint).at[:nr].add(-f0)
        pad = jnp.zeros(self.sys.nv - nr)

        def solve(Dm, f):
            A = M + dt * jnp.diag(jnp.concatenate([Dm, pad]))
            return jax.scipy.linalg.solve(A, base.at[:nr].add(f), assume_a="pos")

        a1 = solve(D, b - D * v)
        f1 = b - D * (v + dt * a1[:nr])
        sat = jnp.abs(f1) > self.flim
        a2 = solve(jnp.where(sat, 0.0, D), jnp.where(sat, jnp.sign(f1) * self.flim, b - D * v))
        return mjx.euler(self.sys, d.replace(qacc=a2))
