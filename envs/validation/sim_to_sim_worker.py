"""ManiSkill side of ``python -m envs.validation.sim_to_sim``: an exported actor's deterministic policy, closed loop
in real ManiSkill 3.0.1 on the CPU.

Runs under the ManiSkill interpreter (``.venv-ms``; ``generate_reference.py`` says how to make it) and imports no
jax and no project package: the policy is ``actor_numpy`` (plain numpy, loaded from this folder by path).
For each reset seed it makes a fresh env (``pd_joint_vel``, ``obs_mode="state"``, normalized dense reward, the
training episode length), so an episode depends on its seed alone, and steps the policy for ``--steps`` steps
whatever ``terminated`` says (the project trains with ignore_terminations: success may come and go).

Raw ``.npz`` (episodes on the first axis): ``seed [E]``, ``obs [E, T+1, D]``, ``actions [E, T, A]``,
``reward``/``success [E, T]``, ``state0__{actors,articulations}__<name>`` and ``stateT__...`` (the state dict
after reset and after the last step), ``meta`` (JSON: versions, env kwargs, wall time). Progress goes to stderr.
Exit status: 0 done, 3 ManiSkill missing, 2 bad arguments (argparse), 4 bad actor file.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

TASK_IDS = {"PickCube": "PickCube-v1", "PushCube": "PushCube-v1", "StackCube": "StackCube-v1"}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", required=True, choices=list(TASK_IDS))
    ap.add_argument("--robot", required=True, choices=["panda", "xarm6"])
    ap.add_argument("--actor", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--out", required=True, help="raw .npz")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, here)  # maniskill_record and actor_numpy, by path: the project is not installed here
    try:
        import gc

        import maniskill_record as R  # sets MS_ASSET_DIR (../shared) if unset, then imports ManiSkill
        import numpy as np
        import torch
    except ImportError as e:
        print(f"sim_to_sim_worker: {sys.executable} cannot import ManiSkill ({e})", file=sys.stderr)
        return 3
    import logging

    import actor_numpy
    from mani_skill.utils.logging_utils import logger

    try:
        policy = actor_numpy.load(args.actor)
    except (OSError, ValueError, KeyError) as e:
        print(f"sim_to_sim_worker: cannot load the actor {args.actor}: {e}", file=sys.stderr)
        return 4
    logger.setLevel(logging.ERROR)  # not one "no CUDA, rendering on cpu" warning per env
    torch.set_num_threads(1)  # tiny tensors: threads only add overhead
    task = TASK_IDS[args.task]
    gc.collect()
    gc.freeze()  # ManiSkill's reset runs gc.collect(): keep what lives all run out of the collector's sight
    eps, t0 = [], time.time()
    for i, seed in enumerate(args.seeds):
        env = R.make_env(task, args.robot, max_episode_steps=args.steps)
        u = env.unwrapped
        obs, _ = env.reset(seed=seed)
        ep = {"obs": [R.np1(obs)], "actions": [], "reward": [], "success": [], "state0": u.get_state_dict()}
        for _ in range(args.steps):
            a = policy(ep["obs"][-1])
            obs, reward, _, _, info = env.step(torch.as_tensor(a[None]))
            ep["obs"].append(R.np1(obs))
            ep["actions"].append(a)
            ep["reward"].append(float(R.np1(reward)))
            ep["success"].append(bool(R.np1(info["success"])))
        ep["stateT"] = u.get_state_dict()
        env.close()
        eps.append(ep)
        if (i + 1) % 10 == 0 or i + 1 == len(args.seeds):
            done = np.array([e["success"][-1] for e in eps])
            print(
                f"  ManiSkill: {i + 1}/{len(args.seeds)} episodes, success at the end {done.mean():.2f} "
                f"({time.time() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    out = {"seed": np.array(args.seeds, np.int64)}
    for k, dt in (("obs", np.float32), ("actions", np.float32), ("reward", np.float32), ("success", bool)):
        out[k] = np.array([e[k] for e in eps], dt)
    for which in ("state0", "stateT"):
        for group in ("actors", "articulations"):
            for name in eps[0][which][group]:
                out[f"{which}__{group}__{name}"] = np.stack([R.np1(e[which][group][name]) for e in eps]).astype(
                    np.float32
                )
    meta = {
        "env_id": task,
        "robot_uids": R.ROBOTS[args.robot],
        "steps": args.steps,
        "wall_s": time.time() - t0,
        "env_kwargs": {
            "obs_mode": "state",
            "control_mode": "pd_joint_vel",
            "sim_backend": "cpu",
            "reward_mode": "normalized_dense",
            "max_episode_steps": args.steps,
        },
        "versions": {
            "mani_skill": R.mani_skill.__version__,
            "sapien": R.sapien.__version__,
            "numpy": np.__version__,
            "torch": torch.__version__,
            "python": sys.version.split()[0],
        },
    }
    out["meta"] = np.array(json.dumps(meta))
    tmp = args.out + ".tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
