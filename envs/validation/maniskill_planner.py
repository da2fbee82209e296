"""ManiSkill's motion-planning solutions as demos: a ``pd_joint_pos`` plan converted to ``pd_joint_vel`` with
ManiSkill's own converter, every converted step recorded (``plan_and_convert``; ``gen_demos`` writes the
``{task}_{robot}_demo.npz`` fixtures). Runs under the ManiSkill venv, as ``generate_reference.py``.
"""

from __future__ import annotations

import contextlib
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from maniskill_record import TASK_SHORT, Recorder, common_meta, make_env, np1, save, stack_episodes


class ActionLog(gym.Wrapper):
    """Logs every action the planner sends (pd_joint_pos) so it can be converted afterwards."""

    def __init__(self, env):
        super().__init__(env)
        self.actions, self.success = [], []

    def reset(self, **kw):
        self.actions, self.success = [], []
        return self.env.reset(**kw)

    def step(self, action):
        self.actions.append(np.asarray(np1(action), np.float32))
        out = self.env.step(action)
        self.success.append(bool(np1(out[-1]["success"])))
        return out


class StepRecorder(gym.Wrapper):
    """Records every pd_joint_vel step ManiSkill's converter takes."""

    def __init__(self, env, task, minimal=False):
        super().__init__(env)
        self.rec = Recorder(task, minimal)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.rec.begin(self.env.unwrapped, obs)
        return obs, info

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(action)
        self.rec.step(self.env.unwrapped, obs, np.asarray(np1(action), np.float32), rew, term, trunc, info)
        return obs, rew, term, trunc, info


def planner_solutions(robot):
    if robot == "panda":
        from mani_skill.examples.motionplanning.panda import solutions as S
    else:
        from mani_skill.examples.motionplanning.xarm6 import solutions as S
    return {"PickCube-v1": S.solvePickCube, "PushCube-v1": S.solvePushCube, "StackCube-v1": S.solveStackCube}


@contextlib.contextmanager
def planner_limits(vel=None, acc=None):
    """ManiSkill's solutions build their planner with joint velocity / acceleration limits of 0.9 x mplib's
    (1 rad/s, 1 rad/s^2) and expose no argument for them; inside this block they use ``vel`` / ``acc`` instead
    (fractions of mplib's limits, so rad/s and rad/s^2). ``None`` keeps ManiSkill's 0.9."""
    from mani_skill.examples.motionplanning.base_motionplanner.motionplanner import BaseMotionPlanningSolver as B

    original = B.setup_planner

    def setup_planner(self):
        self.joint_vel_limits = self.joint_vel_limits if vel is None else vel
        self.joint_acc_limits = self.joint_acc_limits if acc is None else acc
        return original(self)

    B.setup_planner = setup_planner
    try:
        yield
    finally:
        B.setup_planner = original


