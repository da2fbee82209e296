"""uFactory xArm6 with a Robotiq 2F-85 gripper, as ManiSkill 3.0.1 builds it (``xarm6_robotiq``).

Sources of every number (read, not copied): ``xarm6_robotiq.urdf`` / ``.srdf`` from ManiSkill's xarm6 assets
(haosulab/ManiSkill-XArm6 v0.1.1: joint origins, axes, limits, arm inertials), the agent class
``mani_skill/agents/robots/xarm6/xarm6_robotiq.py`` (keyframe, controller gains, four-bar drive anchors,
collision group, ``is_grasping``/``is_static``) and ``utils/scene_builder/table/scene_builder.py`` (base at
(-0.522, 0, 0), N(0, 0.02) noise on all 12 joints).  The MJCF is generated below; no asset file is copied.

Model notes
  * Joints.  MJCF (depth-first) order is joint1..6, then per side outer_knuckle -> inner_finger, inner_knuckle:
    ``left_outer_knuckle, left_inner_finger, left_inner_knuckle, right_outer_knuckle, right_inner_finger,
    right_inner_knuckle``.  SAPIEN orders the active joints breadth-first (joint1..6, left_outer_knuckle,
    left_inner_knuckle, right_outer_knuckle, right_inner_knuckle, left_inner_finger, right_inner_finger);
    ``MS_JOINT_ORDER`` maps between them and every observation uses ManiSkill's order.
  * Four-bar loops.  ManiSkill closes each side with a SAPIEN drive (all three translational limits 0, i.e. a
    ball joint) between ``*_inner_knuckle`` at (0, 0.0376, 0.043) and ``*_inner_finger`` at
    (0, -0.0179, 0.00652).  Here: one MuJoCo ``connect`` equality per side with the same anchors; the two
    points coincide at qpos = 0 (checked in the tests).  The URDF numbers make each loop an exact
    parallelogram (pivot-to-pivot vectors are equal on both bars), so inner_knuckle = outer_knuckle and
    inner_finger = -outer_knuckle on the constraint manifold.
  * Gripper drive.  ManiSkill drives right_outer_knuckle *and* left_outer_knuckle (mimic, multiplier 1,
    offset 0) to the same raw-radian target in [0, 0.81] with stiffness 1e5, damping 2000, force limit 0.1;
    the four inner joints are passive (damping 0, friction 0).  The spec carries exactly these numbers; the
    task physics integrates them as PhysX does (implicit, clamped), with ``drive_scheme="armature"`` so that
    the four-bar constraints see the implicit drive (see ``envs.tasks.drives.JointDrives.armature``).  This
    reproduces ManiSkill's gripper response: 0.1 N m-limited acceleration, then the implicit PD's
    first-order approach (v ~ kp / (kd + dt kp) * error), ~1-2 control steps per move.
  * Inertials.  Arm links and the gripper base: URDF ``<inertial>``.  The URDF has no inertial for the
    Robotiq knuckles/fingers (commented out), so SAPIEN computes one from the collision shapes at density
    1000; the numbers below are that computation (mass, centre, inertia of the convex hulls SAPIEN uses,
    rotated into the link frame by the COLLADA Y-up convention; they match the masses SAPIEN reports in
    ``constants_xarm6.json`` to 0.2 %), pads: the box's mass with SAPIEN's 1e-6 inertia floor.  link2/link3's
    URDF tensors violate the triangle inequality MuJoCo enforces; their largest principal moment is lowered
    to the sum of the other two (0.7 % / 13 % of that moment).
  * Collision.  Pads as the URDF's boxes, the inner and outer fingers as prisms fitted to PhysX's hulls
    (``envs.robots.robotiq_collision``), a capsule for the palm (these get contact pairs with the cubes and the
    table), capsules for the knuckles and link5/link6 (no pairs: they never reach a cube before the fingers do);
    links 1-4 have none (they stay > 0.2 m above the table).  No robot-robot contacts: ManiSkill's group bit
    removes every gripper/link5 pair, the remaining arm self-pairs never touch in these tasks.
  * Gravity off for every link (``gravcomp=1``), as ManiSkill's ``balance_passive_force`` does.
  * Joint friction: ManiSkill sets PhysX joint friction 0.1 (arm) / 1 (driven knuckles); PhysX's joint
    friction is a coefficient on the joint's constraint force, not a torque.  Against the 1000 N m s/rad
    velocity drive any such torque (< 1 N m) changes the tracked velocity by < 1e-3 rad/s, so it is not
    modelled (the constants are kept for reference); on the knuckles it is part of the measured gripper
    tracking error.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.robots.base import LinkageDrive, RobotSpec, fmt, rpy_to_quat
from envs.robots.robotiq_collision import mjcf_asset

NAME = "xarm6_robotiq"
BASE_POS = (-0.522, 0.0, 0.0)

# ---- controller constants (xarm6_robotiq.py) ------------------------------------------------------------------
ARM_VEL_LIMIT = 1.0  # pd_joint_vel bounds [-1, 1] rad/s (normalize_action=True, so the box is the action box)
ARM_DAMPING = 1000.0
ARM_FORCE_LIMIT = 100.0
ARM_FRICTION = 0.1  # not modelled, see module docstring
GRIPPER_LOW, GRIPPER_HIGH = 0.0, 0.81  # raw radians, normalize_action=False: 0 open, 0.81 closed
GRIPPER_STIFFNESS = 1e5
GRIPPER_DAMPING = 2000.0
GRIPPER_FORCE_LIMIT = 0.1
GRIPPER_FRICTION = 1.0  # PhysX joint friction on the outer knuckles: modelled by LINKAGE_DRIVE
PAD_FRICTION = 2.0  # urdf_config: pads static = dynamic friction 2.0
# PhysX's squeeze-driven arm drift (lab/notes/xarm6_gripper.md, *The drift follows the squeeze*).  While the
# pads squeeze a cube, CPU PhysX's arm leaves its pd_joint_vel command as if a load acted on it: read through the
# 1000 N m s/rad drives (tau = kd (v - v_cmd)) over the held, steady steps of the 24 fixture demos (PickCube and
# StackCube, 271 steps), joint 5 carries -5.64 N m (sd 0.91; the held-out set's 1068 steps: -5.53, sd 1.02)
# whatever the arm's pose or the cube's mass; joints 1, 2, 6 < 0.15 N m; joints 3 and 4 vary in sign with the pose
# (+-1-2 N m; fixtures and held-out set disagree on their mean) and are left out.  ManiSkill's probe: ten times the
# gripper's force limit, ten times the drift.  So: -5.64 N m / 1.94 N (ManiSkill's squeeze per pad) per newton.
GRASP_DRIFT = (0.0, 0.0, 0.0, 0.0, -5.64 / 1.94, 0.0) + (0.0,) * 6
# Elliptic friction cones: PhysX's friction is isotropic, MuJoCo's default pyramid is not; with them perturbed PushCube
# replays come within noise of PhysX's own (16.9 vs 18.4 of 24; pyramid 13.9; lab/notes/xarm6_gripper.md).
# A stiffer cube-table contact (d 0.99 -> 0.999 past 1 mm: ~160 N/mm on the 64 g cube against the pads' ~16, PhysX's
# ratio): when the closed pads come down on the cube's top, PhysX's table holds and its pads sink into the cube;
# with one impedance for both MuJoCo shared the overlap and drove the cube into the table.  Fresh-seed PushCube
# (holdout2, 18 of 24 demos pads-on-top): perturbed mean 9.9 -> 16.7 of 24, PhysX 20.9 (lab/notes/xarm6_gripper.md,
# *holdout2*).
TABLE_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
PHYSICS_DEFAULTS = (("cone", "elliptic"), ("table_solimp", TABLE_SOLIMP))

# ---- kinematics (xarm6_robotiq.urdf) ----------------------------------------------------------------------------
# name, origin xyz, origin rpy, (lower, upper) or None for the +-2 pi joints, inertial com, mass,
# (ixx iyy izz ixy ixz iyz)
_ARM = [
    (
        "link1",
        (0, 0, 0.267),
        (0, 0, 0),
        None,
        (-0.002, 0.02692, -0.01332),
        2.16,
        (0.00539427, 0.0048979, 0.00311573, 1.095e-05, 1.635e-06, 0.000793),
    ),
    (
        "link2",
        (0, 0, 0),
        (-1.5708, 0, 0),
        (-2.059, 2.0944),
        (0.03531, -0.21398, 0.03386),
        1.71,
        (0.0248674, 0.00485548, 0.02387827, -0.00430651, -0.00067797, 0.00457245),
    ),
    (
        "link3",
        (0.0535, -0.2845, 0),
        (0, 0, 0),
        (-3.8, 0.19198),
        (0.06781, 0.10749, 0.01457),
        1.384,
        (0.0053694, 0.0032423, 0.00501731, 0.0014185, -0.00092094, -0.00169178),
    ),
    (
        "link4",
        (0.0775, 0.3425, 0),
        (-1.5708, 0, 0),
        None,
        (-0.00021, 0.02578, -0.02538),
        1.115,
        (0.00439263, 0.0040077, 0.00110321, 5.028e-05, 1.374e-05, 0.00045338),
    ),
    (
        "link5",
        (0, 0, 0),
        (1.5708, 0, 0),
        (-1.69297, 3.14159265359),
        (0.05428, 0.01781, 0.00543),
        1.275,
        (0.001202758, 0.0022876, 0.0026866, 0.000492428, -0.00039147, -1.235e-04),
    ),
    (
        "link6",
        (0.076, 0.097, 0),
        (-1.5708, 0, 0),
        None,
        (0, 0.00064, -0.00952),
        0.1096,
        (4.5293e-05, 4.8111e-05, 7.9715e-05, 0, 0, 0),
    ),
]
ARM_JOINT_LIMITS = (
    (-2 * np.pi, 2 * np.pi),
    (-2.059, 2.0944),
    (-3.8, 0.19198),
    (-2 * np.pi, 2 * np.pi),
    (-1.69297, np.pi),
    (-2 * np.pi, 2 * np.pi),
)
_BASE_INERTIAL = ((0.0, 0.0, 0.09103), 2.7, (0.00494875, 0.00494174, 0.002219, -3.5e-06, 1.25e-05, 1.67e-06))
_GRIPPER_BASE_INERTIAL = (
    (8.625e-08, -4.6583e-06, 0.03145),
    0.22652,
    (0.00020005, 0.00017832, 0.00013478, -4.2442e-10, -2.9069e-10, -3.4402e-08),
)
EEF_Z = 0.15  # eef_joint: robotiq_arg2f_base_link -> eef

# Robotiq 2F-85, right side (the left side is the same chain rotated by pi about the base z axis and with
# -y origins).  All revolute joints turn about +x of their child frame.
OUTER_KNUCKLE_ORIGIN = (0.0, 0.0306011, 0.054904)
INNER_KNUCKLE_ORIGIN = (0.0, 0.0127, 0.06142)
OUTER_FINGER_ORIGIN = (0.0, 0.0315, -0.0041)  # fixed, in outer_knuckle
INNER_FINGER_ORIGIN = (0.0, 0.0061, 0.0471)  # revolute, in outer_finger
PAD_ORIGIN = (0.0, -0.0220203446692936, 0.03242)  # fixed, in inner_finger
PAD_HALF = (0.011, 0.003175, 0.01875)  # URDF pad box 0.022 x 0.00635 x 0.0375
OUTER_KNUCKLE_RANGE = (0.0, 0.81)
INNER_KNUCKLE_RANGE = (0.0, 0.8757)
INNER_FINGER_RANGE = (-0.8757, 0.0)
# SAPIEN drive anchors closing the loop (agent._after_loading_articulation), inner_knuckle / inner_finger frames
LOOP_ANCHOR_KNUCKLE = (0.0, 0.0376, 0.043)
LOOP_ANCHOR_FINGER = (0.0, -0.017901, 0.0065160)
# Gripper limits and four-bar loops, stiff (dmax 0.9999 as the Panda's finger limits, solref unchanged): MuJoCo's
# regulariser uses the inverse weight of the bare 13-27 g links, so at dmax 0.95 the demos' ~100 N loads bent the
# loops by 0.07-0.14 rad (cubes slid out of non-parallel pads) and flipped an unlimited inner finger to +2.5 rad.
# PhysX's own loop opens by 0.2-0.65 rad where PushCube's pads press on the table (lab/notes/xarm6_gripper.md s. 23).
GRIPPER_SOLIMP_HARD = (0.9999, 0.9999, 0.001, 0.5, 2.0)

# density-1000 inertials of the collision hulls (see module docstring): com, mass, (ixx iyy izz ixy ixz iyz)
_HULL_INERTIALS = {
    "outer_knuckle": ((0.0, 0.017771, 0.001583), 0.012939, (2.0763e-06, 6.7290e-07, 2.0170e-06, 0, 0, -9.3300e-08)),
    "outer_finger": ((0.0, 0.003058, 0.023563), 0.017785, (5.0014e-06, 5.7362e-06, 1.2835e-06, 0, 0, -5.8765e-07)),
    "inner_finger": ((0.0, -0.011044, 0.015215), 0.013188, (2.6673e-06, 2.2353e-06, 9.0800e-07, 0, 0, 4.9937e-07)),
    "inner_knuckle": ((0.0, 0.017035, 0.019945), 0.027308, (1.0031e-05, 8.5347e-06, 7.0642e-06, 0, 0, -4.6423e-06)),
}
_PAD_MASS = 1000.0 * 8 * PAD_HALF[0] * PAD_HALF[1] * PAD_HALF[2]
# SAPIEN reports the pads' principal inertia as 1e-6 each (its floor for tiny shapes), not the box's
# (2.3e-7 .. 8.3e-7); we use SAPIEN's numbers (constants_xarm6.json, links.*_inner_finger_pad).
_PAD_INERTIA = (1e-6, 1e-6, 1e-6, 0.0, 0.0, 0.0)


# ---- joint bookkeeping ------------------------------------------------------------------------------------------
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 7))
MS_JOINT_NAMES = ARM_JOINTS + (
    "left_outer_knuckle_joint",
    "left_inner_knuckle_joint",
    "right_outer_knuckle_joint",
    "right_inner_knuckle_joint",
    "left_inner_finger_joint",
    "right_inner_finger_joint",
)
JOINT_NAMES = ARM_JOINTS + (  # MJCF (depth-first) order
    "left_outer_knuckle_joint",
    "left_inner_finger_joint",
    "left_inner_knuckle_joint",
    "right_outer_knuckle_joint",
    "right_inner_finger_joint",
    "right_inner_knuckle_joint",
)
MS_JOINT_ORDER = tuple(MS_JOINT_NAMES.index(n) for n in JOINT_NAMES)  # MJCF i -> ManiSkill index
GRIPPER_DRIVEN = tuple(JOINT_NAMES.index(n) for n in ("left_outer_knuckle_joint", "right_outer_knuckle_joint"))

# rest keyframe (ManiSkill order == MJCF order for these values: gripper all zeros)
REST_QPOS_MS = (0.0, 0.22, -1.23, 0.0, 1.01, 0.0) + (0.0,) * 6
REST_QPOS = tuple(REST_QPOS_MS[i] for i in MS_JOINT_ORDER)
QPOS_NOISE = 0.02

LINK_BODIES = (
    ("link_base",)
    + tuple(a[0] for a in _ARM)
    + (
        "robotiq_arg2f_base_link",
        "left_outer_knuckle",
        "left_outer_finger",
        "left_inner_finger",
        "left_inner_finger_pad",
        "left_inner_knuckle",
        "right_outer_knuckle",
        "right_outer_finger",
        "right_inner_finger",
        "right_inner_finger_pad",
        "right_inner_knuckle",
    )
)
FINGER_PADS = ("left_inner_finger_pad", "right_inner_finger_pad")
TCP_SITE = "eef"


# ---- StackCube's ungrasp term -----------------------------------------------------------------------------------
def ungrasp_fraction(qpos_ms):
    """Finite replacement for StackCube's ``sum(qpos[-2:]) / (2 * qlimits[-1, 1])`` on this robot.

    ManiSkill's formula is written for the Panda (last two joints = finger widths, upper limit = fully open).
    For the xArm6 the last two joints are ``left/right_inner_finger_joint`` whose upper limit is 0, so
    ManiSkill divides by zero (NaN when open, -inf when closed).  The gripper's real opening range is the
    drive range [0, 0.81] rad of the outer knuckles, and on the parallelogram linkage each inner-finger joint
    is exactly ``-outer_knuckle`` (range [-0.81, 0]).  So we use

        ungrasp = 1 + (q_left_inner_finger + q_right_inner_finger) / (2 * 0.81)

    i.e. the same two joints, normalised by their reachable span: 1 fully open, 0 fully closed, linear in
    the opening -- the Panda formula's meaning (1 = fingers fully open).  ``qpos_ms`` is in ManiSkill order.
    """
    return 1.0 + (qpos_ms[..., -2] + qpos_ms[..., -1]) / (2.0 * GRIPPER_HIGH)


# ---- MJCF -------------------------------------------------------------------------------------------------------
def _physical(inertia):
    """Makes an inertia tensor satisfy the triangle inequality MuJoCo enforces.

    The URDF tensors of link2 and link3 violate it (largest principal moment exceeds the sum of the other
    two by 0.7 % and 13 %); PhysX accepts them as given.  We lower the largest principal moment to the sum of
    the other two (what MuJoCo's ``balanceinertia`` does), keeping the principal axes.
    """
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    full = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=np.float64)
    e, v = np.linalg.eigh(full)
    if e[0] + e[1] >= e[2]:
        return inertia
    e[2] = (e[0] + e[1]) * (1.0 - 1e-6)
    f = (v * e) @ v.T
    return (f[0, 0], f[1, 1], f[2, 2], f[0, 1], f[0, 2], f[1, 2])


def _inertial(com, mass, inertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = _physical(inertia)
    return f'<inertial pos="{fmt(com)}" mass="{mass:.10g}" fullinertia="{fmt((ixx, iyy, izz, ixy, ixz, iyz))}"/>'


_NOCOL = 'contype="0" conaffinity="0"'


def _geom(name, kind, rgba="0.75 0.75 0.75 1", **attrs) -> str:
    a = " ".join(f'{k}="{v}"' for k, v in attrs.items())
    return f'<geom name="{name}" type="{kind}" {a} mass="0" {_NOCOL} group="3" rgba="{rgba}"/>'


def _side(side: str) -> str:
    """One Robotiq side: outer_knuckle -> outer_finger -> inner_finger -> pad, and inner_knuckle."""
    s = 1.0 if side == "right" else -1.0
    yaw = 0.0 if side == "right" else np.pi
    q = fmt(rpy_to_quat((0, 0, yaw)))
    ok, of, inf, ik = (_HULL_INERTIALS[k] for k in ("outer_knuckle", "outer_finger", "inner_finger", "inner_knuckle"))
    ok_pos = (0.0, s * OUTER_KNUCKLE_ORIGIN[1], OUTER_KNUCKLE_ORIGIN[2])
    ik_pos = (0.0, s * INNER_KNUCKLE_ORIGIN[1], INNER_KNUCKLE_ORIGIN[2])
    p = f"{side}_"
    dark = "0.1 0.1 0.1 1"
    return (
        f'<body name="{p}outer_knuckle" pos="{fmt(ok_pos)}" quat="{q}" gravcomp="1">{_inertial(*ok)}'
        f'<joint name="{p}outer_knuckle_joint" axis="1 0 0" range="{fmt(OUTER_KNUCKLE_RANGE)}" limited="true" '
        f'solimplimit="{fmt(GRIPPER_SOLIMP_HARD)}"/>'
        + _geom(f"{p}outer_knuckle_col", "capsule", fromto="0 0.002 0.002 0 0.029 -0.003", size="0.009")
        + f'<body name="{p}outer_finger" pos="{fmt(OUTER_FINGER_ORIGIN)}" gravcomp="1">{_inertial(*of)}'
        + _geom(f"{p}outer_finger_col", "mesh", mesh="robotiq_outer_finger_prism", rgba=dark)
        + f'<body name="{p}inner_finger" pos="{fmt(INNER_FINGER_ORIGIN)}" gravcomp="1">{_inertial(*inf)}'
        f'<joint name="{p}inner_finger_joint" axis="1 0 0" range="{fmt(INNER_FINGER_RANGE)}" limited="true" '
        f'solimplimit="{fmt(GRIPPER_SOLIMP_HARD)}"/>'
        + _geom(f"{p}inner_finger_col", "mesh", mesh="robotiq_inner_finger_prism", rgba=dark)
        + f'<body name="{p}inner_finger_pad" pos="{fmt(PAD_ORIGIN)}" gravcomp="1">'
        + _inertial((0, 0, 0), _PAD_MASS, _PAD_INERTIA)
        + _geom(f"{p}inner_finger_pad", "box", size=fmt(PAD_HALF), rgba="0.9 0.9 0.9 1")
        + f'<site name="{p}inner_finger_pad" size="0.002"/>'
        + "</body></body></body></body>"
        f'<body name="{p}inner_knuckle" pos="{fmt(ik_pos)}" quat="{q}" gravcomp="1">{_inertial(*ik)}'
        f'<joint name="{p}inner_knuckle_joint" axis="1 0 0" range="{fmt(INNER_KNUCKLE_RANGE)}" limited="true" '
        f'solimplimit="{fmt(GRIPPER_SOLIMP_HARD)}"/>'
        + _geom(f"{p}inner_knuckle_col", "capsule", fromto="0 0.004 0.005 0 0.034 0.039", size="0.008", rgba=dark)
        + "</body>"
    )


def mjcf_body() -> str:
    """The xArm6 + Robotiq subtree (``link_base`` ... pads), base at the origin, as an MJCF string.

    Collision geoms carry ``contype=conaffinity=0``; the scene creates explicit ``<pair>``s for the geoms
    listed in ``XARM6.finger_geoms`` / ``XARM6.gripper_geoms``.  The four-bar loops need
    ``mjcf_equality()`` inside the scene's ``<equality>`` section.
    """
    xml = f'<body name="link_base" gravcomp="1">{_inertial(*_BASE_INERTIAL)}'
    close = "</body>"
    for i, (name, xyz, rpy, rng, com, mass, inertia) in enumerate(_ARM):
        lim = f'range="{fmt(rng)}" limited="true"' if rng is not None else 'limited="false"'
        xml += (
            f'<body name="{name}" pos="{fmt(xyz)}" quat="{fmt(rpy_to_quat(rpy))}" gravcomp="1">'
            f"{_inertial(com, mass, inertia)}"
            f'<joint name="joint{i + 1}" axis="0 0 1" {lim}/>'
        )
        close += "</body>"
        if name == "link5":
            xml += _geom("link5_col", "capsule", fromto="0 0 0 0.07 0.03 0", size="0.042")
    xml += (
        _geom("link6_col", "capsule", fromto="0 -0.03 -0.014 0 0.02 -0.014", size="0.038")
        + '<body name="robotiq_arg2f_base_link" gravcomp="1">'
        + _inertial(*_GRIPPER_BASE_INERTIAL)
        + _geom("robotiq_base_col", "capsule", fromto="0 -0.004 0.046 0 0.004 0.046", size="0.04", rgba="0.1 0.1 0.1 1")
        + f'<site name="{TCP_SITE}" pos="0 0 {EEF_Z}" size="0.005"/>'
        + _side("left")
        + _side("right")
        + "</body>"
    )
    return xml + close


def mjcf_equality() -> str:
    """``connect`` equalities closing both four-bar loops (children of the scene's ``<equality>``)."""
    return "".join(
        f'<connect name="{s}_four_bar" body1="{s}_inner_knuckle" body2="{s}_inner_finger" '
        f'anchor="{fmt(LOOP_ANCHOR_KNUCKLE)}" solref="0.02 1" solimp="{fmt(GRIPPER_SOLIMP_HARD)}"/>'
        for s in ("left", "right")
    )


# ---- actions ----------------------------------------------------------------------------------------------------
def action_to_targets(action):
    """7-d ``pd_joint_vel`` action -> (q_target[12], v_target[12]) in MJCF joint order.

    Arm: velocity targets clip(a[:6], -1, 1) rad/s.  Gripper: ``a[6]`` is a raw joint target in radians,
    clipped to [0, 0.81] (ManiSkill's ``PDJointPosMimicController`` with ``normalize_action=False``), applied
    to both outer knuckles (mimic); passive joints get zero targets (and zero gains).
    """
    import jax.numpy as jnp

    arm_v = jnp.clip(action[..., :6], -ARM_VEL_LIMIT, ARM_VEL_LIMIT)
    g = jnp.clip(action[..., 6:7], GRIPPER_LOW, GRIPPER_HIGH)
    z = jnp.zeros_like(g)
    # MJCF order: lok, lif, lik, rok, rif, rik
    q_target = jnp.concatenate([jnp.zeros_like(arm_v), g, z, z, g, z, z], axis=-1)
    v_target = jnp.concatenate([arm_v, z, z, z, z, z, z], axis=-1)
    return q_target, v_target


def _drive(per_joint):
    """Per-MJCF-joint tuple from a dict of {'arm': x, 'driven': y} (passive joints 0)."""
    out = []
    for i in range(len(JOINT_NAMES)):
        out.append(per_joint["arm"] if i < 6 else (per_joint["driven"] if i in GRIPPER_DRIVEN else 0.0))
    return tuple(out)


# PhysX's solve of the Robotiq drive (joint friction 1 on the outer knuckles, force limit on the accumulated
# impulse, 15 TGS iterations + 1 velocity iteration), emulated per side along the parallelogram manifold
# (inner_knuckle = outer_knuckle, inner_finger = -outer_knuckle): envs/tasks/physics.py, evidence in
# lab/notes/xarm6_gripper.md
LINKAGE_DRIVE = LinkageDrive(
    sides=tuple(
        tuple(
            (JOINT_NAMES.index(f"{s}_{n}_joint"), c)
            for n, c in (("outer_knuckle", 1.0), ("inner_finger", -1.0), ("inner_knuckle", 1.0))
        )
        for s in ("left", "right")
    ),
    friction=GRIPPER_FRICTION,
    iterations=15,
    velocity_iterations=1,
    servo_damping=GRIPPER_DAMPING,
)


def _spec_kwargs():
    kw = dict(
        name=NAME,
        mjcf_body=mjcf_body,
        joint_names=JOINT_NAMES,
        ms_joint_order=MS_JOINT_ORDER,
        action_size=7,
        action_to_targets=action_to_targets,
        drive_kp=_drive({"arm": 0.0, "driven": GRIPPER_STIFFNESS}),
        drive_kd=_drive({"arm": ARM_DAMPING, "driven": GRIPPER_DAMPING}),
        drive_force_limit=_drive({"arm": ARM_FORCE_LIMIT, "driven": GRIPPER_FORCE_LIMIT}),
        arm_dofs=6,
        tcp_site=TCP_SITE,
        tcp_body="robotiq_arg2f_base_link",  # eef has the gripper base's orientation (identity offset)
        finger_bodies=FINGER_PADS,
        finger_open_axes=((0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),  # agent.is_grasping: +y of both pads
        # is_grasping reads the pad *links'* contacts; the pad box is the pad link's only collision shape
        finger_geoms=(("left_inner_finger_pad",), ("right_inner_finger_pad",)),
        # what can touch a cube or the table in these tasks: palm, inner and outer fingers.  The knuckle,
        # link5 and link6 capsules stay in the MJCF without contact pairs (each pair costs every substep
        # in MJX; they sit behind the fingers, and the demo-replay gate runs without them).
        gripper_geoms=(
            "robotiq_base_col",
            "left_inner_finger_col",
            "right_inner_finger_col",
            "left_outer_finger_col",
            "right_outer_finger_col",
        ),
        rest_qpos=REST_QPOS,
        qpos_noise=QPOS_NOISE,
        noise_mask=(1.0,) * 12,  # scene_builder adds noise to all 12 joints and does not overwrite the gripper
        base_pos=BASE_POS,
        # ManiSkill: 2 * qlimits[-1, 1] = 0 for this robot; see ungrasp_fraction() for what we use instead
        gripper_width=0.0,
        link_bodies=LINK_BODIES,
        extra_sites=(TCP_SITE,) + FINGER_PADS,
    )
    optional = dict(
        mjcf_equality=mjcf_equality,
        mjcf_asset=mjcf_asset,
        ungrasp_fn=ungrasp_fraction,
        static_reward_dofs=12,
        drive_scheme="armature",
        action_low=(-ARM_VEL_LIMIT,) * 6 + (GRIPPER_LOW,),
        action_high=(ARM_VEL_LIMIT,) * 6 + (GRIPPER_HIGH,),
        linkage_drive=LINKAGE_DRIVE,
        sticky_grasp=True,
        grasp_drift=GRASP_DRIFT,
        physics_defaults=PHYSICS_DEFAULTS,
    )
    fields = {f.name for f in dataclasses.fields(RobotSpec)}
    kw.update({k: v for k, v in optional.items() if k in fields})
    return kw


XARM6 = RobotSpec(**_spec_kwargs())


# ---- standalone model (tests, FK checks) ------------------------------------------------------------------------
def standalone_xml(timestep: float = 0.01, with_actuators: bool = True) -> str:
    """A robot-only MuJoCo model (base at ``BASE_POS``) for kinematics checks and drive experiments.  Actuators
    (when asked): 6 arm velocity servos (kv = ARM_DAMPING), 2 knuckle motors (ctrl = torque, for a test's drive law)."""
    act = "".join(f'<velocity name="a{j}" joint="{j}" kv="{ARM_DAMPING:g}"/>' for j in ARM_JOINTS) + "".join(
        f'<motor name="m_{JOINT_NAMES[i]}" joint="{JOINT_NAMES[i]}"/>' for i in GRIPPER_DRIVEN
    )
    act = f"<actuator>{act}</actuator>" if with_actuators else ""
    return (
        '<mujoco model="xarm6_robotiq"><compiler angle="radian" autolimits="true"/>'
        f"<asset>{mjcf_asset()}</asset>"
        f'<option timestep="{timestep:g}" integrator="implicitfast"/>'
        f'<worldbody><body name="xarm6_root" pos="{fmt(BASE_POS)}">{mjcf_body()}</body></worldbody>'
        f"<equality>{mjcf_equality()}</equality>{act}</mujoco>"
    )
