"""Worker of ``rdrl demos --motion-planning``: motion-planned demonstrations from real ManiSkill 3.0.1.

Runs under the ManiSkill interpreter (``.venv-ms``, numpy < 2 for mplib; see ``generate_reference.py``), imports
no jax and no project package: ``rdrl demos`` (main venv) starts it as a subprocess, reads the raw ``.npz`` it
writes and turns it into the project's ``.h5`` + ``.json`` with ``rdrl_jax.data`` (one format writer).

For reset seeds ``seed, seed + 1, ...`` (one fresh env per seed, so an episode depends on its seed alone) it
runs ManiSkill's planner solution in ``pd_joint_pos`` and converts it to ``pd_joint_vel`` with ManiSkill's
converter (``generate_reference.plan_and_convert``), recording obs (``obs_mode="state"``), normalized dense
rewards, flags and the state dict at every step. An episode is kept when it succeeds within ``--max-steps``
steps, and is cut after its last successful step among them (all of it when it fits and ends successful). Stops
after ``--episodes`` kept or ``--max-tries`` seeds.
Progress goes to stderr, one line per seed. Exit status: 0 done (even with fewer kept: the caller decides),
3 ManiSkill missing, 2 bad arguments.

Raw file (all episodes concatenated along the first axis): ``T [E]``, ``seed [E]``, ``planner_T [E]``,
``obs [sum(T+1), D]``, ``actions [sum T, A]``, ``rewards``/``terminated``/``truncated``/``success [sum T]``,
``state__actors__<name>``/``state__articulations__<name> [sum(T+1), ...]``, ``tried_seed``/``tried_status``/
``tried_planner_T [N]`` (every seed tried, with ``ok | too_long | planner_failed | conversion_failed``) and
``meta`` (a JSON string: versions, env kwargs, planner limits, timing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

TASK_IDS = {"PickCube": "PickCube-v1", "PushCube": "PushCube-v1", "StackCube": "StackCube-v1"}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True, choices=list(TASK_IDS))
    ap.add_argument("--robot", required=True, choices=["panda", "xarm6"])
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-tries", type=int, required=True)
    ap.add_argument("--max-steps", type=int, default=0, help="0: no limit")
    ap.add_argument("--planner-vel", type=float, default=None)
    ap.add_argument("--planner-acc", type=float, default=None)
    ap.add_argument("--out", required=True, help="raw .npz")
    return ap.parse_args(argv)


def concat(kept, key):
    import numpy as np

    return np.concatenate([ep[key] for ep in kept], axis=0)


def main(argv=None) -> int:
    args = parse(argv)
    here = os.path.dirname(os.path.abspath(__file__))  # generate_reference sets MS_ASSET_DIR (../shared) if unset
    try:
        import gc

        import numpy as np
        import torch

        sys.path.insert(0, here)
        import generate_reference as G
        import mani_skill
        import mplib
        import sapien
    except ImportError as e:
        print(f"plan_demos: {sys.executable} cannot import ManiSkill and its planner ({e})", file=sys.stderr)
        return 3
    import logging

    from mani_skill.utils.logging_utils import logger

    logger.setLevel(logging.ERROR)  # not one "no CUDA, rendering on cpu" warning per env made (3 per seed)
    torch.set_num_threads(1)  # tiny tensors: threads only add overhead (and the machine is shared)
    task = TASK_IDS[args.task]
    env = G.make_env(task, args.robot)  # dims and names; also warms up SAPIEN
    u = env.unwrapped
    obs_dim, act_dim = int(env.observation_space.shape[-1]), int(u.action_space.shape[-1])
    env.close()
    # ManiSkill's reset runs gc.collect(); with torch + SAPIEN loaded a full collection takes ~0.4 s. Everything
    # alive now lives for the whole run, so move it out of the collector's sight.
    gc.collect()
    gc.freeze()
    limit = args.max_steps or None
    kept, tried = [], []
    t0 = time.time()
    seed = args.seed
    while len(kept) < args.episodes and len(tried) < args.max_tries:
        t1 = time.time()
        status, ep, _, n_plan = G.plan_and_convert(
            task, args.robot, seed, minimal=True, vel=args.planner_vel, acc=args.planner_acc, within=limit or math.inf
        )
        tried.append((seed, status, n_plan))
        if status == "ok":
            ep["seed"], ep["planner_T"] = seed, n_plan
            kept.append(ep)
        steps = "" if ep is None else f", {len(ep['actions'])} pd_joint_vel steps"
        print(
            f"[kept {len(kept)}/{args.episodes}, tried {len(tried)}] seed {seed}: {status}{steps} "
            f"({time.time() - t1:.1f} s; {len(kept) / max(time.time() - t0, 1e-9) * 60:.1f} kept/min)",
            file=sys.stderr,
            flush=True,
        )
        seed += 1
    wall = time.time() - t0
    meta = {
        "env_id": task,
        "robot": args.robot,
        "robot_uids": G.ROBOTS[args.robot],
        "env_kwargs": {
            "obs_mode": "state",
            "control_mode": "pd_joint_vel",
            "sim_backend": "cpu",
            "robot_uids": G.ROBOTS[args.robot],
            "reward_mode": "normalized_dense",
            "render_mode": None,
        },
        "max_episode_steps": 1000,
        "obs_dim": obs_dim,
        "action_dim": act_dim,
        "planner": f"mani_skill.examples.motionplanning.{'panda' if args.robot == 'panda' else 'xarm6'}.solutions"
        f".solve{args.task}",
        "planner_joint_vel_limit": 0.9 if args.planner_vel is None else args.planner_vel,
        "planner_joint_acc_limit": 0.9 if args.planner_acc is None else args.planner_acc,
        "max_steps": limit,
        "first_seed": args.seed,
        "kept": len(kept),
        "tried": len(tried),
        "wall_s": wall,
        "versions": {
            "mani_skill": mani_skill.__version__,
            "sapien": sapien.__version__,
            "mplib": mplib.__version__,
            "numpy": np.__version__,
            "torch": torch.__version__,
            "python": sys.version.split()[0],
        },
    }
    out = {
        "meta": np.array(json.dumps(meta)),
        "tried_seed": np.array([t[0] for t in tried], np.int64),
        "tried_status": np.array([t[1] for t in tried]),
        "tried_planner_T": np.array([t[2] for t in tried], np.int32),
    }
    if kept:
        out["T"] = np.array([len(ep["actions"]) for ep in kept], np.int32)
        out["seed"] = np.array([ep["seed"] for ep in kept], np.int64)
        out["planner_T"] = np.array([ep["planner_T"] for ep in kept], np.int32)
        out["obs"] = concat(kept, "obs")
        out["actions"] = concat(kept, "actions")
        out["rewards"] = concat(kept, "reward_normalized")
        for k in ("terminated", "truncated", "success"):
            out[k] = concat(kept, k).astype(bool)
        for k in kept[0]:
            for prefix, group in (("actor__", "actors"), ("articulation__", "articulations")):
                if k.startswith(prefix):
                    out[f"state__{group}__{k[len(prefix) :]}"] = concat(kept, k)
    tmp = args.out + ".tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, args.out)
    print(f"plan_demos: kept {len(kept)} of {len(tried)} seeds in {wall / 60:.1f} min", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
