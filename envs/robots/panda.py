"""Franka Panda as ManiSkill 3.0.1 builds it (``agents/robots/panda/panda.py`` + ``panda_v2.urdf``).

Every number below was read off ``mani_skill/assets/robots/panda/panda_v2.urdf`` (joint origins, axes,
limits, link inertials, finger collision boxes) and ``panda.py`` (controller gains, rest keyframe).  The
MJCF is generated here; no ManiSkill file is copied.

Deliberate simplifications (all for MJX speed, see the issue):
  * collision only where the cube tasks need it: the two finger tips (the URDF's "rubber tip" boxes) and
    one capsule around the palm (bounding box of ``hand.stl``: x +-0.0316, y -0.104..0.100,
    z -0.026..0.066).  Arm links have no collision geoms (in 50-step tabletop episodes they do not reach
    the cubes or the table).  The other three finger boxes are kept as visual-only geoms.
  * gravity is off for every link (``gravcomp=1``) exactly like ManiSkill's ``balance_passive_force``.
  * no passive joint damping/friction: ManiSkill's controllers overwrite the URDF drive damping and set
    joint friction to 0.
"""

from __future__ import annotations

import numpy as np

from envs.robots.base import RobotSpec, fmt, normalized_to_range, rpy_to_quat

# name, parent, origin xyz, origin rpy, axis, (lower, upper), inertial com, mass, (ixx iyy izz ixy ixz iyz)
_ARM = [
    (
        "panda_link1",
        (0, 0, 0.333),
        (0, 0, 0),
        (-2.8973, 2.8973),
        (0.003875, 0.002081, -0.04762),
        4.970684,
        (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169),
    ),
    (
        "panda_link2",
        (0, 0, 0),
        (-np.pi / 2, 0, 0),
        (-1.7628, 1.7628),
        (-0.003141, -0.02872, 0.003495),
        0.646926,
        (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704),
    ),
    (
        "panda_link3",
        (0, -0.316, 0),
        (np.pi / 2, 0, 0),
        (-2.8973, 2.8973),
        (2.7518e-02, 3.9252e-02, -6.6502e-02),
        3.228604,
        (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805),
    ),
    (
        "panda_link4",
        (0.0825, 0, 0),
        (np.pi / 2, 0, 0),
        (-3.0718, -0.0698),
        (-5.317e-02, 1.04419e-01, 2.7454e-02),
        3.587895,
        (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641),
    ),
    (
        "panda_link5",
        (-0.0825, 0.384, 0),
        (-np.pi / 2, 0, 0),
        (-2.8973, 2.8973),
        (-1.1953e-02, 4.1065e-02, -3.8437e-02),
        1.225946,
        (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229),
    ),
    (
        "panda_link6",
        (0, 0, 0),
        (np.pi / 2, 0, 0),
        (-0.0175, 3.7525),
        (6.0149e-02, -1.4117e-02, -1.0517e-02),
        1.666555,
        (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341),
    ),
    (
        "panda_link7",
        (0.088, 0, 0),
        (np.pi / 2, 0, 0),
        (-2.8973, 2.8973),
        (1.0517e-02, -4.252e-03, 6.1597e-02),
        0.735522,
        (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741),
    ),
]
_LINK0_INERTIAL = (
    (-0.041018, -0.00014, 0.049974),
    0.629769,
    (0.00315, 0.00388, 0.004285, 8.2904e-07, 0.00015, 8.2299e-06),
)
_HAND_INERTIAL = ((-0.01, 0, 0.03), 0.73, (0.001, 0.0025, 0.0017, 0, 0, 0))
_FINGER_INERTIAL = ((0, 0, 0), 0.015, (2.375e-06, 2.375e-06, 7.5e-07, 0, 0, 0))
LINK8_Z = 0.107  # panda_joint8 (fixed)
HAND_YAW = -np.pi / 4  # panda_hand_joint rpy (fixed)
TCP_Z = 0.1034  # panda_hand_tcp_joint (fixed)
FINGER_Z = 0.0584  # panda_finger_joint{1,2} origin
PAD_Z = 0.0455  # panda_{left,right}finger_pad_joint (fixed)
FINGER_RANGE = (0.0, 0.04)
# finger joint limits as (nearly) hard as PhysX's: MuJoCo's limit regulariser uses the compile-time inverse
# weight of the bare 15 g finger (not the drive's implicit inertia), so the default dmax = 0.95 lets the
# closing drive (~10 N at the lower limit) push the fingers ~6 mm past 0; dmax = 0.9999 keeps it < 0.1 mm
FINGER_SOLIMPLIMIT = (0.9999, 0.9999, 0.001, 0.5, 2.0)
# finger collision boxes (left finger; the right one mirrors y and roll): name, xyz, roll, full size
_FINGER_BOXES = [
    ("mount", (0, 18.5e-3, 11e-3), 0.0, (22e-3, 15e-3, 20e-3)),
    ("sledge", (0, 6.8e-3, 2.2e-3), 0.0, (22e-3, 8.8e-3, 3.8e-3)),
    ("diag", (0, 15.9e-3, 28.35e-3), np.pi / 6, (17.5e-3, 7e-3, 23.5e-3)),
    ("pad", (0, 7.58e-3, 45.25e-3), 0.0, (17.5e-3, 15.2e-3, 18.5e-3)),
]
# finger boxes that collide with the cubes (and the table).  The pad alone grasps, but when the closed
# gripper pushes a cube (PushCube, and the planner's passes over a cube) ManiSkill's fingers rest on the
# cube's top with the mount/diagonal boxes (up to ~50 N, which holds the arm up); without them the
# fingertips dive into the table and jam
FINGER_COLLISION_BOXES = ("pad", "mount", "diag")
REST_QPOS = (0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.04, 0.04)

