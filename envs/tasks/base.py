"""``CubeTaskEnv``: the brax ``Env`` shared by PickCube, PushCube and StackCube.

Why a plain ``brax.envs.base.Env`` and not ``PipelineEnv``: the physics step needs PhysX-style implicit,
force-limited joint drives (see ``_substep``) and per-contact forces for ``is_grasping``; both are easier
to get right directly on ``mjx.Data``.  ``State.pipeline_state`` is the ``mjx.Data``, so brax's own
wrappers (``brax.envs.wrappers.training.wrap``: Vmap + Episode + AutoReset) work unchanged, and the goal
is stored in ``Data.mocap_pos`` so that brax's ``AutoResetWrapper`` (which restores ``pipeline_state``)
restores it too.

Episode semantics (ManiSkill with ``ignore_terminations=True``, 50 steps): ``State.done`` stays 0 unless
``ignore_terminations=False`` (then done = success, ManiSkill's termination); the env counts
``info["steps"]`` and sets ``info["truncation"] = steps >= episode_length`` but never resets itself:
training loops (or ``envs.tasks.wrappers.AutoReset``) do that.  A non-finite physics state is replaced
by a fresh reset of that env and flagged in ``info["nonfinite"]``.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs.robots.base import RobotSpec
from envs.tasks import scene
from envs.tasks.drives import JointDrives
from envs.tasks.grasp import ContactForces, StickyGrasp, contact_forces
from envs.tasks.kinematics import ChainFK, quat_rotate

REWARD_MODES = ("normalized_dense", "dense", "sparse")


def quat_to_mat(q: jax.Array) -> jax.Array:
    """wxyz unit quaternion -> 3x3 rotation matrix."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion of a rotation about world z (what ManiSkill's ``random_quaternions(lock_x, lock_y)``
    produces: Euler XYZ (0, 0, yaw) -> matrix -> quaternion with w >= 0)."""
    q = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def angle_between(a: jax.Array, b: jax.Array) -> jax.Array:
    """ManiSkill's ``compute_angle_between`` (normalize, clip the dot product, arccos)."""
    an = a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    bn = b / jnp.maximum(jnp.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    return jnp.arccos(jnp.clip(jnp.sum(an * bn, -1), -1.0, 1.0))


class CubeTaskEnv(Env):
    """Robot + table + cubes, stepped at 20 Hz with 5 MJX substeps of 0.01 s.

    Subclasses set ``cubes`` (body names), ``max_reward`` and implement ``_sample_task`` (cube poses and
    goal), ``_evaluate``, ``_dense_reward`` and ``_obs_extra``.

    Options (all keyword): ``reward_mode`` in {normalized_dense (default), dense, sparse};
    ``episode_length`` (50); ``ignore_terminations`` (True); ``robot_init_qpos_noise`` (0.02);
    ``physics`` (a ``scene.PhysicsOptions`` or a dict of its fields); ``substeps`` (5).
    """

    cubes: tuple[str, ...] = ("cube",)
    has_goal: bool = True
    max_reward: float = 1.0
    task_name: str = ""
    # XLA options for programs that step this env on the CPU backend (read by ``rdrl_jax.loop.compiler_options``).
    # Why: under vmap, XLA:CPU's fusion pass fuses MJX's kinematic chain (quaternion products down the body
    # tree, shapes [B, 1, 4]) into single loop fusions that recompute every parent per element, so one vmapped
    # step costs ~100x a single-env step even at B = 1. Without the fusion pass a 16-env PickCube step runs at
    # ~300 env steps/s instead of ~3 on this project's 2-core CPU (benchmarks/env_throughput.py --cpu-fusion
    # both); network updates get ~1.4-2.6x slower, far less than the env gains. GPUs are not affected.
    xla_cpu_options = {"xla_disable_hlo_passes": "fusion"}

    def __init__(
        self,
        robot: RobotSpec,
        *,
        reward_mode: str = "normalized_dense",
        episode_length: int = 50,
        ignore_terminations: bool = True,
        robot_init_qpos_noise: float | None = None,
        physics: scene.PhysicsOptions | dict | None = None,
        substeps: int = scene.SUBSTEPS,
    ):
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"unknown reward_mode {reward_mode!r}; valid: {', '.join(REWARD_MODES)}")
        if physics is None or isinstance(physics, dict):  # the robot's defaults, then the caller's settings
            physics = scene.PhysicsOptions(**{**dict(robot.physics_defaults), **(physics or {})})
        self.physics = physics
        self.robot = robot
        self.reward_mode = reward_mode
        self.episode_length = int(episode_length)
        self.ignore_terminations = bool(ignore_terminations)
        self.qpos_noise = robot.qpos_noise if robot_init_qpos_noise is None else float(robot_init_qpos_noise)
        self.substeps = int(substeps)
        self.mj_model = scene.build_model(robot, self.cubes, self.physics, goal=self.has_goal)
        self.sys = mjx.put_model(self.mj_model)
        m = self.mj_model
        name = lambda t, n: mujoco.mj_name2id(m, t, n)  # noqa: E731
        obj = mujoco.mjtObj
        B, G, S, J = obj.mjOBJ_BODY, obj.mjOBJ_GEOM, obj.mjOBJ_SITE, obj.mjOBJ_JOINT
        self.nr = robot.nq
        self.tcp_site = name(S, robot.tcp_site)
        self.tcp_body = name(B, robot.tcp_body)
        self.finger_body = tuple(name(B, b) for b in robot.finger_bodies)
        self.finger_geom_ids = tuple(np.array([name(G, g) for g in gs]) for gs in robot.finger_geoms)
        self.cube_body = {c: name(B, c) for c in self.cubes}
        self.cube_geom = {c: name(G, c) for c in self.cubes}
        self.cube_qadr = {c: int(m.jnt_qposadr[name(J, c)]) for c in self.cubes}
        self.cube_dadr = {c: int(m.jnt_dofadr[name(J, c)]) for c in self.cubes}
        # hinge joints of the arm (PhysX reports each joint rotation with w >= 0, i.e. angles wrapped to
        # (-pi, pi]; MuJoCo composes cos(q/2): the TCP quaternion differs by prod sign(cos(q_j / 2)))
        hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
        self._arm_hinge = np.array(
            [i for i in range(robot.arm_dofs) if m.jnt_type[name(J, robot.joint_names[i])] == hinge]
        )
        self._rest = jnp.asarray(robot.rest_qpos)
        self._noise_mask = jnp.asarray(robot.noise_mask)
        self._data0 = mjx.make_data(self.sys)
        self.drives = JointDrives(
            self.sys,
            robot,
            pads=[name(G, gs[0]) for gs in robot.finger_geoms],
            obstacles=[self.cube_geom[c] for c in self.cubes],
            mj_model=m,
            yield_above=self.physics.loop_yield_above,
        )
        self.fk = ChainFK(m, [self.tcp_body, *self.finger_body])
        stick = robot.sticky_grasp and self.physics.sticky_grasp
        drift = robot.grasp_drift is not None and self.physics.grasp_drift
        grasp = None
        if stick or drift:
            cubes = [(self.cube_geom[c], self.cube_qadr[c], self.cube_dadr[c], self.cube_body[c]) for c in self.cubes]
            grasp = StickyGrasp(self.sys, m, [name(G, gs[0]) for gs in robot.finger_geoms], cubes)
        self.sticky = grasp if stick else None  # the pads' contacts with the cubes: sticking friction, squeeze
        self._squeeze = grasp.squeeze if drift else None
        self._drift = None if not drift else jnp.asarray(robot.grasp_drift, jnp.float32)
        if drift and self._drift.shape != (self.nr,):
            raise ValueError(f"grasp_drift needs one torque per robot joint ({self.nr}), got {self._drift.shape}")
        self._tcp_offset = np.array(m.site_pos[self.tcp_site])
        if (
            np.any(m.site_quat[self.tcp_site] != np.array([1.0, 0, 0, 0]))
            or m.site_bodyid[self.tcp_site] != self.tcp_body
        ):
            raise ValueError("tcp_site must sit on tcp_body with identity orientation")

    # ------------------------------------------------------------------ brax Env API
    @property
    def observation_size(self) -> int:
        return 2 * self.nr + self._obs_extra_size  # agent qpos + qvel, then the task's extras

    @property
    def action_size(self) -> int:
        return self.robot.action_size

    @property
    def action_low(self) -> jax.Array:
        """Lower corner of the action box (``rdrl_jax.loop.action_bounds`` reads it)."""
        low = self.robot.action_low
        return -jnp.ones(self.action_size) if low is None else jnp.asarray(low, jnp.float32)

    @property
    def action_high(self) -> jax.Array:
        high = self.robot.action_high
        return jnp.ones(self.action_size) if high is None else jnp.asarray(high, jnp.float32)

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """Samples ManiSkill's initial distribution; pure and jittable (vmap it for a batch)."""
        rng, key = jax.random.split(rng)
        d = self._reset_data(key)
        info = self._evaluate(d, self._zero_grasp(d))
        obs = self._obs(d, info)
        reward = self._reward(d, info)
        zero = jnp.zeros(())
        info = dict(info)
        info.update(rng=rng, steps=zero, truncation=zero, nonfinite=zero)
        return State(d, obs, reward, zero, self._metrics(info), info)

    def step(self, state: State, action: jax.Array) -> State:
        """One 20 Hz control step: 5 physics substeps under the drives' targets, then obs/reward."""
        self.robot.check_action(action)
        if action.ndim != 1:
            raise ValueError(
                f"step() takes one env's action of shape ({self.action_size},); vmap for batches, got {action.shape}"
            )
        q_t, v_t = self.robot.action_to_targets(action)
        d = state.pipeline_state

        def body(carry, _):
            return self._substep(*carry, q_t, v_t), None

        squeeze = jnp.zeros(()) if self._drift is None else self._squeeze(d)
        (d, _), _ = jax.lax.scan(body, (d, squeeze), None, length=self.substeps)
        ok = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        rng, key = jax.random.split(state.info["rng"])
        d = jax.lax.cond(ok, lambda: d, lambda: self._reset_from(d, key))
        with jax.named_scope("sense"):  # named scopes let benchmarks.kernel_profile split the step's time
            grasp = self._grasp_flags(d)
            info = self._evaluate(d, grasp)
            obs = self._obs(d, info)
            reward = self._reward(d, info)
        steps = jnp.where(ok, state.info["steps"] + 1, 0.0)
        truncation = jnp.where(ok, (steps >= self.episode_length).astype(jnp.float32), 1.0)
        done = jnp.zeros(()) if self.ignore_terminations else info["success"]
        info = dict(info)
        info.update(rng=rng, steps=steps, truncation=truncation, nonfinite=1.0 - ok.astype(jnp.float32))
        # keep keys that wrappers added (EpisodeWrapper's steps/truncation, AutoReset's first_*)
        merged = dict(state.info)
        merged.update(info)
        metrics = dict(state.metrics)  # likewise keep metrics that wrappers added (brax's SAC adds "reward")
        metrics.update(self._metrics(info))
        return state.replace(
            pipeline_state=d, obs=obs, reward=reward, done=done.astype(jnp.float32), metrics=metrics, info=merged
        )

    # ------------------------------------------------------------------ physics
    def _substep(self, d: mjx.Data, squeeze: jax.Array, q_t: jax.Array, v_t: jax.Array):
        """One physics substep: ``(d, squeeze(d)) -> (d1, squeeze(d1))``.  ``squeeze``, the pads' grip on a cube
        in the substep before (its contacts and solve), drives PhysX's arm drift while a cube is held; it is
        carried so that the contact forces are evaluated once per substep."""
        f_ext = None if self._drift is None else self._drift * squeeze
        d1 = self.drives.substep(d, q_t, v_t, f_ext)
        if self.sticky is None:
            return d1, (squeeze if self._drift is None else self._squeeze(d1))
        with jax.named_scope("sticky_grasp"):
            d1, squeeze1 = self.sticky.hold(d, d1, self.grasp_anchor)
        return d1, (squeeze if self._drift is None else squeeze1)

    def grasp_anchor(self, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The frame a held cube moves with: the midpoint of the two finger (pad) bodies, oriented as the TCP
        body.  The pads, not the gripper base: with both finger drives saturated the grasp's sideways position is
        neutral and the fingers wander together; a cube pinned to the base would leave one pad behind."""
        fk = self.fk(qpos)
        mid = 0.5 * (fk[self.finger_body[0]][0] + fk[self.finger_body[1]][0])
        return mid, fk[self.tcp_body][1]

    def _reset_data(self, key: jax.Array) -> mjx.Data:
        k_q, k_task = jax.random.split(key)
        noise = self.qpos_noise * jax.random.normal(k_q, (self.nr,)) * self._noise_mask
        qpos = jnp.asarray(self.mj_model.qpos0).at[: self.nr].set(self._rest + noise)
        cube_poses, goal = self._sample_task(k_task)
        for c, pose in cube_poses.items():
            qpos = qpos.at[self.cube_qadr[c] : self.cube_qadr[c] + 7].set(pose)
        d = self._data0.replace(qpos=qpos, qvel=jnp.zeros(self.sys.nv))
        if self.has_goal:
            d = d.replace(mocap_pos=goal[None, :])
        return d

    def _reset_from(self, d: mjx.Data, key: jax.Array) -> mjx.Data:
        """A fresh reset for an env whose physics went non-finite (only state fields matter: every
        derived field is recomputed by the next ``forward``)."""
        return self._reset_data(key)

    # ------------------------------------------------------------------ sensing
    def tcp_pose(self, d: mjx.Data) -> jax.Array:
        """TCP pose xyz + wxyz (from ``qpos``, i.e. after the step) with ManiSkill's quaternion sign."""
        pos, quat = self.fk(d.qpos)[self.tcp_body]
        sign = jnp.prod(jnp.sign(jnp.cos(0.5 * d.qpos[self._arm_hinge])))
        sign = jnp.where(sign == 0, 1.0, sign)
        return jnp.concatenate([pos + quat_rotate(quat, jnp.asarray(self._tcp_offset)), quat * sign])

    def cube_pose(self, d: mjx.Data, c: str) -> jax.Array:
        a = self.cube_qadr[c]
        return d.qpos[a : a + 7]

    def cube_vel(self, d: mjx.Data, c: str) -> tuple[jax.Array, jax.Array]:
        """(linear, angular) velocity in the world frame (MuJoCo keeps free-joint angular velocity in the
        body frame; ManiSkill reports world frame)."""
        a = self.cube_dadr[c]
        R = quat_to_mat(self.cube_pose(d, c)[3:])
        return d.qvel[a : a + 3], R @ d.qvel[a + 3 : a + 6]

    def pair_force(
        self, d: mjx.Data, geoms_a: np.ndarray, geom_b: int, forces: ContactForces | None = None
    ) -> jax.Array:
        """Net contact force (world frame, N) exerted *on* the geoms ``geoms_a`` by ``geom_b`` during the
        last substep -- ManiSkill's ``get_pairwise_contact_forces(a, b)``.  ``forces``: ``contact_forces(sys, d)``
        where the caller has them already."""
        con = d._impl.contact
        if con.dim.size == 0:
            return jnp.zeros(3)
        forces = contact_forces(self.sys, d) if forces is None else forces
        g = con.geom
        in_a0 = jnp.isin(g[:, 0], jnp.asarray(geoms_a))
        in_a1 = jnp.isin(g[:, 1], jnp.asarray(geoms_a))
        sign = jnp.where(in_a1 & (g[:, 0] == geom_b), 1.0, 0.0) - jnp.where(in_a0 & (g[:, 1] == geom_b), 1.0, 0.0)
        return jnp.sum(sign[:, None] * forces.world, axis=0)

    def is_grasping(
        self,
        d: mjx.Data,
        cube: str,
        min_force: float = 0.5,
        max_angle: float = 85.0,
        forces: ContactForces | None = None,
    ) -> jax.Array:
        """ManiSkill's ``Panda.is_grasping``: both fingers push on the cube with >= 0.5 N, each force
        within 85 degrees of that finger's opening direction."""
        if forces is None and d._impl.contact.dim.size:
            forces = contact_forces(self.sys, d)
        flags = []
        fingers = zip(self.finger_body, self.finger_geom_ids, self.robot.finger_open_axes, strict=True)
        for f_body, geoms, axis in fingers:
            force = self.pair_force(d, geoms, self.cube_geom[cube], forces)
            direction = quat_rotate(self.fk(d.qpos)[f_body][1], jnp.asarray(axis))
            angle = jnp.rad2deg(angle_between(direction, force))
            flags.append((jnp.linalg.norm(force) >= min_force) & (angle <= max_angle))
        return (flags[0] & flags[1]).astype(jnp.float32)

    def _grasp_flags(self, d: mjx.Data) -> dict[str, jax.Array]:
        # one evaluation of the contact forces for every finger and cube
        forces = contact_forces(self.sys, d) if d._impl.contact.dim.size else None
        return {c: self.is_grasping(d, c, forces=forces) for c in self.cubes}

    def _zero_grasp(self, d: mjx.Data) -> dict[str, jax.Array]:
        return {c: jnp.zeros(()) for c in self.cubes}

    def robot_qpos(self, d):
        return d.qpos[: self.nr]

    def robot_qvel(self, d):
        return d.qvel[: self.nr]

    def goal_pos(self, d: mjx.Data) -> jax.Array:
        return d.mocap_pos[0]

    def _obs(self, d: mjx.Data, info) -> jax.Array:
        """ManiSkill ``obs_mode="state"``: agent qpos, qvel, then the task's ``_get_obs_extra`` in order."""
        parts = [self.robot.qpos_to_maniskill(self.robot_qpos(d)), self.robot.qpos_to_maniskill(self.robot_qvel(d))]
        parts += [jnp.atleast_1d(x) for x in self._obs_extra(d, info)]
        return jnp.concatenate(parts).astype(jnp.float32)

    def _reward(self, d, info) -> jax.Array:
        if self.reward_mode == "sparse":
            return info["success"].astype(jnp.float32)
        r = self._dense_reward(d, info)
        if self.reward_mode == "normalized_dense":
            r = r / self.max_reward
        return r.astype(jnp.float32)

    def _metrics(self, info) -> dict[str, jax.Array]:
        return {"success": info["success"]}

    # ------------------------------------------------------------------ task hooks
    def _sample_task(self, key) -> tuple[dict[str, jax.Array], jax.Array]:
        raise NotImplementedError

    def _evaluate(self, d, grasp) -> dict[str, jax.Array]:
        raise NotImplementedError

    def _dense_reward(self, d, info) -> jax.Array:
        raise NotImplementedError

    def _obs_extra(self, d, info) -> Sequence[jax.Array]:
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers for tests/validation
    def compute(self, d: mjx.Data, grasp: dict[str, jax.Array] | None = None):
        """(obs, dense reward, info) of a physics state; ``grasp`` overrides the contact-based
        is_grasping flags (used to compare with ManiSkill from identical states)."""
        g = self._grasp_flags(d) if grasp is None else grasp
        info = self._evaluate(d, g)
        return self._obs(d, info), self._dense_reward(d, info), info
