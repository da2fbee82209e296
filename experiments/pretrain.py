"""``rdrl pretrain``: offline BC / CQL / Cal-QL / MCQ pretraining on a ManiSkill trajectory file, seeds vmapped.

  rdrl pretrain --method cql_h --task PickCube --robot panda --dataset demos/trajectory.h5 --seeds 4 \
      --steps 50000 --out runs/pretrain/PickCube/panda/cql_h

Writes into ``--out`` (which must not exist or be empty): ``selected/`` (orbax; per-seed agent states with the
best evaluation return for bc, bc_gauss, cql_h, cql_rho and calql, the final ones for mcq), ``final/`` and
``meta.json`` (method, task, dataset counts, config, evaluation curves). Everything is checked before the
first file is written; bad input prints one line (with the valid choices where there are some) and exits 2.
The output is written to a temporary sibling directory and renamed into place when complete.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

from experiments.errors import fail
from rdrl_jax import defaults

METHODS = ("bc", "bc_gauss", "cql_h", "cql_rho", "calql", "mcq")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own error prints the usage too)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="rdrl pretrain", description=__doc__.split("\n\n")[0])
    p.add_argument("--method", required=True, choices=METHODS, help="offline method")
    p.add_argument("--task", required=True, help="PickCube | PushCube | StackCube | PointReach")
    p.add_argument("--robot", default="panda", help="panda | xarm6, ignored by PointReach (default %(default)s)")
    p.add_argument("--dataset", required=True, help="ManiSkill trajectory .h5 (its .json sidecar next to it)")
    p.add_argument(
        "--filter",
        default=None,
        help="keep episodes by return: all | topX, e.g. top15 (default: the method's reference dataset: "
        "top15 for bc, top10 for bc_gauss, all for cql_h, cql_rho, calql, mcq)",
    )
    p.add_argument(
        "--max-transitions",
        type=int,
        default=defaults.OFFLINE_CAPACITY,
        help="read at most this many transitions, the file's newest episodes after the filter "
        "(default %(default)s: the reference's offline_buffer_size)",
    )
    p.add_argument("--seeds", type=int, default=1, help="number of seeds, vmapped in one program (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="base PRNG seed (default %(default)s)")
    p.add_argument(
        "--steps",
        type=int,
        default=defaults.PRETRAIN_STEPS,
        help="gradient steps, rounded up to whole eval chunks (default %(default)s)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=defaults.PRETRAIN_EVAL_EVERY,
        help="gradient steps between evaluations (default %(default)s)",
    )
    p.add_argument(
        "--eval-envs", type=int, default=defaults.EVAL_ENVS, help="evaluation envs per seed (default %(default)s)"
    )
    p.add_argument(
        "--batch-size", type=int, default=None, help=f"slices per gradient step (default {defaults.BATCH_SIZE})"
    )
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=None,
        help=f"hidden widths (default {' '.join(map(str, defaults.HIDDEN))})",
    )
    p.add_argument(
        "--num-critics", type=int, default=None, help=f"critic ensemble size (default {defaults.NUM_CRITICS})"
    )
    p.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    return p


def _check_args(args) -> str | None:
    for name in ("seeds", "steps", "eval_every", "eval_envs", "batch_size", "num_critics", "max_transitions"):
        v = getattr(args, name)
        if v is not None and v < 1:
            return f"--{name.replace('_', '-')} must be a positive integer, got {v}"
    if args.hidden is not None and any(h < 1 for h in args.hidden):
        return f"--hidden widths must be positive, got {args.hidden}"
    if os.path.exists(args.out) and (not os.path.isdir(args.out) or os.listdir(args.out)):
        return f"--out {args.out} already exists and is not an empty directory"
    return None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    problem = _check_args(args)
    if problem:
        return fail(problem)
    from rdrl_jax import data

    try:
        fraction = data.parse_filter(args.filter)
    except ValueError as e:
        return fail(str(e))
    del fraction
    import envs

    try:
        env = envs.make(args.task, args.robot)
    except ValueError as e:
        return fail(str(e))

    import jax

    from rdrl_jax import pretrain as P
    from rdrl_jax.agents.offline import offline_config

    overrides = {
        k: v
        for k, v in (
            ("batch_size", args.batch_size),
            ("num_critics", args.num_critics),
            ("hidden", tuple(args.hidden) if args.hidden else None),
        )
        if v is not None
    }
    config = offline_config(args.method, **overrides)
    try:
        traj = data.read_h5(args.dataset, obs_size=env.observation_size, action_size=env.action_size)
        # The method's reference dataset by default, as ``variants.demo_sets``: all of a motion-planned file.
        by_return = data.return_measures_quality(traj)
        args.filter = args.filter or (data.METHOD_FILTERS[args.method] if by_return else "all")
        used, selection = data.select_dataset(traj, args.filter, args.max_transitions)
        buffer = data.to_buffer(used, config.gamma)
    except (data.DatasetError, ValueError) as e:
        return fail(str(e).splitlines()[0])
    counts = {**data.counts(used), **selection}
    print(
        f"dataset {args.dataset}: {counts['episodes']} episodes ({counts['file_episodes']} in the file, "
        f"filter {counts['filter']}), {counts['transitions']} transitions, return "
        f"{counts['return_min']:.2f}..{counts['return_max']:.2f}",
        flush=True,
    )

    start = time.time()

    def progress(step, total, returns):
        print(
            f"[{args.method}] step {step:>7}/{total}  eval return per seed "
            f"{' '.join(f'{r:.2f}' for r in returns)}  ({time.time() - start:.0f}s)",
            flush=True,
        )

    keys = jax.random.split(jax.random.key(args.seed), args.seeds)
    result = P.pretrain(
        args.method,
        env,
        buffer,
        keys,
        args.steps,
        config=config,
        eval_every=args.eval_every,
        eval_envs=args.eval_envs,
        progress=progress,
    )
    meta = {
        "task": args.task,
        "robot": args.robot,
        "dataset": os.path.abspath(args.dataset),
        "filter": args.filter,
        "dataset_counts": counts,
        "seeds": args.seeds,
        "seed": args.seed,
        "steps": args.steps,
        "obs_size": env.observation_size,
        "action_size": env.action_size,
        "config": P.config_dict(config),
        "seconds": time.time() - start,
    }
    out = os.path.abspath(args.out)
    parent = os.path.dirname(out)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=os.path.basename(out) + ".tmp-", dir=parent)
    try:
        P.save_pretrained(tmp, result, meta)
        if os.path.isdir(out):
            os.rmdir(out)  # empty, checked above
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    sel = " ".join(f"{r:.2f}@{s}" for r, s in zip(result.selected_return.tolist(), result.selected_step.tolist()))
    print(f"wrote {out}: selected ({'final' if args.method in P.SELECT_FINAL else 'best eval'}) return@step {sel}")
    return 0


if __name__ == "__main__":
    from experiments.errors import pipe_safe

    sys.exit(pipe_safe(main))