# controller constants (panda.py): pd_joint_vel arm, PDJointPosMimic gripper
ARM_DAMPING, ARM_FORCE_LIMIT, ARM_VEL_LIMIT = 100.0, 100.0, 1.0
GRIPPER_STIFFNESS, GRIPPER_DAMPING, GRIPPER_FORCE_LIMIT = 1000.0, 100.0, 100.0
GRIPPER_LOW, GRIPPER_HIGH = -0.01, 0.04


def _inertial(com, mass, inertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return f'<inertial pos="{fmt(com)}" mass="{mass:.10g}" fullinertia="{fmt((ixx, iyy, izz, ixy, ixz, iyz))}"/>'


def _finger(side: str) -> str:
    """One finger body: URDF prismatic joint along +y (left) / -y (right) of the hand frame."""
    s = 1.0 if side == "left" else -1.0
    name = f"panda_{side}finger"
    jname = "panda_finger_joint1" if side == "left" else "panda_finger_joint2"
    geoms = []
    for gname, (x, y, z), roll, size in _FINGER_BOXES:
        quat = rpy_to_quat((s * roll, 0, 0))
        half = np.asarray(size) / 2
        # contacts are explicit <pair>s in the scene (FINGER_COLLISION_BOXES); the rest are visual only
        group = 3 if gname in FINGER_COLLISION_BOXES else 1
        cls = f'contype="0" conaffinity="0" group="{group}"'
        geoms.append(
            f'<geom name="{name}_{gname}" type="box" pos="{fmt((x, s * y, z))}" quat="{fmt(quat)}" '
            f'size="{fmt(half)}" mass="0" {cls} rgba="0.3 0.3 0.3 1"/>'
        )
    return (
        f'<body name="{name}" pos="0 0 {FINGER_Z}" gravcomp="1">'
        f"{_inertial(*_FINGER_INERTIAL)}"
        f'<joint name="{jname}" type="slide" axis="0 {s:g} 0" range="{fmt(FINGER_RANGE)}" limited="true" '
        f'solimplimit="{fmt(FINGER_SOLIMPLIMIT)}"/>'
        + "".join(geoms)
        + f'<site name="{name}_pad" pos="0 0 {PAD_Z}" size="0.002"/>'
        + "</body>"
    )


def mjcf_body() -> str:
    """The Panda subtree (``panda_link0`` ... fingers), base at the origin, as an MJCF string."""
    xml = f'<body name="panda_link0" gravcomp="1">{_inertial(*_LINK0_INERTIAL)}'
    close = "</body>"
    for i, (name, xyz, rpy, rng, com, mass, inertia) in enumerate(_ARM):
        xml += (
            f'<body name="{name}" pos="{fmt(xyz)}" quat="{fmt(rpy_to_quat(rpy))}" gravcomp="1">'
            f"{_inertial(com, mass, inertia)}"
            f'<joint name="panda_joint{i + 1}" type="hinge" axis="0 0 1" range="{fmt(rng)}" limited="true"/>'
        )
        close += "</body>"
    hand_quat = rpy_to_quat((0, 0, HAND_YAW))
    xml += (
        f'<body name="panda_link8" pos="0 0 {LINK8_Z}">'
        f'<body name="panda_hand" quat="{fmt(hand_quat)}" gravcomp="1">{_inertial(*_HAND_INERTIAL)}'
        '<geom name="panda_hand_capsule" type="capsule" fromto="0 -0.075 0.035 0 0.075 0.035" size="0.031" '
        'mass="0" contype="0" conaffinity="0" group="3"/>'
        f'<site name="panda_hand_tcp" pos="0 0 {TCP_Z}" size="0.005"/>'
        + _finger("left")
        + _finger("right")
        + "</body></body>"
    )
    return xml + close


def _action_to_targets(action):
    """Normalized action -> drive targets, exactly ManiSkill's ``pd_joint_vel`` + mimic gripper.

    Arm: velocity targets = clip(a, -1, 1) (the controller's [-1, 1] rad/s box is the normalized box).
    Gripper: a in [-1, 1] -> [-0.01, 0.04] (0.015 + 0.025 a), same target for both fingers.
    """
    import jax.numpy as jnp

    arm_v = jnp.clip(action[..., :7], -ARM_VEL_LIMIT, ARM_VEL_LIMIT)
    g = normalized_to_range(action[..., 7:8], GRIPPER_LOW, GRIPPER_HIGH)
    zeros = jnp.zeros_like(arm_v)
    q_target = jnp.concatenate([zeros, g, g], axis=-1)
    v_target = jnp.concatenate([arm_v, jnp.zeros_like(g), jnp.zeros_like(g)], axis=-1)
    return q_target, v_target


PANDA = RobotSpec(
    name="panda",
    mjcf_body=mjcf_body,
    joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1", "panda_finger_joint2"),
    ms_joint_order=tuple(range(9)),
    action_size=8,
    action_to_targets=_action_to_targets,
    drive_kp=(0.0,) * 7 + (GRIPPER_STIFFNESS,) * 2,
    drive_kd=(ARM_DAMPING,) * 7 + (GRIPPER_DAMPING,) * 2,
    drive_force_limit=(ARM_FORCE_LIMIT,) * 7 + (GRIPPER_FORCE_LIMIT,) * 2,
    arm_dofs=7,
    tcp_site="panda_hand_tcp",
    tcp_body="panda_hand",
    finger_bodies=("panda_leftfinger", "panda_rightfinger"),
    finger_open_axes=((0.0, 1.0, 0.0), (0.0, -1.0, 0.0)),
    finger_geoms=tuple(tuple(f"panda_{side}finger_{b}" for b in FINGER_COLLISION_BOXES) for side in ("left", "right")),
    gripper_geoms=("panda_hand_capsule",),
    rest_qpos=REST_QPOS,
    qpos_noise=0.02,
    noise_mask=(1.0,) * 7 + (0.0, 0.0),
    base_pos=(-0.615, 0.0, 0.0),
    gripper_width=2 * FINGER_RANGE[1],
    link_bodies=(
        ("panda_link0",)
        + tuple(a[0] for a in _ARM)
        + ("panda_link8", "panda_hand", "panda_leftfinger", "panda_rightfinger")
    ),
    extra_sites=("panda_hand_tcp", "panda_leftfinger_pad", "panda_rightfinger_pad"),
    # the implicit drives enter the mass matrix the contact solver sees (``envs.tasks.drives.JointDrives.armature``):
    # with "resolve" the contact solve saw bare 15 g fingers under an explicit ~30 N drive force, and the
    # fingers sank ~2 cm into the cube (replayed grasps failed 12/12); with it they stop at 0.0183 m like PhysX
    drive_scheme="armature",
    # PhysX's TGS drive solve is not converged at ManiSkill's 15 position iterations (constants_panda.json
    # sim_config); emulating it takes the recorded free-space sweep from 4.7 % to 0.18 % of the joint motion
    drive_solver_iterations=15,
)
