"""A small robot-spec interface shared by every robot port (Panda here, xArm6 in ``xarm6.py``).

Why a spec and not a class hierarchy: the task code (``envs/tasks``) only needs a handful of facts about
a robot -- how to emit its MJCF subtree, how a normalized ``pd_joint_vel`` action becomes drive targets,
where the TCP and the finger pads are, and how ManiSkill orders its joints.  Keeping those facts in one
frozen dataclass makes the tasks robot-agnostic and lets a new robot be added by writing one module that
returns a ``RobotSpec``.

Drive model (shared by all robots): every actuated joint is a PhysX-style joint drive

    f = clip(kp * (q_target - q) + kd * (v_target - v), -force_limit, force_limit)

which is what ManiSkill's ``PDJointVelController`` (kp = 0) and ``PDJointPosMimicController`` set on the
SAPIEN joints.  The tasks integrate it implicitly (see ``envs.tasks.physics``) because PhysX does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class LinkageDrive:
    """A closed-linkage gripper driven through one joint per side (``RobotSpec.linkage_drive``).

    Attributes:
      sides: per side, ``((joint, coefficient), ...)`` in MJCF joint indices: the driven joint first (coefficient
        1), then the passive joints with their coefficient along the linkage's one-dof manifold.
      friction: PhysX joint friction coefficient of the driven joints (ManiSkill: 1.0 on the Robotiq knuckles).
      iterations / velocity_iterations: the scene's TGS position / velocity iterations (ManiSkill: 15 / 1).
      servo_damping: damping of the implicit velocity servo that realises the emulated velocity in the MuJoCo
        solve (large against the links' inertia / dt, so that the servo reaches its target in free space).
      servo_slack: how far (rad/s) the MuJoCo solve may miss the servo's target velocity before the side counts as
        blocked and gets the drive's limit as a plain force.  The servo is so stiff (``servo_damping``) that a
        solver miss of flim / servo_damping = 5e-5 rad/s already exceeds the force limit; such misses are noise
        of the loop's soft constraints, not a contact (lab/notes/xarm6_gripper.md, *The gripper's one-step response*).
    """

    sides: tuple[tuple[tuple[int, float], ...], ...]
    friction: float = 1.0
    iterations: int = 15
    velocity_iterations: int = 1
    servo_damping: float = 2000.0
    servo_slack: float = 0.05

    @property
    def driven(self) -> tuple[int, ...]:
        return tuple(side[0][0] for side in self.sides)

    def patterns(self, nr: int) -> np.ndarray:
        """[sides, nr] joint patterns of the linkages' manifold directions."""
        s = np.zeros((len(self.sides), nr))
        for i, side in enumerate(self.sides):
            for j, c in side:
                s[i, j] = c
        return s


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """Everything a task needs to know about one robot.

    Attributes:
      name: ManiSkill robot uid (also the articulation name in ``env.get_state_dict()``).
      mjcf_body: ``f() -> str``: the robot's ``<body>`` subtree (MJCF), rooted at the base link, in the
        base frame; the scene builder places it at ``base_pos``.  Primitive collision geoms, or convex meshes
        declared by ``mjcf_asset``.
      joint_names: actuated joint names in MJCF order (qpos/qvel order of the robot).
      ms_joint_order: ``ms_joint_order[i]`` = index in ManiSkill's active-joint order of MJCF joint ``i``
        (identity for the Panda; differs where SAPIEN orders joints breadth-first).
      action_size: size of the normalized ``pd_joint_vel`` action.
      action_to_targets: ``f(action[action_size]) -> (q_target[nq], v_target[nq])``; clips the action to
        [-1, 1] and maps it exactly as ManiSkill's controllers do.
      drive_kp, drive_kd, drive_force_limit: per joint drive gains (see module docstring).
      arm_dofs: the first ``arm_dofs`` joints form the arm (used by ``is_static`` and rewards that drop
        the gripper velocities).
      tcp_site: name of the MJCF site at ManiSkill's ``ee_link`` (TCP).
      tcp_body: body that carries ``tcp_site`` with identity relative orientation (its ``xquat`` is the
        TCP orientation; using it avoids a matrix->quaternion conversion).
      finger_bodies: (left, right) finger links used by ``is_grasping``.
      finger_open_axes: per finger, the local axis whose world direction is the finger's opening
        direction (ManiSkill: left ``+y``, right ``-y``).
      finger_geoms: per finger, collision geoms that may touch objects.
      gripper_geoms: other gripper geoms (palm) that may touch objects and the table.
      rest_qpos: rest configuration (MJCF order).
      qpos_noise: std of the Gaussian reset noise added to ``rest_qpos``.
      noise_mask: 1 where reset noise applies (ManiSkill overwrites the finger joints after sampling).
      base_pos: world position of the robot base.
      gripper_width: ``2 * upper limit of the last finger joint`` (StackCube's ungrasp reward).
      link_bodies: URDF link names that exist as MJCF bodies (for FK validation).
      extra_sites: URDF frames modelled as sites (e.g. finger pads), for FK validation.
    """

    name: str
    mjcf_body: Callable[[], str]
    joint_names: tuple[str, ...]
    ms_joint_order: tuple[int, ...]
    action_size: int
    action_to_targets: Callable[[jax.Array], tuple[jax.Array, jax.Array]]
    drive_kp: tuple[float, ...]
    drive_kd: tuple[float, ...]
    drive_force_limit: tuple[float, ...]
    arm_dofs: int
    tcp_site: str
    tcp_body: str
    finger_bodies: tuple[str, str]
    finger_open_axes: tuple[Vec3, Vec3]
    finger_geoms: tuple[tuple[str, ...], tuple[str, ...]]
    gripper_geoms: tuple[str, ...]
    rest_qpos: tuple[float, ...]
    qpos_noise: float
    noise_mask: tuple[float, ...]
    base_pos: Vec3
    gripper_width: float
    link_bodies: tuple[str, ...] = ()
    extra_sites: tuple[str, ...] = ()
    # --- optional hooks (added for the xArm6 + Robotiq port; the defaults are the Panda behaviour) ---
    # mjcf_equality: ``f() -> str`` of ``<equality>`` children (the Robotiq's four-bar ``connect``s)
    mjcf_equality: Callable[[], str] | None = None
    # mjcf_asset: ``f() -> str`` of ``<asset>`` children ``mjcf_body`` refers to (the Robotiq fingers' prisms)
    mjcf_asset: Callable[[], str] | None = None
    # static_reward_dofs: joints whose velocities PickCube's static *reward* uses (ManiSkill strips the
    # fingers only for panda/widowxai/so100: the xArm6 uses all 12); None -> ``arm_dofs``
    static_reward_dofs: int | None = None
    # ungrasp_fn: ``f(qpos in ManiSkill order) -> ungrasp reward`` for StackCube; None -> ManiSkill's
    # ``sum(qpos[-2:]) / gripper_width`` (finite only where the last joint's upper limit is > 0)
    ungrasp_fn: Callable[[jax.Array], jax.Array] | None = None
    # drive_scheme: "resolve" (default) or "armature" (implicit drive damping as added joint inertia, so
    # equality constraints such as closed linkages see it; see ``envs.tasks.drives.JointDrives.armature``)
    drive_scheme: str = "resolve"
    # drive_solver_iterations: emulate PhysX's *unconverged* TGS drive solve on the arm joints (PhysX runs
    # ``solver_position_iterations`` substeps of dt/N, each one Gauss-Seidel pass over the joint drives);
    # None -> the exact (converged) implicit drive.  Only with drive_scheme="armature"; see
    # ``envs.tasks.drives.JointDrives.tgs_free_velocity`` for why it matters (Panda's base joint lags more in PhysX)
    drive_solver_iterations: int | None = None
    # action_low / action_high: the action box the learners scale their outputs to; None -> ManiSkill's
    # normalised [-1, 1] on every dimension (the xArm6's gripper takes raw radians in [0, 0.81])
    action_low: tuple[float, ...] | None = None
    action_high: tuple[float, ...] | None = None
    # linkage_drive: a closed-linkage gripper driven through one joint per side whose PhysX TGS solve (joint
    # friction, accumulated force limit, substeps) is emulated per side; None -> the implicit drive on every joint.
    # Only with drive_scheme="armature"; see ``envs.tasks.physics``
    linkage_drive: LinkageDrive | None = None
    # sticky_grasp: a cube held between both pads moves rigidly with the gripper while the pads' friction can
    # hold it (PhysX's anchored patch friction; MuJoCo's soft friction creeps); see ``envs.tasks.grasp``.  The
    # pads are the first geom of each ``finger_geoms`` entry.  PhysicsOptions.sticky_grasp can switch it off.
    sticky_grasp: bool = False
    # grasp_drift: a torque on each robot joint per newton of the pads' squeeze on a cube (``StickyGrasp.squeeze``),
    # [nq], applied every substep: PhysX's unconverged solve leaks a held cube's squeeze into the arm (the xArm6's
    # joint 5; evidence at ``envs.robots.xarm6.GRASP_DRIFT``).  None -> no such load.  PhysicsOptions.grasp_drift
    # can switch it off.  Needs drive_scheme="armature".
    grasp_drift: tuple[float, ...] | None = None
    # physics_defaults: ``PhysicsOptions`` fields this robot's scenes start from, as (name, value) pairs; a caller's
    # ``physics`` dict goes on top, an explicit ``PhysicsOptions`` replaces them.  The xArm6 takes elliptic friction
    # cones (PhysX's friction is isotropic; lab/notes/xarm6_gripper.md, *PhysX loses its own PushCube demos*); () -> the
    # PhysicsOptions defaults
    physics_defaults: tuple[tuple[str, object], ...] = ()

    @property
    def nq(self) -> int:
        """Number of robot joints (all hinge/slide, so also the number of dofs)."""
        return len(self.joint_names)

    def qpos_from_maniskill(self, q_ms):
        """ManiSkill active-joint order -> MJCF order (works on numpy and jax arrays, any batch dims)."""
        return q_ms[..., np.asarray(self.ms_joint_order)]

    def qpos_to_maniskill(self, q):
        """MJCF order -> ManiSkill active-joint order (inverse of ``qpos_from_maniskill``)."""
        inv = np.argsort(np.asarray(self.ms_joint_order))
        return q[..., inv]

    def check_action(self, action: jax.Array) -> None:
        """Raises at trace time if ``action`` does not end in ``action_size`` (a clear error beats a
        broadcasting surprise deep inside the physics)."""
        if action.shape[-1:] != (self.action_size,):
            raise ValueError(
                f"{self.name}: action must have shape (..., {self.action_size}), got {tuple(action.shape)}"
            )


def rpy_to_quat(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes X, Y, Z, i.e. R = Rz(y) Ry(p) Rx(r)) -> wxyz quaternion."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def fmt(v) -> str:
    """Formats numbers for MJCF attributes with enough digits for sub-micron frames."""
    return " ".join(f"{float(x):.10g}" for x in np.atleast_1d(v))


def normalized_to_range(a: jax.Array, low, high) -> jax.Array:
    """ManiSkill's ``clip_and_scale_action``: clip to [-1, 1], then map affinely onto [low, high]."""
    a = jnp.clip(a, -1.0, 1.0)
    return low + 0.5 * (a + 1.0) * (high - low)
