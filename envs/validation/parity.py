"""Parity of the MJX ports with ManiSkill, measured on the committed reference fixtures.

Every check returns plain floats so tests can gate on them and ``python -m envs.validation`` can print a table.
To keep XLA:CPU compile time down (it dominates on CI), everything runs through one jitted, vmapped step over a
fixed batch of ``BATCH`` episodes (fixtures are padded to it) and one jitted, vmapped state -> obs/reward/flags.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.maniskill import GOAL_ACTOR, state_from_maniskill
from envs.validation.set_names import HELD_OUT

FIXTURES = pathlib.Path(__file__).parent / "fixtures"
# the held-out sets (generate_holdout.py), by name: what each is and what was tuned on it in set_names; the lab's
# later ones go through ``python -m envs.validation --set-dir`` or ``root=``
HELD_OUT_SETS = {name: pathlib.Path(__file__).parent / name for name in HELD_OUT}
HOLDOUT = HELD_OUT_SETS["holdout"]
# every set of recorded demos by name: the fixtures the port was tuned on and the held-out sets
DEMO_SETS = {**HELD_OUT_SETS, "fixtures": FIXTURES}
BATCH = 12


def load(task: str, robot: str, kind: str, root: pathlib.Path = FIXTURES) -> dict[str, np.ndarray]:
    with np.load(root / f"{task}_{robot}_{kind}.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def available(task: str, robot: str, kind: str, root: pathlib.Path = FIXTURES) -> bool:
    return (root / f"{task}_{robot}_{kind}.npz").exists()


def per_joint_tracking(q: np.ndarray, ref: np.ndarray, names, floor: float = 0.05):
    """One row per joint: the worst |q - ref| over episodes and steps (rad or m), the joint's motion in that
    episode (max - min of the reference, at least ``floor``) and their ratio, worst over episodes."""
    err = np.nanmax(np.abs(q - ref), axis=1)  # [E, dof]
    motion = np.maximum(np.nanmax(ref, 1) - np.nanmin(ref, 1), floor)
    rel = err / motion
    worst = np.nanargmax(rel, axis=0)
    return {
        str(n): {
            "max_abs": float(np.nanmax(err[:, j])),
            "motion": float(motion[worst[j], j]),
            "max_rel": float(rel[worst[j], j]),
        }
        for j, n in enumerate(names)
    }


def state_dicts(fx, env, e=None, t=None):
    """Fixture arrays -> ManiSkill-style state dict (arrays keep any leading [E, T] axes)."""
    sl = lambda x: x if e is None else (x[e] if t is None else x[e, t])  # noqa: E731
    actors = {c: sl(fx[f"actor__{c}"]) for c in env.cubes}
    if env.has_goal:
        g = GOAL_ACTOR[env.task_name]
        actors[g] = sl(fx[f"actor__{g}"])
    return {"actors": actors, "articulations": {env.robot.name: sl(fx[f"articulation__{env.robot.name}"])}}


def grasp_key(task):
    return "cubeA" if task == "StackCube" else "cube"


def _pad(x, n=BATCH):
    """Pads the leading axis to ``n`` by repeating the last entry (fixed shapes -> one compile)."""
    if x.shape[0] >= n:
        return x[:n]
    return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)], axis=0)


class Runner:
    """One env + its jitted batch functions (shared by the tests and the CLI)."""

    def __init__(self, task: str, robot: str = "panda", fixtures: pathlib.Path = FIXTURES, **options):
        self.task, self.robot, self.fixtures = task, robot, fixtures
        self.env = envs.make(task, robot, **options)
        env = self.env
        self.step = self._cpu_step if jax.default_backend() == "cpu" else jax.jit(jax.vmap(env.step))
        self._step_one = jax.jit(env.step)
        self.reset = jax.jit(jax.vmap(env.reset))

        def from_ms(sd, grasp):
            s = state_from_maniskill(env, sd, grasp={c: grasp for c in env.cubes})
            dense = env._dense_reward(s.pipeline_state, s.info)
            return s, dense

        self.from_ms = jax.jit(jax.vmap(from_ms))

    def tcp_frame(self, q):
        """TCP position and rotation matrix of robot joint angles ``q`` (ManiSkill's order), by MuJoCo.  Only the
        arm joints move the TCP; they come first in both orders."""
        import mujoco

        m, n = self.env.mj_model, self.env.robot.arm_dofs
        d = mujoco.MjData(m)
        d.qpos[:n] = np.asarray(q)[:n]
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[self.env.tcp_site].copy(), d.site_xmat[self.env.tcp_site].reshape(3, 3).copy()

    def _cpu_step(self, s, a):
        """Batched step on XLA:CPU as one single-env call per env. With XLA's default fusion the batched MJX
        step is ~100x slower per env (``envs.tasks.base.CubeTaskEnv.xla_cpu_options`` gives the cause and the
        fix the training programs use); the parity tables were measured with these single-env calls and keep
        them, so the fixtures' numbers stay comparable across runs."""
        s, a = jax.tree.map(np.asarray, s), np.asarray(a)
        outs = [self._step_one(jax.tree.map(lambda x: x[i], s), a[i]) for i in range(a.shape[0])]
        return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *outs)

    # ---------------------------------------------------------------- identical states
    def identical_state_errors(self, kinds=("random", "sweep", "demo")):
        """Obs / dense reward / success from ManiSkill's own states (is_grasped from ManiSkill: no contact forces)."""
        env = self.env
        errs = {"obs": 0.0, "tcp_pose": 0.0, "reward_dense": 0.0, "success_mismatch": 0, "states": 0}
        for kind in kinds:
            fx = load(self.task, self.robot, kind, self.fixtures)
            E, T1 = fx["obs"].shape[:2]
            valid = ~np.isnan(fx["obs"][..., 0])
            flat = lambda x: x.reshape((E * T1,) + x.shape[2:])  # noqa: E731
            sd = jax.tree.map(flat, state_dicts(fx, env))
            grasp = fx.get("eval__is_grasped", fx.get("eval__is_cubeA_grasped", np.zeros((E, T1), bool)))
            grasp = flat(grasp).astype(np.float32)
            ref_obs = flat(fx["obs"])
            ref_rew = flat(np.concatenate([np.full((E, 1), np.nan, np.float32), fx["reward_dense"]], 1))
            ref_succ = flat(fx["eval__success"])
            mask = flat(valid)
            n = mask.shape[0]
            for i in range(0, n, BATCH):
                idx = np.arange(i, min(i + BATCH, n))
                sub = jax.tree.map(lambda x: _pad(np.asarray(x)[idx]), sd)
                s, dense = self.from_ms(sub, _pad(grasp[idx]))
                k = len(idx)
                m = mask[idx]
                obs = np.asarray(s.obs)[:k][m]
                errs["obs"] = max(errs["obs"], float(np.abs(obs - ref_obs[idx][m]).max(initial=0)))
                tcp_sl = self._tcp_slice()
                tcp_err = np.abs(obs[:, tcp_sl] - ref_obs[idx][m][:, tcp_sl]).max(initial=0)
                errs["tcp_pose"] = max(errs["tcp_pose"], float(tcp_err))
                # ManiSkill's own reward can be non-finite (xarm6 StackCube: ungrasp / 0); compare where finite
                rm = m & np.isfinite(ref_rew[idx])
                dense = np.asarray(dense)[:k]
                errs["maniskill_inf_reward"] = errs.get("maniskill_inf_reward", 0) + int(
                    (m & np.isinf(ref_rew[idx])).sum()
                )
                errs["our_reward_nonfinite"] = errs.get("our_reward_nonfinite", 0) + int(
                    (m & ~np.isfinite(dense)).sum()
                )
                rew_err = np.abs(dense[rm] - ref_rew[idx][rm]).max(initial=0)
                errs["reward_dense"] = max(errs["reward_dense"], float(rew_err))
                succ = (np.asarray(s.info["success"])[:k][m] > 0.5).astype(int)
                errs["success_mismatch"] += int((succ != ref_succ[idx][m]).sum())
                errs["states"] += int(m.sum())
        return errs

    def _tcp_slice(self):
        # agent qpos + qvel (2 * dof), then PickCube's is_grasped before tcp_pose
        start = 2 * self.env.robot.nq + (1 if self.task == "PickCube" else 0)
        return slice(start, start + 7)

    # ---------------------------------------------------------------- open-loop replays
    def replay(self, kind: str):
        """Replays a fixture's actions open-loop from its initial ManiSkill states.  Returns per-step
        MJX robot qpos [E, T+1, dof], success [E, T], is_grasped [E, T] (NaN-padded like the fixture).
        Fixtures with more than ``BATCH`` episodes (the held-out demos) run in chunks of ``BATCH``.
        ``self.cube_xyz`` keeps the last replay's cube positions, [E, T+1, n_cubes, 3]."""
        env = self.env
        fx = load(self.task, self.robot, kind, self.fixtures)
        E = fx["obs"].shape[0]
        qs, succ, grasp, cubes = [], [], [], []
        adr = [env.cube_qadr[c] for c in env.cubes]  # each cube's free joint: position first
        cube_xyz = lambda s: np.stack([np.asarray(s.pipeline_state.qpos[:, a : a + 3]) for a in adr], 1)  # noqa: E731
        for lo in range(0, E, BATCH):
            idx = np.arange(lo, min(lo + BATCH, E))
            T = int(fx["T"][idx].max())
            sd0 = jax.tree.map(lambda x: _pad(np.asarray(x)[idx, 0]), state_dicts(fx, env))
            s, _ = self.from_ms(sd0, np.zeros(BATCH, np.float32))
            acts = _pad(np.nan_to_num(fx["actions"][idx]))
            q_c, su_c, g_c, c_c = [np.asarray(s.obs[:, : env.robot.nq])], [], [], [cube_xyz(s)]
            for t in range(T):
                s = self.step(s, jnp.asarray(acts[:, t]))
                q_c.append(np.asarray(s.obs[:, : env.robot.nq]))
                c_c.append(cube_xyz(s))
                su_c.append(np.asarray(s.info["success"]))
                g_c.append(np.asarray(s.info["is_grasped"]))
            pad = int(fx["T"].max()) - T  # chunks end at their own longest episode; pad to the file's
            k = len(idx)
            qs.append(np.pad(np.stack(q_c, 1)[:k], ((0, 0), (0, pad), (0, 0)), constant_values=np.nan))
            succ.append(np.pad(np.stack(su_c, 1)[:k], ((0, 0), (0, pad))))
            grasp.append(np.pad(np.stack(g_c, 1)[:k], ((0, 0), (0, pad))))
            cubes.append(np.pad(np.stack(c_c, 1)[:k], ((0, 0), (0, pad), (0, 0), (0, 0)), constant_values=np.nan))
        self.cube_xyz = np.concatenate(cubes)
        return fx, np.concatenate(qs), np.concatenate(succ), np.concatenate(grasp)

    def joint_tracking(self, kind: str = "sweep"):
        """Open-loop joint trajectories vs ManiSkill: max over episodes/joints/steps of |q_mjx - q_ms|,
        relative to that joint's range of motion in the episode (joints moving < 0.05 rad use 0.05).
        ``max_abs_rad`` / ``max_rel`` cover the arm joints, ``gripper_max_*`` the gripper's, and ``per_joint``
        has one row per joint (ManiSkill order), so that one joint's regression is not hidden by the others."""
        fx, q, _, _ = self.replay(kind)
        ref = fx["qpos"]
        n_arm = self.env.robot.arm_dofs
        err = np.abs(q - ref)[..., :n_arm]
        motion = np.maximum(ref[..., :n_arm].max(1) - ref[..., :n_arm].min(1), 0.05)  # [E, dof]
        rel = np.nanmax(err, axis=1) / motion
        names = [str(n) for n in fx["joint_names"]]
        rows = per_joint_tracking(q, ref, names)
        return {
            "max_abs_rad": float(np.nanmax(err)),
            "max_rel": float(np.nanmax(rel)),
            "gripper_max_abs_m": float(np.nanmax(np.abs(q - ref)[..., n_arm:])),
            "gripper_max_rel": max(rows[n]["max_rel"] for n in names[n_arm:]),
            "per_joint": rows,
        }

    def demo_replay(self):
        """Motion-planned demos (converted to pd_joint_vel) replayed open-loop in MJX."""
        fx, q, succ, grasp = self.replay("demo")
        T = fx["T"]
        E = len(T)
        any_succ = np.array([succ[e, : T[e]].max() > 0.5 for e in range(E)])
        end_succ = np.array([succ[e, T[e] - 1] > 0.5 for e in range(E)])
        gkey = "is_grasped" if "is_grasped" in fx else None
        agree = None
        if gkey is not None:
            ag = [np.mean((grasp[e, : T[e]] > 0.5) == fx[gkey][e, : T[e]]) for e in range(E)]
            agree = float(np.mean(ag))
        out = {
            "demos": E,
            "success_any": float(any_succ.mean()),
            "success_final": float(end_succ.mean()),
            "grasp_flag_agreement": agree,
            "succeeded_any": int(any_succ.sum()),
            "success_final_per_demo": end_succ.tolist(),
        }
        if all(f"track__{c}" in fx for c in self.env.cubes):
            out["cube_track"] = cube_track(fx, self.cube_xyz, self.env.cubes)
        if gkey is not None:
            v_cmd = velocity_targets(self.env.robot, fx["actions"])
            control_dt = self.env.substeps * float(self.env.sys.opt.timestep)
            drift = command_drift(fx, v_cmd, self.env.robot.arm_dofs, control_dt)
            keep = [e for e in range(E) if e not in drift["episodes_drifting"]]
            drift["success_final_where_maniskill_follows"] = float(end_succ[keep].mean()) if keep else None
            out["maniskill_command_drift"] = drift
            if "cube_track" in out:
                # the grasped cube is the task's first (PickCube's cube, StackCube's cubeA)
                out["held_cube_slip"] = held_cube_slip(fx, q, self.cube_xyz, self.tcp_frame, self.env.cubes[0])
        return out


