"""``rdrl expert``: a SAC expert on one task; its replay buffer becomes the raw material of ``rdrl demos``.

  rdrl expert --task PickCube --robot panda --steps 1000000 --out runs/expert/PickCube-panda

Everything ``rdrl train --algo sac`` writes (checkpoints, TensorBoard, curves.csv, summary.json; restartable
with ``--resume``), plus ``buffer.h5`` (+ ``buffer.json``): every episode in the replay buffer of the best seed
(highest final success, diverged seeds excluded), oldest first, in ManiSkill's trajectory format.
"""

from __future__ import annotations

import argparse
import pathlib


def build_parser(sub=None) -> argparse.ArgumentParser:
    from experiments.train import add_train_args

    desc = "SAC expert on one task (restartable); saves its replay buffer as a ManiSkill .h5 for rdrl demos."
    p = sub.add_parser("expert", help=desc, description=desc) if sub else argparse.ArgumentParser("rdrl expert")
    add_train_args(p, variant=False)
    p.set_defaults(func=run, out="runs/expert", seeds=1)
    return p


def save_buffer(out: pathlib.Path, state, summary: dict, task: str, robot: str) -> None:
    """Writes the best seed's replay buffer as ``out/buffer.h5`` (ManiSkill format, via rdrl_jax.data)."""
    import jax
    import numpy as np

    from rdrl_jax import data, sharding

    succ = np.asarray(summary["final_success"], np.float64)
    div = np.asarray([f"seed_{i}" in summary["diverged_seeds"] for i in range(len(succ))])
    succ = np.where(div, -np.inf, succ)
    best = int(np.argmax(succ))
    buffer = sharding.to_host(jax.tree.map(lambda x: x[best], state.seeds.buffer))
    env_info = {
        "env_id": f"{task}-v1",
        "max_episode_steps": int(buffer.action.shape[1]),
        "env_kwargs": {
            "obs_mode": "state",
            "control_mode": "pd_joint_vel",
            "robot_uids": robot,
            "reward_mode": "normalized_dense",
        },
        "source": {"command": "rdrl expert", "seed": best},
    }
    if int(buffer.count) == 0:
        print(f"warning: seed {best}'s replay buffer holds no finished episode; no buffer.h5 written")
        summary["buffer"] = None
        return
    traj = data.from_buffer(buffer, env_info=env_info)
    data.write_h5(out / "buffer.h5", traj)
    summary["buffer"] = {"path": str(out / "buffer.h5"), "seed": best, **data.counts(traj)}
    print(
        f"wrote {traj.num_episodes} episodes ({traj.num_transitions} transitions) of seed {best} to {out / 'buffer.h5'}"
    )


def run(args) -> int:
    from experiments.execute import RunOptions, execute
    from experiments.train import algo_job, check_args, run_config

    check_args(args)
    config, options = run_config(args), RunOptions.from_args(args)
    job = algo_job(config, pathlib.Path(options.out))
    job.after = lambda state, summary: save_buffer(job.out, state, summary, config.task, config.robot)
    execute(job, options)
    return 0
