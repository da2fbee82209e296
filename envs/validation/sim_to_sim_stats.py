"""The numbers of the sim-to-sim report, from per-episode arrays alone (numpy only: tested without ManiSkill or MJX).

Both simulators start every episode from the same initial state, so the comparison is paired: the difference in
success at the end is the mean over episodes of ``maniskill_i - mjx_i``, and its spread is that of the per-episode
differences (far narrower than two independent proportions' when most episodes agree). Two 90 % intervals are
given: the paired normal one, whose middle is the mean difference (the gate reads that middle), and a paired
bootstrap (episodes resampled with replacement, percentile interval) as a check that does not lean on normality,
which matters when nearly every episode agrees.
"""

from __future__ import annotations

import math

import numpy as np

GATE_POINTS = 10.0  # the gate: |ManiSkill - MJX| success at the end within 10 points at the interval's middle
LEVEL = 0.90
Z90 = 1.6448536269514722  # the standard normal's 95th percentile: a two-sided 90 % interval


def paired_difference(ms, mjx, level: float = LEVEL, n_boot: int = 10000, seed: int = 0) -> dict:
    """``ms - mjx`` of paired 0/1 (or real) per-episode outcomes, in points (x 100), with 90 % intervals."""
    ms, mjx = np.asarray(ms, np.float64), np.asarray(mjx, np.float64)
    if ms.shape != mjx.shape or ms.ndim != 1 or ms.size == 0:
        raise ValueError(f"paired outcomes need two equal non-empty 1-d arrays, got {ms.shape} and {mjx.shape}")
    if level != LEVEL:
        raise ValueError("only the 90 % interval is implemented (its z is a constant)")
    d = 100.0 * (ms - mjx)
    n = d.size
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    rng = np.random.default_rng(seed)  # a fixed seed: the report is reproducible
    boot = d[rng.integers(0, n, size=(n_boot, n))].mean(1)
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    return {
        "points": mean,
        "se_points": se,
        "normal_90": [mean - Z90 * se, mean + Z90 * se],
        "bootstrap_90": [float(lo), float(hi)],
        "bootstrap_resamples": n_boot,
        "episodes_disagreeing": int(np.count_nonzero(d)),
        "episodes": n,
    }


def gate(diff: dict, points: float = GATE_POINTS) -> dict:
    """The verdict: the normal interval's middle (the mean paired difference) within ``points``."""
    middle = 0.5 * (diff["normal_90"][0] + diff["normal_90"][1])
    return {
        "rule": f"|success at the end, ManiSkill - MJX| <= {points:g} points at the 90 % interval's middle",
        "middle_points": middle,
        "passes": bool(abs(middle) <= points),
    }


def summary(success, reward, final_dist) -> dict:
    """One simulator's row: success [E, T] per step, reward [E, T], final cube-to-goal distance [E]."""
    success = np.asarray(success, bool)
    return {
        "success_at_end": float(success[:, -1].mean()),
        "success_once": float(success.any(1).mean()),
        "mean_return": float(np.asarray(reward, np.float64).sum(1).mean()),
        "mean_final_cube_to_goal_m": float(np.mean(final_dist)),
    }


# The distance each task's success is judged on, from a ManiSkill-style state dict's actor poses ([..., 13]):
# PushCube the cube's xy to the goal disc's centre; PickCube the cube to the goal point; StackCube cubeA to
# its place on cubeB (ManiSkill 3.0.1's evaluate()).
STACK_OFFSET = np.array([0.0, 0.0, 0.04], np.float32)  # two cube half sizes (0.02 m)


def cube_to_goal(task: str, actors: dict) -> np.ndarray:
    p = lambda name: np.asarray(actors[name])[..., :3]  # noqa: E731
    if task == "PushCube":
        return np.linalg.norm(p("cube")[..., :2] - p("goal_region")[..., :2], axis=-1)
    if task == "PickCube":
        return np.linalg.norm(p("cube") - p("goal_site"), axis=-1)
    if task == "StackCube":
        return np.linalg.norm(p("cubeA") - (p("cubeB") + STACK_OFFSET), axis=-1)
    raise ValueError(f"no cube-to-goal distance for task {task!r}")