def velocity_targets(robot, actions: np.ndarray) -> np.ndarray:
    """The drives' velocity targets of recorded actions [E, T, action_size] (NaN padding -> 0): [E, T, nq]."""
    to_v = jax.vmap(jax.vmap(lambda a: robot.action_to_targets(a)[1]))
    return np.asarray(to_v(jnp.asarray(np.nan_to_num(actions))))


def held_steady_steps(fx, v_cmd: np.ndarray, e: int, arm_dofs: int, control_dt: float, steady_tol: float = 1e-3):
    """Episode ``e`` of a recording: ManiSkill's realised arm velocities [T, arm_dofs], the commanded ones, and the
    steps where ManiSkill's ``is_grasped`` holds and the command equals the step before's (within ``steady_tol``:
    while the drive accelerates, MJX's and PhysX's drives both lag the command, and that transient is modelled)."""
    n = int(fx["T"][e])
    q = np.asarray(fx["qpos"])[e, : n + 1, :arm_dofs]
    held = np.asarray(fx["is_grasped"])[e, :n] > 0.5 if "is_grasped" in fx else np.zeros(n, bool)
    cmd = v_cmd[e, :n, :arm_dofs]
    steady = np.r_[False, np.abs(np.diff(cmd, axis=0)).max(-1, initial=0) < steady_tol]
    return (q[1:] - q[:-1]) / control_dt, cmd, held & steady


