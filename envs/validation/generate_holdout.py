"""A second, held-out xArm6 validation set recorded from real ManiSkill 3.0.1, with seeds that no model
setting was ever tuned on.  Kept apart from ``fixtures/`` (the set the MJX port was developed against): files go
to ``envs/validation/holdout/`` and ``python -m envs.validation --robot xarm6`` reports the two sets side by side.

What it records (CPU PhysX, ``pd_joint_vel``, ``obs_mode="state"``, every episode in a fresh env, as in
``generate_reference.py``; run it under the ManiSkill venv, see that file's docstring):

    gsweep   {task}_xarm6_gsweep.npz  4 episodes x 50 steps per task: the arm joints follow mean-free sinusoids (as the
             ``sweep`` fixtures) while the gripper command sweeps a clipped sinusoid over its whole range [0, 0.81]
             with reversals (periods of 8-20 control steps, so the command outruns the gripper at times)
    gstep    PickCube_xarm6_gstep.npz 3 episodes x 50 steps: arm still, the gripper command jumps between levels in
             [0, 0.81] (open/close steps in free space, no cube between the pads)
    gcube    PickCube_xarm6_gcube.npz 3 episodes x 50 steps: ManiSkill's own planner first brings the open gripper
             around the cube (reach + grasp pose of ``solvePickCube``, in a pd_joint_pos env); that state is loaded
             into a fresh pd_joint_vel env, and with the arm still the gripper closes on the cube, opens, closes
    demo     {task}_xarm6_demo.npz    >= 24 motion-planned episodes per task (``plan_and_convert``, seeds from
             5000), stored compactly: actions, qpos, flags, and the state dict at t = 0 only
    tracks   adds ``track__<cube>`` to the demo files: ManiSkill's cube poses at every step, from a replay of the
             stored actions (``add_tracks``; ``demos`` and ``all`` run it too)

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python envs/validation/generate_holdout.py all
    ... generate_holdout.py all --set holdout2 --seed-offset 10000 --out-dir lab/validation/holdout2   # a later set

``--set NAME`` names the set (its files' ``split``), ``--out-dir`` where it goes (default
``envs/validation/NAME``); ``--seed-offset`` moves every base seed, so that a set recorded after tuning on the
earlier ones shares no seed with them (``tests/test_parity_metrics.py`` checks the package's sets for that).
``python -m envs.validation --robot xarm6 --set-dir DIR`` reports a set beside the package's own. The three sets
recorded after this one (seeds +10,000, +20,000, +30,000) are in ``lab/validation/`` (``lab/validation/sets.py``).

Keys follow ``fixtures/README.md``; the reward intermediates (``inter__*``) and the per-step info copies
(``info__*``) are dropped to keep the files small, and the demo files keep the per-state actor/articulation
arrays only at t = 0 (``[E, 1, 13]``; ``obs`` likewise), which is all an open-loop replay needs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import generate_reference as G  # noqa: E402  (sets MS_ASSET_DIR, imports ManiSkill)
import numpy as np  # noqa: E402
import torch  # noqa: E402

OUT = HERE / "holdout"
SPLIT = "holdout"  # the set's name, in its files
ROBOT = "xarm6"
TASKS = G.TASKS
SEEDS = {"gsweep": 3000, "gstep": 3100, "gcube": 3200, "demo": 5000}
GRIP_HIGH = 0.81


def _prune(ep):
    return {k: v for k, v in ep.items() if not (k.startswith("inter__") or k.startswith("info__"))}


def save(name, d):
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / name
    np.savez_compressed(path, **d)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)


def gsweep_actions(rng, T=50):
    """Arm: mean-free sinusoids of 0.15-0.3 rad/s (the ``sweep`` fixtures' recipe, other RNG); gripper: a sinusoid
    of amplitude 0.55 about mid-range, clipped to [0, 0.81] (full closes and opens, reversals in between)."""
    t = np.arange(T)
    amp = rng.uniform(0.15, 0.3, 6)
    per = rng.uniform(25, 50, 6)
    phase = rng.uniform(0, 2 * np.pi, 6)
    arm = amp * np.sin(2 * np.pi * t[:, None] / per + phase)
    arm -= arm.mean(0)
    gper = rng.uniform(8, 20)
    gphase = rng.uniform(0, 2 * np.pi)
    grip = np.clip(0.5 * GRIP_HIGH + 0.55 * np.sin(2 * np.pi * t / gper + gphase), 0.0, GRIP_HIGH)
    return np.concatenate([arm, grip[:, None]], 1).astype(np.float32)


def gstep_actions(rng, T=50):
    """Arm still; the gripper command jumps to a new level every 2-8 control steps (levels alternate between the
    closed and the open half, and include the two ends)."""
    out, t, closed = [], 0, bool(rng.integers(2))
    while t < T:
        closed = not closed
        if closed:
            level = rng.choice([GRIP_HIGH, rng.uniform(0.45, GRIP_HIGH)])
        else:
            level = rng.choice([0.0, rng.uniform(0, 0.35)])
        n = int(rng.integers(2, 9))
        out += [level] * n
        t += n
    g = np.asarray(out[:T], np.float32)
    return np.concatenate([np.zeros((T, 6), np.float32), g[:, None]], 1)


def gcube_actions(T=50):
    """Arm still; close on the cube, hold, open, close again, half-open, close."""
    plan = [GRIP_HIGH] * 12 + [0.0] * 8 + [GRIP_HIGH] * 10 + [0.3] * 6 + [GRIP_HIGH] * 8 + [0.0] * 6
    g = np.asarray(plan[:T], np.float32)
    return np.concatenate([np.zeros((T, 6), np.float32), g[:, None]], 1)


def _record(task, seed, acts, state_dict=None):
    env = G.make_env(task, ROBOT, max_episode_steps=len(acts))
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    if state_dict is not None:
        u.set_state_dict(state_dict)
        obs = u.get_obs()
    rec = G.Recorder(task)
    rec.begin(u, obs)
    for a in acts:
        obs, rew, term, trunc, info = env.step(torch.as_tensor(a)[None])
        rec.step(u, obs, a, rew, term, trunc, info)
    env.close()
    return _prune(rec.episode())


def _grasp_state(seed):
    """ManiSkill's PickCube solution up to the grasp pose (gripper still open), in a pd_joint_pos env; returns the
    state dict there, or None when the planner fails."""
    import sapien
    from mani_skill.examples.motionplanning.base_motionplanner.utils import compute_grasp_info_by_obb, get_actor_obb
    from mani_skill.examples.motionplanning.xarm6.motionplanner import XArm6RobotiqMotionPlanningSolver

    env = G.make_env("PickCube-v1", ROBOT, control_mode="pd_joint_pos", max_episode_steps=1000)
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        planner = XArm6RobotiqMotionPlanningSolver(
            env,
            debug=False,
            vis=False,
            base_pose=u.agent.robot.pose,
            visualize_target_grasp_pose=False,
            print_env_info=False,
        )
        obb = get_actor_obb(u.cube)
        approaching = np.array([0, 0, -1])
        closing = u.agent.tcp.pose.to_transformation_matrix()[0, :3, 1].cpu().numpy()
        info = compute_grasp_info_by_obb(obb, approaching=approaching, target_closing=closing, depth=0.025)
        grasp = u.agent.build_grasp_pose(approaching, info["closing"], u.cube.pose.sp.p)
        if planner.move_to_pose_with_RRTStar(grasp * sapien.Pose([0, 0, -0.05])) == -1:
            return None
        if planner.move_to_pose_with_screw(grasp) == -1:
            return None
        planner.close()
        sd = u.get_state_dict()
        return {g: {k: v.clone() for k, v in sd[g].items()} for g in sd}
    finally:
        env.close()


def gen_rollouts(task, kind):
    eps, seeds = [], []
    n = {"gsweep": 4, "gstep": 3, "gcube": 3}[kind]
    seed = SEEDS[kind] + 10 * TASKS.index(task)
    while len(eps) < n:
        rng = np.random.default_rng(seed)
        sd = None
        if kind == "gsweep":
            acts = gsweep_actions(rng)
        elif kind == "gstep":
            acts = gstep_actions(rng)
        else:
            acts = gcube_actions()
            sd = _grasp_state(seed)
            if sd is None:
                print(f"  {kind} seed {seed}: planner failed, next seed", flush=True)
                seed += 1
                continue
        e = _record(task, seed, acts, sd)
        cube = e["actor__" + ("cubeA" if task == "StackCube-v1" else "cube")][:, :3]
        print(
            f"  {kind} {task} seed {seed}: min tcp z {e['tcp_pose'][:, 2].min():.3f}, cube moved "
            f"{np.abs(cube - cube[0]).max():.2e}, gripper qpos range {e['qpos'][:, 8].min():.3f}.."
            f"{e['qpos'][:, 8].max():.3f}, grasped steps {int(e.get('is_grasped', np.zeros(1)).sum())}",
            flush=True,
        )
        eps.append(e)
        seeds.append(seed)
        seed += 1
    env = G.make_env(task, ROBOT)
    meta = G.common_meta(env.unwrapped, task, ROBOT)
    env.close()
    meta.update(
        seed=np.array(seeds, np.int64), kind=np.array(kind), max_episode_steps=np.int32(50), split=np.array(SPLIT)
    )
    save(f"{G.TASK_SHORT[task]}_{ROBOT}_{kind}.npz", G.stack_episodes(eps, meta))


def gen_demos(task, n_success=24, max_tries=120, max_steps=400, time_budget=6 * 3600):
    eps, seeds, plan_T, statuses = [], [], [], []
    t0 = time.time()
    seed = SEEDS["demo"] + 1000 * TASKS.index(task)
    while len(eps) < n_success and len(statuses) < max_tries and time.time() - t0 < time_budget:
        t1 = time.time()
        status, ep, _, n_plan = G.plan_and_convert(task, ROBOT, seed)
        if status == "ok" and len(ep["actions"]) > max_steps:
            status = "too_long"
        statuses.append(status)
        if status == "ok":
            ep = _prune(ep)
            per_state = [k for k in ep if ep[k].shape[:1] == (len(ep["actions"]) + 1,)]
            keep = {k: ep[k] for k in ("actions", "success", "is_grasped", "reward_normalized") if k in ep}
            keep["qpos"] = ep["qpos"]
            for k in per_state:
                if k.startswith(("actor__", "articulation__")) or k == "obs":
                    keep[k] = ep[k][:1]
            eps.append(keep)
            seeds.append(seed)
            plan_T.append(n_plan)
        print(
            f"  demo {task} seed {seed}: {status} ({time.time() - t1:.0f} s; kept {len(eps)}/{n_success} of "
            f"{len(statuses)} tried)",
            flush=True,
        )
        seed += 1
    env = G.make_env(task, ROBOT)
    meta = G.common_meta(env.unwrapped, task, ROBOT)
    env.close()
    st = np.array(statuses)
    meta.update(
        seed=np.array(seeds, np.int64),
        kind=np.array("demo"),
        planner_T=np.array(plan_T, np.int32),
        n_tried=np.int32(len(st)),
        n_planner_failed=np.int32((st == "planner_failed").sum()),
        n_conversion_failed=np.int32((st == "conversion_failed").sum()),
        n_too_long=np.int32((st == "too_long").sum()),
        max_demo_steps=np.int32(max_steps),
        max_episode_steps=np.int32(1000),
        split=np.array(SPLIT),
    )
    out = G.stack_episodes(eps, meta, compact=True)
    save(f"{G.TASK_SHORT[task]}_{ROBOT}_demo.npz", out)


def add_tracks(task):
    """Adds ManiSkill's cube poses at every step to a recorded demo file (``track__<cube>``, [E, T+1, 7], NaN after
    an episode's end), so that a replay can say *when* the MJX cube leaves ManiSkill's path, not only whether the
    episode still succeeds.  The actions are replayed from each episode's reset seed in a fresh env (the demo
    files were recorded that way); a replay whose joint positions differ from the stored ones raises instead of
    writing tracks of another trajectory."""
    path = OUT / f"{G.TASK_SHORT[task]}_{ROBOT}_demo.npz"
    with np.load(path, allow_pickle=False) as f:
        d = {k: f[k] for k in f.files}
    names = [str(n) for n in d["actor_names"] if str(n).startswith("cube")]  # the task's cubes, as MJX names them
    E, T1 = d["qpos"].shape[:2]
    tracks = {n: np.full((E, T1, 7), np.nan, np.float32) for n in names}
    for e in range(E):
        env = G.make_env(task, ROBOT, max_episode_steps=int(d["max_episode_steps"]))
        env.reset(seed=int(d["seed"][e]))
        u = env.unwrapped
        for t in range(int(d["T"][e]) + 1):
            if t:
                env.step(torch.as_tensor(d["actions"][e, t - 1])[None])
            err = float(np.abs(G.np1(u.agent.robot.get_qpos()) - d["qpos"][e, t]).max())
            if err > 1e-5:
                raise RuntimeError(
                    f"{path.name} episode {e} step {t}: replayed qpos differs from the stored one by "
                    f"{err:.3g}; not writing tracks"
                )
            for n in names:
                tracks[n][e, t] = G.pose7(u.scene.actors[n].pose)
        env.close()
    d.update({f"track__{n}": v for n, v in tracks.items()})
    save(path.name, d)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["gsweep", "gstep", "gcube", "rollouts", "demos", "tracks", "all"])
    ap.add_argument("--tasks", nargs="+", default=TASKS, choices=TASKS)
    ap.add_argument("--n-demos", type=int, default=24)
    ap.add_argument("--max-tries", type=int, default=120)
    ap.add_argument("--set", default="holdout", metavar="NAME", help="the set's name (default %(default)s)")
    ap.add_argument(
        "--out-dir", type=Path, default=None, metavar="DIR", help="where its files go (default: envs/validation/NAME)"
    )
    ap.add_argument(
        "--seed-offset",
        type=int,
        default=0,
        help="added to every base seed (default 0: the holdout set's seeds 3000-5999)",
    )
    ap.add_argument(
        "--robot",
        default="xarm6",
        choices=["xarm6", "panda"],
        help="xarm6 (default; every kind) or panda (demos and tracks only: the gripper kinds drive the "
        "Robotiq's range)",
    )
    a = ap.parse_args(argv)
    global OUT, ROBOT, SPLIT
    OUT, ROBOT, SPLIT = (a.out_dir or HERE / a.set).resolve(), a.robot, a.set
    if ROBOT != "xarm6" and a.what not in ("demos", "tracks"):
        ap.error(f"--robot {ROBOT} records demos and tracks only")
    for k in SEEDS:
        SEEDS[k] += a.seed_offset
    torch.set_num_threads(1)
    kinds = {
        "gsweep": ["gsweep"],
        "gstep": ["gstep"],
        "gcube": ["gcube"],
        "rollouts": ["gsweep", "gstep", "gcube"],
        "all": ["gsweep", "gstep", "gcube"],
        "demos": [],
        "tracks": [],
    }[a.what]
    for kind in kinds:
        for task in a.tasks if kind == "gsweep" else ["PickCube-v1"]:
            gen_rollouts(task, kind)
    if a.what in ("demos", "all"):
        for task in a.tasks:
            gen_demos(task, n_success=a.n_demos, max_tries=a.max_tries)
    if a.what in ("demos", "tracks", "all"):
        for task in a.tasks:
            add_tracks(task)
    return 0


if __name__ == "__main__":
    sys.exit(main())
