"""xArm6 + Robotiq 2F-85 ports of PickCube / PushCube / StackCube against ManiSkill 3.0.1.

Gates (each a number that can fail):
  * forward kinematics vs ManiSkill (fixture ``fk_xarm6.npz``, 200 configurations): every link, the TCP and
    the pads within 1 mm and 1e-3 rad; vs our own numpy FK of the URDF when the assets are present;
  * the four-bar loops close (anchors coincide at qpos = 0, and the linkage is a parallelogram);
  * identical states: observations and dense reward within 1e-4, success flags equal;
  * free-space tracking (sinusoidal joint-velocity sweeps): arm joint trajectories within 2 % of the motion;
  * open-loop replay of ManiSkill's motion-planned xArm6 demos (converted to pd_joint_vel; fixtures):
    >= 80 % succeed in MJX (PickCube, 12/12; StackCube, ``slow``: 12/12; PushCube, ``slow``: 11/12 at some step
    with the elliptic cones);
  * the finger collision prisms are the fitted profiles and stay behind the pads;
  * the gripper opens and closes over [0, 0.81] under the controller in MJX with the loops closed.

CPU budget: the shared ``parity.Runner`` (one jitted vmapped step over 12 envs per task) serves every stepped
test; only PickCube is stepped in the default run.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.robots import robotiq_collision as RC
from envs.robots import xarm6 as X
from envs.tasks import grasp
from envs.validation import parity

FIX = parity.FIXTURES
ROBOT = "xarm6"  # the runners / pick fixtures (tests/conftest.py); FK: tests/test_envs_fk.py
pytestmark = pytest.mark.skipif(not (FIX / "fk_xarm6.npz").exists(), reason="xarm6 fixtures not generated")


def _asset_dir():
    cands = [
        os.environ.get("MS_ASSET_DIR"),
        str(Path(__file__).resolve().parents[1] / ".." / "shared" / "maniskill_assets"),
    ]
    for c in cands:
        if c and (Path(c) / "data" / "robots" / "xarm6" / "xarm6_robotiq.urdf").exists():
            return Path(c) / "data" / "robots" / "xarm6"
        if c and (Path(c) / "robots" / "xarm6" / "xarm6_robotiq.urdf").exists():
            return Path(c) / "robots" / "xarm6"
    return None


def _quat_angle(q1, q2):
    q2 = q2 / np.linalg.norm(q2)
    c = np.array(q1, dtype=np.float64)
    c[1:] *= -1
    r = np.zeros(4)
    mujoco.mju_mulQuat(r, c, q2)
    return 2 * np.arctan2(np.linalg.norm(r[1:]), abs(r[0]))


@pytest.fixture(scope="module")
def standalone():
    m = mujoco.MjModel.from_xml_string(X.standalone_xml())
    return m, mujoco.MjData(m)


# ----------------------------------------------------------------------------------------- kinematics
def test_fk_matches_maniskill(standalone):
    m, d = standalone
    z = np.load(FIX / "fk_xarm6.npz")
    names = list(z["link_names"])
    assert list(z["joint_names"]) == list(X.MS_JOINT_NAMES)
    pos_err, rot_err = 0.0, 0.0
    for k in range(len(z["qpos"])):
        d.qpos[:] = z["qpos"][k].astype(np.float64)[list(X.MS_JOINT_ORDER)]
        mujoco.mj_kinematics(m, d)
        for link in X.LINK_BODIES:
            b = m.body(link).id
            ref = z["link_poses"][k, names.index(link)].astype(np.float64)
            pos_err = max(pos_err, np.linalg.norm(d.xpos[b] - ref[:3]))
            rot_err = max(rot_err, _quat_angle(d.xquat[b], ref[3:]))
        s = m.site(X.TCP_SITE).id
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[s])
        pos_err = max(pos_err, np.linalg.norm(d.site_xpos[s] - z["tcp_pose"][k, :3]))
        rot_err = max(rot_err, _quat_angle(q, z["tcp_pose"][k, 3:]))
    assert len(z["qpos"]) >= 100
    assert pos_err < 1e-3, pos_err  # measured 6e-7 m
    assert rot_err < 1e-3, rot_err  # measured 1.3e-6 rad


def _urdf_fk(urdf: Path, q: dict, base):
    """Minimal URDF forward kinematics (numpy), independent of our MJCF generator."""
    root = ET.parse(urdf).getroot()
    joints = {}
    for j in root.findall("joint"):
        o = j.find("origin")
        xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
        a = j.find("axis")
        ax = np.array([float(v) for v in a.get("xyz").split()]) if a is not None else np.array([1.0, 0, 0])
        joints[j.find("child").get("link")] = (j.get("name"), j.get("type"), j.find("parent").get("link"), xyz, rpy, ax)

    def rot(rpy):
        r, p, y = rpy
        Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        return Rz @ Ry @ Rx

    def axang(ax, t):
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K

    T = {}

    def get(link):
        if link not in T:
            if link not in joints:
                T[link] = base
            else:
                name, typ, parent, xyz, rpy, ax = joints[link]
                A = np.eye(4)
                A[:3, :3] = rot(rpy)
                A[:3, 3] = xyz
                if typ in ("revolute", "continuous"):
                    B = np.eye(4)
                    B[:3, :3] = axang(ax, q.get(name, 0.0))
                    A = A @ B
                T[link] = get(parent) @ A
        return T[link]

    for link in joints:
        get(link)
    return T


def test_fk_matches_urdf(standalone):
    adir = _asset_dir()
    if adir is None:
        pytest.skip(
            "needs ManiSkill's xArm6 assets ($MS_ASSET_DIR/data/robots/xarm6/xarm6_robotiq.urdf): "
            "pip install -e '.[validate]', then MS_ASSET_DIR=~/.maniskill python -m "
            "mani_skill.utils.download_asset xarm6_robotiq -y, and run the tests with that MS_ASSET_DIR "
            "set (a workspace beside this checkout may have them in ../shared/maniskill_assets, "
            "found without the variable)"
        )
    m, d = standalone
    rng = np.random.default_rng(0)
    base = np.eye(4)
    base[:3, 3] = X.BASE_POS
    lim = np.array([[-3, 3], [-2.0, 2.0], [-3.7, 0.19], [-3, 3], [-1.6, 3.1], [-3, 3]] + [[0, 0.8]] * 6)
    lim[10:] = [[-0.8, 0]] * 2
    worst = 0.0
    for _ in range(100):
        q_ms = rng.uniform(lim[:, 0], lim[:, 1])
        T = _urdf_fk(adir / "xarm6_robotiq.urdf", dict(zip(X.MS_JOINT_NAMES, q_ms)), base)
        d.qpos[:] = q_ms[list(X.MS_JOINT_ORDER)]
        mujoco.mj_kinematics(m, d)
        for link in X.LINK_BODIES:
            b = m.body(link).id
            worst = max(
                worst,
                np.linalg.norm(d.xpos[b] - T[link][:3, 3]),
                np.abs(d.xmat[b].reshape(3, 3) - T[link][:3, :3]).max(),
            )
        worst = max(worst, np.linalg.norm(d.site_xpos[m.site("eef").id] - T["eef"][:3, 3]))
    assert worst < 1e-4, worst


def test_four_bar_loops_close(standalone):
    m, d = standalone
    ik = {s: m.body(f"{s}_inner_knuckle").id for s in ("left", "right")}
    fi = {s: m.body(f"{s}_inner_finger").id for s in ("left", "right")}
    worst = 0.0
    for g in np.linspace(0.0, 0.81, 9):
        q_ms = np.array(X.REST_QPOS_MS)
        q_ms[6:] = [g, g, g, g, -g, -g]  # the parallelogram: inner_knuckle = outer, inner_finger = -outer
        d.qpos[:] = q_ms[list(X.MS_JOINT_ORDER)]
        mujoco.mj_kinematics(m, d)
        for s in ("left", "right"):
            a = d.xpos[ik[s]] + d.xmat[ik[s]].reshape(3, 3) @ np.array(X.LOOP_ANCHOR_KNUCKLE)
            b = d.xpos[fi[s]] + d.xmat[fi[s]].reshape(3, 3) @ np.array(X.LOOP_ANCHOR_FINGER)
            worst = max(worst, np.linalg.norm(a - b))
    assert worst < 1e-5, worst
    assert m.neq == 2 and all(m.eq_type[i] == mujoco.mjtEq.mjEQ_CONNECT for i in range(2))


def test_finger_prisms_are_the_profiles_and_stay_behind_the_pads(standalone):
    """The inner / outer finger collision meshes, back in their link frames (MuJoCo recentres a mesh on its
    centroid), are the profile polygons swept over +-half width; and the inner finger stays behind its pad's
    face and above its lower edge, so a cube between the pads meets the pads first (lab/notes/xarm6_gripper.md: a box
    fitted by IoU alone reached 5 mm past the pad face and StackCube's held-out replay fell from 23/24 to 12/24)."""
    m, d = standalone
    mujoco.mj_kinematics(m, d)
    for link, profile, half in (
        ("inner_finger", RC.INNER_FINGER_PROFILE, RC.INNER_FINGER_HALF_WIDTH),
        ("outer_finger", RC.OUTER_FINGER_PROFILE, RC.OUTER_FINGER_HALF_WIDTH),
    ):
        want = np.array([(x, y, z) for x in (-half, half) for y, z in profile])
        for side in ("left", "right"):
            g = m.geom(f"{side}_{link}_col")
            assert g.type[0] == mujoco.mjtGeom.mjGEOM_MESH
            adr, n = m.mesh_vertadr[g.dataid[0]], m.mesh_vertnum[g.dataid[0]]
            gmat, bmat = d.geom_xmat[g.id].reshape(3, 3), d.xmat[g.bodyid[0]].reshape(3, 3)
            world = m.mesh_vert[adr : adr + n] @ gmat.T + d.geom_xpos[g.id]
            got = (world - d.xpos[g.bodyid[0]]) @ bmat  # body frame
            assert n == len(want)
            dist = np.linalg.norm(got[:, None] - want[None], axis=-1)
            assert dist.min(axis=1).max() < 1e-6 and dist.min(axis=0).max() < 1e-6
    ys, zs = np.array(RC.INNER_FINGER_PROFILE).T
    pad_face = X.PAD_ORIGIN[1] - X.PAD_HALF[1]
    pad_bottom = X.PAD_ORIGIN[2] + X.PAD_HALF[2]
    assert ys.min() > pad_face + 1e-3 and zs.max() < pad_bottom - 5e-3


def test_joint_order_and_constants():
    assert [X.JOINT_NAMES[i] for i in np.argsort(X.MS_JOINT_ORDER)] == list(X.MS_JOINT_NAMES)
    assert X.XARM6.action_size == 7 and X.XARM6.nq == 12
    assert X.BASE_POS == (-0.522, 0.0, 0.0)
    assert np.allclose(X.XARM6.qpos_to_maniskill(np.asarray(X.REST_QPOS)), [0, 0.22, -1.23, 0, 1.01, 0] + [0] * 6)
    q_t, v_t = X.action_to_targets(jnp.array([2.0, -2, 0.5, 0, 0, 0, 1.5]))
    assert np.allclose(v_t[:6], [1, -1, 0.5, 0, 0, 0]) and np.allclose(np.asarray(q_t)[list(X.GRIPPER_DRIVEN)], 0.81)
    q_t, _ = X.action_to_targets(jnp.array([0, 0, 0, 0, 0, 0, -0.3]))
    assert np.allclose(np.asarray(q_t)[list(X.GRIPPER_DRIVEN)], 0.0)


def test_ungrasp_replacement_is_finite_and_means_open():
    q = np.zeros(12)
    assert X.ungrasp_fraction(q) == pytest.approx(1.0)  # fully open
    q[10:] = -0.81
    assert X.ungrasp_fraction(q) == pytest.approx(0.0)  # fully closed
    q[10:] = -0.405
    assert X.ungrasp_fraction(q) == pytest.approx(0.5)


# ----------------------------------------------------------------------------------------- envs
@pytest.mark.parametrize("task,size", [("PickCube", 48), ("PushCube", 41), ("StackCube", 54)])
def test_sizes_and_bad_action(runners, task, size):
    env = runners(task).env
    assert env.observation_size == size and env.action_size == 7
    with pytest.raises(ValueError, match="action must have shape"):
        env.robot.check_action(jnp.zeros(8))


def test_reset_vmapped(pick):
    st = pick.reset(jax.random.split(jax.random.PRNGKey(1), parity.BATCH))
    assert st.obs.shape == (parity.BATCH, 48)
    q = np.asarray(st.obs[:, :12])
    assert np.all(np.abs(q - np.array(X.REST_QPOS_MS)) < 0.1)  # N(0, 0.02) noise on all 12 joints
    assert np.std(q[:, 6:]) > 1e-3


@pytest.mark.parametrize("task", ["PickCube", "PushCube", "StackCube"])
def test_identical_state_parity(runners, task, record_property):
    e = runners(task).identical_state_errors(kinds=("random", "demo"))
    record_property("identical_state", e)
    assert e["states"] > 200
    assert e["obs"] < 1e-4, e  # measured 4-6e-7
    assert e["reward_dense"] < 1e-4, e  # measured 2-4e-6 (StackCube: where ManiSkill's is finite)
    assert e["success_mismatch"] == 0, e
    assert e.get("our_reward_nonfinite", 0) == 0, e  # finite also where ManiSkill's is not (StackCube)


def test_stackcube_reward_finite_where_maniskill_is_nan(runners):
    """ManiSkill's StackCube reward is NaN whenever cube A is on B while grasped (ungrasp / 0)."""
    r = runners("StackCube")
    fx = parity.load("StackCube", "xarm6", "demo")
    bad = np.argwhere(~np.isfinite(fx["reward_dense"]))
    assert len(bad) > 0  # the fixture does contain such states
    e, t = (int(v) for v in bad[0])
    sd = jax.tree.map(lambda x: parity._pad(np.asarray(x)[e : e + 1, t + 1]), parity.state_dicts(fx, r.env))
    s, dense = r.from_ms(sd, np.ones(parity.BATCH, np.float32))
    assert np.isfinite(np.asarray(dense)).all() and 6.0 <= float(dense[0]) <= 7.0


# ------------------------------------------------------ stepped checks: one compiled PickCube step (batch 12)
@pytest.mark.slow  # ~90 s of fixture rollouts on CPU; the default tier keeps test_random_action_tracking
def test_free_space_tracking_sweep(pick, record_property):
    r = pick.joint_tracking("sweep")
    record_property("sweep", r)
    assert r["max_rel"] < 0.02, r  # measured 0.4 %
    assert r["gripper_max_abs_m"] < 0.02, r  # held open (this key is radians for the xArm6)


def test_random_action_tracking(pick, record_property):
    """Uniform random actions (arm velocity steps of up to 2 rad/s, gripper targets jumping over [0, 0.81]):
    the arm hits its 100 N m force limit, where MuJoCo and PhysX resolve the saturated drives differently;
    a looser, measured bound (4 % worst joint) guards against regressions.  The gripper joints: 3.6 % since
    the linkage servo feels the arm's velocity change and ignores solver-noise saturation (17 % before)."""
    r = pick.joint_tracking("random")
    record_property("random", r)
    assert r["max_rel"] < 0.08, r
    assert r["gripper_max_rel"] < 0.06, r


def test_gripper_open_close_under_controller(pick):
    """Close to 0.81, open to 0, half-close to 0.4, close again in free space: each target reached, no
    overshoot, the four-bar loops stay closed (parallelogram: inner_knuckle = outer, inner_finger = -outer)."""
    s = pick.reset(jax.random.split(jax.random.PRNGKey(2), parity.BATCH))
    plan = [0.81] * 10 + [0.0] * 10 + [0.4] * 10 + [0.81] * 10
    qs = []
    for g in plan:
        a = jnp.zeros((parity.BATCH, 7)).at[:, 6].set(g)
        s = pick.step(s, a)
        qs.append(np.asarray(s.obs[:, :12]))
    q = np.stack(qs, 1)  # [B, T, 12], ManiSkill order
    assert np.all(np.isfinite(q))
    for t_end, target in ((9, 0.81), (19, 0.0), (29, 0.4), (39, 0.81)):
        assert np.abs(q[:, t_end, [6, 8]] - target).max() < 0.02, (t_end, q[0, t_end, 6:])
    assert q[..., [6, 8]].max() < 0.83 and q[..., [6, 8]].min() > -0.03
    assert np.abs(q[..., 7] - q[..., 6]).max() < 0.03 and np.abs(q[..., 9] - q[..., 8]).max() < 0.03
    assert np.abs(q[..., 10] + q[..., 6]).max() < 0.03 and np.abs(q[..., 11] + q[..., 8]).max() < 0.03
    assert np.abs(q[:, 12, [6, 8]]).max() < 0.05  # a new target is reached within 3 control steps


def test_demo_replay_pickcube(pick, record_property):
    r = pick.demo_replay()
    record_property("demo_replay", r)
    assert r["demos"] >= 10
    assert r["success_any"] >= 0.8, r  # measured 12/12


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PushCube", "StackCube"])
def test_demo_replay_slow(runners, task, record_property):
    """StackCube measured 12/12 (9/12 before the gripper's joint limits and four-bar loops were made stiff, see
    ``xarm6.GRIPPER_SOLIMP_HARD``).  These replays are chaotic: PushCube's planner drives the closed gripper onto
    the cube and into the table, and in ManiSkill itself changing the knuckle joint friction by +-10 % moves the
    cube up to 24 cm and the final success to 9/12 and 7/12 (any-step success 11/12 and 12/12).  PushCube's count
    moves by up to 2 of 12 between replays from starts moved by 1e-6 rad (``python -m lab.validation.what_if --set
    fixtures --perturb 4``, lab/notes/xarm6_gripper.md), so one replay is not a measurement of the port; with the
    elliptic cones it is 11/12 at some step (8/12 with the pyramid, which this test expected to fail)."""
    r = runners(task).demo_replay()
    record_property("demo_replay", r)
    assert r["success_any"] >= 0.8, r


# ---- sticking grasp (envs.tasks.grasp) -------------------------------------------------------------------------
def _held_states(pick, after=5, lifted=None):
    """Every PickCube demo's MJX state ``after`` steps into ManiSkill's grasp (or, with ``lifted``, at its first
    grasped step with the cube that high above its rest height, m), and those steps' indices."""
    fx = parity.load("PickCube", ROBOT, "demo")
    E = len(fx["T"])
    ts = np.argmax(fx["is_grasped"] > 0.5, axis=1) + after
    if lifted is not None:
        z = fx["actor__cube"][:, :-1, 2]
        ts = np.argmax((fx["is_grasped"] > 0.5) & (z > z[:, :1] + lifted), axis=1)
    sd = jax.tree.map(lambda x: parity._pad(np.asarray(x)[np.arange(E), ts]), parity.state_dicts(fx, pick.env))
    s, _ = pick.from_ms(sd, np.ones(parity.BATCH, np.float32))
    return fx, ts, s


def _cube_in_grasp(env, s):
    """The cube's position in the grasp's anchor frame (``CubeTaskEnv.grasp_anchor``: the pads' midpoint), [B, 3]."""
    from envs.tasks.base import quat_to_mat

    def one(d):
        p, q = env.grasp_anchor(d.qpos)
        return quat_to_mat(q).T @ (env.cube_pose(d, "cube")[:3] - p)

    return np.asarray(jax.vmap(one)(s.pipeline_state))


@pytest.mark.slow  # CI's 20-minute budget (fresh-clone run at 1d610b7: 1073 s)
def test_sticky_grasp_holds_the_cube_between_the_pads(pick):
    """From ManiSkill's state where each PickCube demo has lifted the cube 5 mm, 10 recorded steps in MJX: the cube
    does not move between the pads (< 0.2 mm; PhysX's anchored friction holds it).  Without the model MJX's soft
    friction lets it slide 1.7-1.9 mm over these steps (measured with ``physics={"sticky_grasp": False}``)."""
    assert pick.env.sticky is not None  # the xArm6 default
    fx, ts, s = _held_states(pick, lifted=0.005)
    E, ar = len(ts), np.arange(len(ts))
    start = _cube_in_grasp(pick.env, s)[:E]
    held = np.ones(E, bool)
    for k in range(10):
        t = np.minimum(ts + k, fx["T"] - 1)
        s = pick.step(s, jnp.asarray(parity._pad(np.nan_to_num(fx["actions"][ar, t]))))
        held &= fx["is_grasped"][ar, t] > 0.5
    moved = np.linalg.norm(_cube_in_grasp(pick.env, s)[:E] - start, axis=-1)
    assert held.sum() >= 8, held
    assert moved[held].max() < 2e-4, moved


@pytest.mark.slow  # CI's 20-minute budget (fresh-clone run at 1d610b7: 1073 s)
def test_sticky_grasp_respects_the_friction_cone(pick):
    """``StickyGrasp`` under jit and vmap, on pairs (d0, d1) where d1 is d0 with the cube nudged: a nudge the pads'
    friction can undo is undone (the cube back at its pose in the still gripper, at rest); a cube moving at 1 m/s
    (0.064 kg * 1 m/s / 0.01 s = 6.4 N, more than mu (F_L + F_R) ~ 4.4 N) slides on; a cube no pad touches
    is left alone."""
    env = pick.env
    fx, ts, s = _held_states(pick, lifted=0.005)  # demos 0, 2, 3: held there, clear of the table
    s = pick.step(s, jnp.zeros((parity.BATCH, 7)).at[:, 6].set(0.81))  # contacts of a substep, pads closed
    d0 = jax.tree.map(lambda x: np.asarray(x)[[0, 2, 3]], s.pipeline_state)
    a, v = env.cube_qadr["cube"], env.cube_dadr["cube"]
    nudge = np.asarray(d0.qpos).copy()
    nudge[:, a : a + 3] += np.array([2e-4, 0.0, -2e-4])
    vel = np.asarray(d0.qvel).copy()
    vel[:, v : v + 3] = np.array([[0.0, 0.0, -0.02], [1.0, 0.0, 0.0], [0.0, 0.0, -0.02]])
    d1 = d0.replace(qpos=nudge, qvel=vel)
    dist = np.asarray(d0._impl.contact.dist).copy()
    dist[2] = 1.0  # episode 2: no contact at all
    d1 = d1.tree_replace({"_impl.contact.dist": dist})
    d0 = d0.tree_replace({"_impl.contact.dist": dist})
    out, squeeze = jax.jit(jax.vmap(lambda x0, x1: env.sticky.hold(x0, x1, env.grasp_anchor)))(d0, d1)
    # hold's squeeze is squeeze() of what it returns (the transport leaves contacts and forces alone): the env
    # carries it to the next substep's drift instead of evaluating the contact forces again
    np.testing.assert_array_equal(squeeze, jax.jit(jax.vmap(env.sticky.squeeze))(out))
    assert squeeze[0] > 0.5 and squeeze[2] == 0  # pinched (about 2 N a pad); no contact
    forces = jax.jit(jax.vmap(lambda d: grasp.contact_forces(env.sys, d)))(d1)
    np.testing.assert_allclose(forces.world, forces.normal_vec + forces.tangent, atol=1e-5)
    q0, q1, qo, vo = np.asarray(d0.qpos), np.asarray(d1.qpos), np.asarray(out.qpos), np.asarray(out.qvel)
    # episode 0: stuck back (the gripper did not move between d0 and d1, so the cube's pose is d0's)
    assert np.abs(qo[0, a : a + 7] - q0[0, a : a + 7]).max() < 1e-6 and np.abs(vo[0, v : v + 6]).max() < 1e-6
    # episodes 1 and 2: untouched
    for e in (1, 2):
        assert np.array_equal(qo[e], q1[e]) and np.array_equal(vo[e], vel[e])


@pytest.mark.slow  # CI's 20-minute budget (fresh-clone run at 1d610b7: 1073 s)
def test_grasp_drift_moves_the_arm_as_maniskills(pick):
    """PhysX's squeeze-driven arm drift (``xarm6.GRASP_DRIFT``, fitted to the fixtures' joint 5): from the held
    states above, 10 recorded steps; on the steps where ManiSkill's command is steady, MJX's joint 5 leaves its
    velocity command as ManiSkill's does (mean within 35 %: ~-0.0055 rad/s; without the model ~0)."""
    assert pick.env._drift is not None
    fx, ts, s = _held_states(pick)
    E, ar, n = len(ts), np.arange(len(ts)), pick.env.robot.arm_dofs
    v_cmd = parity.velocity_targets(pick.env.robot, fx["actions"])
    ours, theirs = [], []
    for k in range(10):
        t = np.minimum(ts + k, fx["T"] - 1)
        q0 = np.asarray(s.obs[:E, :n])
        s = pick.step(s, jnp.asarray(parity._pad(np.nan_to_num(fx["actions"][ar, t]))))
        steady = (np.abs(v_cmd[ar, t, :n] - v_cmd[ar, t - 1, :n]).max(-1) < 1e-3) & (fx["is_grasped"][ar, t] > 0.5)
        ours.append(np.where(steady, (np.asarray(s.obs[:E, 4]) - q0[:, 4]) / 0.05 - v_cmd[ar, t, 4], np.nan))
        theirs.append(
            np.where(steady, (fx["qpos"][ar, t + 1, 4] - fx["qpos"][ar, t, 4]) / 0.05 - v_cmd[ar, t, 4], np.nan)
        )
    ours, theirs = np.nanmean(ours), np.nanmean(theirs)
    assert np.isfinite(ours) and theirs < -0.003, (ours, theirs)
    assert abs(ours - theirs) < 0.35 * abs(theirs), (ours, theirs)


def test_one_step_gripper_response(pick):
    """From every recorded state of the random-action fixture, one MJX control step against ManiSkill's (the
    recording's next state): each Robotiq joint within 0.06 rad (measured 0.036; 0.15 before the linkage
    servo felt the arm's velocity change and stopped taking solver noise for a blocked finger)."""
    from envs.validation import one_step

    fx = parity.load("PickCube", "xarm6", "random")
    errs = one_step.errors(pick, fx)["orig"]
    n_arm = pick.env.robot.arm_dofs
    worst = max(float(np.abs(x[:, n_arm:]).max()) for x in errs)
    assert worst < 0.06, worst
    assert max(float(np.abs(x[:, :n_arm]).max()) for x in errs) < 0.02  # arm: measured 0.007