def plan_and_convert(
    task, robot, seed, plan_env=None, max_episode_steps=1000, minimal=False, vel=None, acc=None, within=None
):
    """One reset seed: ManiSkill's planner solution in a ``pd_joint_pos`` env, converted to ``pd_joint_vel`` with
    ManiSkill's converter in fresh envs reset with the same seed, every ``pd_joint_vel`` step recorded.

    ``plan_env`` (an ``ActionLog``-wrapped ``pd_joint_pos`` env) may be reused across seeds; ``None`` makes a fresh
    one (then the episode depends on ``seed`` alone, see the fixtures README on reused envs). ``minimal`` records
    only what a demonstration file holds (``record_state``); ``vel`` / ``acc`` go to ``planner_limits``.
    Returns ``(status, ep, init_state, planner_T)``, status one of ``"ok"``, ``"planner_failed"`` (the planner
    gave up, raised, or did not reach success) and ``"conversion_failed"`` (no success after conversion);
    ``ep`` is ``Recorder.episode()`` (None unless the planner succeeded).

    ``within`` (a step count, or ``math.inf``): the episode must succeed within its first ``within`` steps and is
    cut after its last successful step among them (so all of it is kept when it fits and ends successful).
    Status ``"too_long"`` when success comes only later; a plan whose first success comes later than ``within``
    ``pd_joint_pos`` steps is then not even converted (ep None; the converter keeps or adds steps, never drops).
    """
    from mani_skill.trajectory.utils.actions.conversion import from_pd_joint_pos

    solve = planner_solutions(robot)[task]
    own = plan_env is None
    if own:
        plan_env = ActionLog(make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=max_episode_steps))
    try:
        try:
            with planner_limits(vel, acc):
                res = solve(plan_env, seed=seed, debug=False, vis=False)
        except Exception as e:  # planner failure
            print(f"  seed {seed}: planner error {e}", file=sys.stderr)
            res = -1
        reached = (any(plan_env.success) if within else bool(np1(res[-1]["success"]))) if res != -1 else False
        if not reached:
            return "planner_failed", None, None, len(plan_env.actions)
        if within and plan_env.success.index(True) + 1 > within:
            return "too_long", None, None, len(plan_env.actions)
        acts = np.stack(plan_env.actions)
    finally:
        if own:
            plan_env.close()
    # convert exactly as mani_skill.trajectory.replay_trajectory -c pd_joint_vel does (from_pd_joint_pos),
    # recording every pd_joint_vel step
    ori = make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=max_episode_steps)
    tgt = StepRecorder(
        make_env(task, robot, control_mode="pd_joint_vel", max_episode_steps=max_episode_steps), task, minimal
    )
    ori.reset(seed=seed)
    tgt.reset(seed=seed)
    s_ori = ori.unwrapped.get_state()
    s_tgt = tgt.unwrapped.get_state()
    assert torch.allclose(s_ori, s_tgt), "reset states differ between control modes"
    init = np1(s_tgt).astype(np.float32)
    from_pd_joint_pos("pd_joint_vel", list(acts), ori, tgt)
    ep = tgt.rec.episode()
    ori.close()
    tgt.close()
    if within:
        ok = np.nonzero(ep["success"][: int(min(within, len(ep["success"])))])[0]
        if not len(ok):
            return ("too_long" if ep["success"].any() else "conversion_failed"), ep, init, len(acts)
        t = int(ok[-1]) + 1  # steps up to and including the last success within the limit
        ep = {k: v[: t + 1] if len(v) == len(ep["obs"]) else v[:t] for k, v in ep.items()}
        return "ok", ep, init, len(acts)
    return ("ok" if bool(ep["success"][-1]) else "conversion_failed"), ep, init, len(acts)


def gen_demos(task, robot, n_success=10, max_tries=40, time_budget=900, max_steps=400):
    plan_env = ActionLog(make_env(task, robot, control_mode="pd_joint_pos", max_episode_steps=1000))
    eps, seeds, plan_T, init_states = [], [], [], []
    tried = plan_ok = n_too_long = 0
    t0 = time.time()
    seed = 0
    while len(eps) < n_success and tried < max_tries and time.time() - t0 < time_budget:
        tried += 1
        seed += 1
        status, ep, init, n_plan = plan_and_convert(task, robot, seed, plan_env)
        if status == "planner_failed":
            print(f"  seed {seed}: planner failed")
            continue
        plan_ok += 1
        ok = status == "ok"
        print(
            f"  seed {seed}: planned {n_plan} steps -> pd_joint_vel {len(ep['actions'])} steps, "
            f"success {ok} (any {bool(ep['success'].any())})",
            flush=True,
        )
        if not ok:
            continue
        if len(ep["actions"]) > max_steps:  # rare planner detours (up to 2000 steps) would bloat the padded file
            print(f"  seed {seed}: dropped, longer than {max_steps} steps")
            n_too_long += 1
            continue
        eps.append(ep)
        seeds.append(seed)
        plan_T.append(n_plan)
        init_states.append(init)
    meta = common_meta(make_env(task, robot).unwrapped, task, robot)
    meta.update(
        seed=np.array(seeds, np.int64),
        kind=np.array("demo"),
        planner_T=np.array(plan_T, np.int32),
        initial_state_flat=np.stack(init_states) if init_states else np.zeros((0,)),
        n_tried=np.int32(tried),
        n_planner_success=np.int32(plan_ok),
        n_dropped_too_long=np.int32(n_too_long),
        max_demo_steps=np.int32(max_steps),
        max_episode_steps=np.int32(1000),
    )
    plan_env.close()
    print(
        f"{task} {robot}: {len(eps)} successful converted demos of {tried} seeds ({plan_ok} planner successes, "
        f"{n_too_long} dropped as too long)"
    )
    if eps:
        save(f"{TASK_SHORT[task]}_{robot}_demo.npz", stack_episodes(eps, meta))
    return len(eps), tried, plan_ok