def command_drift(fx, v_cmd: np.ndarray, arm_dofs: int, control_dt: float, tol: float = 0.01, steady_tol: float = 1e-3):
    """How far ManiSkill's *own* arm leaves its velocity command while it holds the cube, from the recording alone.

    ``pd_joint_vel`` drives the arm with a 1000 N m s/rad damper, so in free space PhysX's arm joints move at the
    commanded velocity (to ~1e-3 rad/s).  While the gripper holds a cube, CPU PhysX 5.3.1 departs from it by up
    to ~0.008 rad/s, in proportion to the gripper drive's force limit, i.e. the squeeze (ten times the limit, ten
    times the drift), whatever the cube's mass or inertia (lab/notes/xarm6_gripper.md, *ManiSkill's own arm
    leaves its command* and *The drift follows the squeeze*: PhysX's unconverged 15-iteration solve;
    ``lab/validation/probe_grasp_drift.py`` reproduces it).  No physical load of a 0.064 kg cube explains that.  Per
    episode: the arm's position drift integrated over the *steady* steps (command within ``steady_tol`` rad/s of the
    step before) where ManiSkill's ``is_grasped`` holds (the worst joint, rad), and whether it exceeds ``tol``.

    ``v_cmd``: the arm's velocity targets per step, [E, T, >= arm_dofs] (``velocity_targets``)."""
    rows = []
    for e, n in enumerate(np.asarray(fx["T"])):
        n = int(n)
        if n == 0:
            rows.append({"drift_rad": 0.0, "drifts": False})
            continue
        v_ms, cmd, use = held_steady_steps(fx, v_cmd, e, arm_dofs, control_dt, steady_tol)
        dev = np.where(use[:, None], v_ms - cmd, 0.0)
        drift = float(np.abs(dev.sum(0)).max() * control_dt)
        rows.append({"drift_rad": drift, "drifts": drift > tol})
    return {"tol_rad": tol, "episodes_drifting": [e for e, r in enumerate(rows) if r["drifts"]], "episodes": rows}


