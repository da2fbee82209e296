"""``envs.tasks.physics``: the emulation of PhysX's TGS solve of a closed-linkage gripper drive.

Pure-function checks (no MJX step is compiled): the per-side emulation against closed forms, and the transmitted
joint force against MuJoCo's own recursive Newton-Euler (``mj_rnePostConstraint``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.robots import xarm6 as X
from envs.tasks import physics

DT, N = 0.01, 15
KP, KD, FLIM = 1e5, 2000.0, 0.1


def _emulate(theta, omega, target, inertia, cap, vel_it=1, dq_max=None, everything=False):
    f = jax.jit(
        lambda *a: physics.emulate_side(
            *a, KP, KD, FLIM, cap, DT, N, vel_it, None if dq_max is None else jnp.float32(dq_max)
        )
    )
    out = [np.asarray(x) for x in f(jnp.float32(theta), jnp.float32(omega), jnp.float32(target), jnp.float32(inertia))]
    return out if everything else out[:3]


def test_unsaturated_drive_is_the_substepped_overdamped_limit():
    """A light link near its target: err shrinks by (1 - h kp / (kd + h kp))^N per physics step (0.611, against
    0.667 for one implicit step of dt), and the end velocity is kp / kd times the remaining error."""
    w, dq, sat = _emulate(0.80, 0.0, 0.81, 1e-4, 0.0)
    h = DT / N
    rho = (1 - h * KP / (KD + h * KP)) ** N
    err_end = 0.01 - dq
    assert not sat
    assert abs(err_end / 0.01 - rho) < 2e-3, (err_end, rho)
    assert abs(w - (KP / KD) * err_end) / w < 0.05


def test_saturated_drive_spends_its_impulse_first_and_friction_brakes_the_rest():
    """Far from the target the drive's whole step impulse J (force limit * dt) goes in at the first iteration, after
    that iteration's friction row (which finds the joint at rest); friction (cap c per iteration) drains it in the
    other 14 position iterations and the velocity iteration: end velocity (J - 15 c) / I, and the position moves by
    dt * J/I - h * c/I * (0 + 1 + ... + 14)."""
    inertia, c = 1.3e-4, 2e-5
    J = FLIM * DT
    w, dq, sat = _emulate(0.0, 0.0, 0.81, inertia, 0.0)
    assert sat and abs(w - J / inertia) < 1e-3 * w and abs(dq - DT * J / inertia) < 1e-4
    w, dq, sat = _emulate(0.0, 0.0, 0.81, inertia, c)
    h = DT / N
    assert sat
    np.testing.assert_allclose(w, (J - 15 * c) / inertia, rtol=1e-4)
    np.testing.assert_allclose(dq, DT * J / inertia - h * c / inertia * N * (N - 1) / 2, rtol=1e-4)


def test_speculative_contact_stops_the_side_at_the_surface():
    """A finger closing at 8 rad/s with 0.02 rad left before the cube: it ends the step there, at rest, the drive
    pushing at its limit into the contact (whose impulse takes the finger's momentum and the drive's)."""
    inertia = 1.3e-4
    w, dq, sat, j_drive, j_fric, j_spec = _emulate(0.3, 8.0, 0.81, inertia, 0.0, dq_max=0.02, everything=True)
    assert abs(dq - 0.02) < 1e-6 and abs(w) < 1e-5 and sat
    np.testing.assert_allclose(j_drive, FLIM * DT, rtol=1e-6)
    np.testing.assert_allclose(j_spec, -(inertia * 8.0 + FLIM * DT), rtol=1e-4)
    w, dq, *_ = _emulate(0.3, 8.0, 0.81, inertia, 0.0, dq_max=1e3)
    assert dq > 0.05 and w > 8.0  # far from any obstacle: free space


def test_friction_never_reverses_a_joint():
    w, _, _ = _emulate(0.4, -0.5, 0.4, 1.3e-4, 1.0, vel_it=3)  # cap far above what stops it
    assert abs(w) < 1e-3


@pytest.fixture(scope="module")
def robot_model():
    m = mujoco.MjModel.from_xml_string(X.standalone_xml(with_actuators=False))
    m.opt.gravity[:] = 0
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EQUALITY) | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    m.body_gravcomp[:] = 0
    return m


def test_transmitted_force_matches_mujoco_rne(robot_model):
    """|force| + |torque about the child link's centre of mass| transmitted by each outer knuckle joint in the
    unconstrained motion, against ``mj_rnePostConstraint`` (cfrc_int) of the robot alone."""
    m = robot_model
    d = mujoco.MjData(m)
    ft = physics.TransmittedForce(m, X.LINKAGE_DRIVE.driven)
    mx = mjx.put_model(m)

    @jax.jit
    def ours(q, v):
        dx = mjx.make_data(mx).replace(qpos=q, qvel=v)
        dx = mjx.forward(mx, dx)  # no constraints, no gravity: qacc is the unconstrained acceleration
        return ft(dx, dx.qacc)

    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, m.nq)
        q[6:] = np.abs(q[6:]) * np.array([1, -1, 1, 1, -1, 1])
        v = rng.normal(0, 3, m.nv)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        mujoco.mj_rnePostConstraint(m, d)
        ref = []
        for j in X.LINKAGE_DRIVE.driven:
            b = m.jnt_bodyid[j]
            c = d.cfrc_int[b]
            p = d.subtree_com[m.body_rootid[b]]
            tau = c[:3] + np.cross(p - d.xipos[b], c[3:])
            ref.append(np.linalg.norm(c[3:]) + np.linalg.norm(tau))
        got = np.asarray(ours(jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32)))
        np.testing.assert_allclose(got, ref, rtol=2e-3, atol=1e-6)
        assert min(ref) > 1e-3  # a moving gripper does load its knuckles


def test_linkage_spec_is_the_parallelogram():
    s = X.LINKAGE_DRIVE.patterns(12)
    names = X.JOINT_NAMES
    for side, row in zip(("left", "right"), s, strict=True):
        assert row[names.index(f"{side}_outer_knuckle_joint")] == 1.0
        assert row[names.index(f"{side}_inner_knuckle_joint")] == 1.0
        assert row[names.index(f"{side}_inner_finger_joint")] == -1.0
        assert np.count_nonzero(row) == 3
    assert X.LINKAGE_DRIVE.friction == 1.0 and X.XARM6.linkage_drive is X.LINKAGE_DRIVE


def test_projection_closes_the_loop_within_the_limits():
    """An off-manifold side (as ManiSkill's reset noise leaves it) goes to the mass-weighted nearest point of the
    parallelogram manifold, clipped to the driven joint's range; velocities keep their momentum along it."""
    m = mujoco.MjModel.from_xml_string(X.standalone_xml(with_actuators=False))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    servo = physics.LinkageServo(X.LINKAGE_DRIVE, m, 12, X.XARM6.drive_kp, X.XARM6.drive_kd, X.XARM6.drive_force_limit)
    q = np.zeros(12)
    q[:6] = 0.3
    left, right = _side_joints("left"), _side_joints("right")
    q[left] = (0.40, -0.43, 0.45)
    q[right] = (-0.02, 0.015, 0.01)  # below the lower limit and off the manifold
    v = np.zeros(12)
    v[left] = (1.0, -1.2, 0.8)
    qp, vp = (np.asarray(x) for x in servo.project(jnp.asarray(q), jnp.asarray(v), jnp.asarray(M)))
    np.testing.assert_allclose(qp[:6], q[:6])
    assert 0.40 < qp[left[0]] < 0.45
    np.testing.assert_allclose(qp[left], qp[left[0]] * np.array([1, -1, 1]), atol=1e-7)
    np.testing.assert_allclose(qp[right], 0.0, atol=1e-7)
    s = np.array([1.0, -1.0, 1.0])
    Ms = M[np.ix_(left, left)]
    np.testing.assert_allclose(s @ Ms @ vp[left], s @ Ms @ v[left], rtol=1e-5)
    np.testing.assert_allclose(vp[left], vp[left[0]] * s, atol=1e-6)


def test_projection_leaves_a_side_further_off_than_yield_above_as_it_is():
    """``loop_yield_above``: a side off its manifold by more than the threshold is a yielding loop, left to the
    soft equality; one within it is projected as always; 0 (the default) projects both.  Under jit and vmap."""
    left, right = _side_joints("left"), _side_joints("right")
    q = np.zeros(12)
    q[left] = (0.60, -0.30, 0.58)  # open by 0.30 rad: a loaded loop
    q[right] = (0.40, -0.42, 0.41)  # open by 0.02 rad: reset noise
    v = np.ones(12)

    def project(below):
        servo, M = _servo_and_mass_matrix(yield_above=below)
        f = jax.jit(jax.vmap(servo.project, in_axes=(0, 0, None)))
        qp, vp = f(jnp.asarray(np.stack([q, q])), jnp.asarray(np.stack([v, v])), jnp.asarray(M))
        np.testing.assert_array_equal(qp[0], qp[1])
        return np.asarray(qp[0]), np.asarray(vp[0])

    qp, vp = project(0.1)
    np.testing.assert_allclose(qp[left], q[left], atol=1e-7)  # left alone, positions and velocities
    np.testing.assert_allclose(vp[left], v[left], atol=1e-7)
    np.testing.assert_allclose(qp[right], qp[right[0]] * np.array([1, -1, 1]), atol=1e-7)
    qp_all, _ = project(0.0)
    np.testing.assert_allclose(qp_all[left], qp_all[left[0]] * np.array([1, -1, 1]), atol=1e-7)
    np.testing.assert_allclose(qp_all[right], qp[right], atol=1e-7)


def _side_joints(side):
    """One Robotiq side's (outer knuckle, inner finger, inner knuckle) indices in the robot's joint order."""
    return [X.JOINT_NAMES.index(f"{side}_{n}_joint") for n in ("outer_knuckle", "inner_finger", "inner_knuckle")]


def _servo_and_mass_matrix(**servo_options):
    m = mujoco.MjModel.from_xml_string(X.standalone_xml(with_actuators=False))
    d = mujoco.MjData(m)
    d.qpos[:6] = 0.3
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    servo = physics.LinkageServo(
        X.LINKAGE_DRIVE, m, 12, X.XARM6.drive_kp, X.XARM6.drive_kd, X.XARM6.drive_force_limit, **servo_options
    )
    return servo, M


def test_blocked_ignores_solver_noise_and_forced_sides():
    """A velocity servo that misses its target by 1e-3 rad/s (the loop's soft constraints; realised force
    2000 * 1e-3 = 2 N m, far over the 0.1 N m limit) is not blocked; one that misses by 1 rad/s (a cube in the
    way) is; a side that got a plain force in that solve never is; arm joints pass through unchanged."""
    servo, _ = _servo_and_mass_matrix()
    left, right = servo.driven
    kd = X.LINKAGE_DRIVE.servo_damping
    f_real = jnp.zeros(12).at[left].set(kd * 1e-3).at[right].set(-kd * 1.0).at[2].set(5.0)
    over = jnp.ones(12, bool)
    none_forced = jnp.zeros(12, bool)
    got = np.asarray(jax.jit(servo.blocked)(over, f_real, none_forced))
    assert not got[left] and got[right] and got[2] and got[0]
    got = np.asarray(servo.blocked(over, f_real, none_forced.at[right].set(True)))
    assert not got[left] and not got[right]
    got = np.asarray(servo.blocked(jnp.zeros(12, bool), f_real, none_forced))
    assert not got.any()


def test_arm_velocity_change_moves_a_free_side_by_its_reaction():
    """With no drive and no friction (target = position, zero gains and friction cap), a side ends the step at
    omega - s^T M dv_arm / (s^T M s): the reaction of the free linkage to the arm's velocity change;
    dv_arm = 0 changes nothing."""
    servo, M = _servo_and_mass_matrix()
    s = np.asarray(servo.s)
    inertia = np.einsum("si,ij,sj->s", s, M, s)
    theta = jnp.asarray([0.3, 0.3])
    prep = physics.SideState(
        jnp.asarray(M), jnp.asarray(inertia), theta, omega=jnp.zeros(2), cap=jnp.zeros(2), dq_max=None, gap=None
    )
    servo.kp, servo.kd = np.zeros(2), np.zeros(2)
    q_t = jnp.zeros(12).at[np.asarray(servo.driven)].set(theta)
    dv = jnp.zeros(12).at[:6].set(jnp.asarray([0.0, 0.4, -0.3, 0.8, 0.5, -0.6]))
    run = jax.jit(lambda p, dv: servo.servo(p, q_t, DT, dv)[0])
    w = np.asarray(run(prep, dv))
    expect = -(s @ (M @ np.asarray(dv))) / inertia
    np.testing.assert_allclose(w, expect, rtol=1e-4, atol=1e-5)
    assert np.abs(expect).min() > 0.1  # the hand's motion does shake the light fingers
    np.testing.assert_allclose(np.asarray(run(prep, jnp.zeros(12))), 0.0, atol=1e-7)