def held_cube_slip(fx, robot_q, cube_xyz, tcp_frame, cube: str, index: int = 0, settle: int = 5):
    """How far the held cube moves in the gripper's frame while ManiSkill's ``is_grasped`` holds, in ManiSkill
    and in the replay (PhysX's friction sticks, MuJoCo's soft friction creeps: lab/notes/xarm6_gripper.md, *The drift
    follows the squeeze*).

    Per episode with a grasp: the cube's displacement in the TCP frame from ``settle`` steps after ManiSkill's
    first held step to its last one, ManiSkill's (``qpos`` + ``track__<cube>``) and the replay's (``robot_q``
    [E, T+1, >= nq], ``cube_xyz[..., index, :]`` of [E, T+1, n_cubes, 3]).  ``tcp_frame(q) -> (position, rotation
    matrix)``."""
    name = f"track__{cube}"

    def in_tcp(q, p):
        pos, rot = tcp_frame(q)
        return rot.T @ (p - pos)

    rows = []
    for e, n in enumerate(fx["T"]):
        held = np.flatnonzero(np.asarray(fx["is_grasped"][e, : int(n)]) > 0.5)
        if len(held) == 0 or held[-1] <= held[0] + settle:
            rows.append(None)
            continue
        a, b = held[0] + settle + 1, held[-1] + 1  # states after those steps
        ms = in_tcp(fx["qpos"][e, b], fx[name][e, b, :3]) - in_tcp(fx["qpos"][e, a], fx[name][e, a, :3])
        mj = in_tcp(robot_q[e, b], cube_xyz[e, b, index]) - in_tcp(robot_q[e, a], cube_xyz[e, a, index])
        rows.append(
            {
                "held_steps": int(b - a),
                "maniskill_m": [float(x) for x in ms],
                "replay_m": [float(x) for x in mj],
                "maniskill_norm_m": float(np.linalg.norm(ms)),
                "replay_norm_m": float(np.linalg.norm(mj)),
            }
        )
    done = [r for r in rows if r is not None]
    if not done:
        return {"episodes": rows}
    return {
        "episodes": rows,
        "maniskill_worst_m": max(r["maniskill_norm_m"] for r in done),
        "replay_median_m": float(np.median([r["replay_norm_m"] for r in done])),
        "replay_worst_m": max(r["replay_norm_m"] for r in done),
    }


def cube_track(fx, cube_xyz, cubes, tol: float = 0.01):
    """How far the replayed cubes stay on ManiSkill's path (``track__<cube>``, from ``generate_holdout.py tracks``),
    up to the step where ManiSkill's episode first succeeds (what comes after no longer decides the outcome).

    Per episode: the worst |p_mjx - p_ms| over cubes and steps in that window, and the first step at which it
    exceeds ``tol``.  Returns their median and worst over episodes, the fraction of episodes within ``tol``, and
    the per-episode rows (so a failing replay can be traced to the step where the cube left)."""
    ref = np.stack([fx[f"track__{c}"][..., :3] for c in cubes], 2)  # [E, T+1, n_cubes, 3]
    rows = []
    for e, T in enumerate(fx["T"]):
        ms_succ = np.flatnonzero(fx["success"][e, :T])
        end = (int(ms_succ[0]) if len(ms_succ) else int(T) - 1) + 2  # states 0 .. first success step + 1
        err = np.linalg.norm(cube_xyz[e, :end] - ref[e, :end], axis=-1).max(-1)
        left = np.flatnonzero(err > tol)
        rows.append({"max_err_m": float(err.max()), "left_at_step": int(left[0]) if len(left) else None})
    worst = np.array([r["max_err_m"] for r in rows])
    return {
        "tol_m": tol,
        "within_tol": float(np.mean(worst <= tol)),
        "median_max_err_m": float(np.median(worst)),
        "worst_max_err_m": float(worst.max()),
        "episodes": rows,
    }
