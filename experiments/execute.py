"""Running a job (``rdrl_jax.jobs.Job``) from the CLI: check the run directory, start or resume, log every
evaluation, stop at ``--time-limit`` with a checkpoint, and write ``run.json``, ``curves.csv`` and
``summary.json``. Shared by ``rdrl train``, ``rdrl sweep``, ``rdrl expert`` and ``rdrl arm``.

What a job computes is its run config's (``rdrl_jax.config.RunConfig``); how it is executed is
:class:`RunOptions`': neither changes the other, so no option is part of a run's fingerprint."""

from __future__ import annotations

import dataclasses
import json
import time

from experiments.errors import CliError, RunStopped
from experiments.run_dir import CKPT_DIR, RUN_FILE, check_run_dir, clear_run, write_lanes
from experiments.run_log import RunLogger, aggregate


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How a run is executed, by the names of its flags (:func:`add_run_args`)."""

    out: str = "runs/train"
    resume: bool = False
    overwrite: bool = False
    checkpoint_every: int = 1  # evaluations between checkpoints; 0: none
    time_limit: float | None = None  # minutes
    devices: int | None = None
    no_tensorboard: bool = False
    wandb: bool = False
    wandb_project: str = "rdrl-jax"
    from_checkpoint: str | None = None
    pretrain_store: str | None = None

    @classmethod
    def from_args(cls, args) -> RunOptions:
        """The options among parsed flags (a command without one of them gets the default)."""
        return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)})


def add_run_args(p) -> None:
    """The flags of :class:`RunOptions` (train, expert, sweep): how a restartable run is executed."""
    o = RunOptions
    p.add_argument("--out", default=o.out, help="output directory (default %(default)s)")
    p.add_argument("--resume", action="store_true", help="continue from the latest good checkpoint in --out")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out (its checkpoints too)")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=o.checkpoint_every,
        help="evaluations between checkpoints (default %(default)s: every evaluation; 0 = no checkpoints)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="MIN",
        help="stop cleanly, after a checkpoint, before an evaluation interval would end past MIN minutes "
        "of wall-clock (exit status 3; continue with --resume); default: no limit",
    )
    p.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="N",
        help="shard the lanes over the first N visible devices (default: all of them; the lanes, seeds "
        "x stacked variants, must divide over them)",
    )
    p.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard event files")
    p.add_argument("--wandb", action="store_true", help="also log to Weights & Biases (must be installed)")
    p.add_argument(
        "--wandb-project", default=o.wandb_project, help="W&B project name with --wandb (default %(default)s)"
    )


def execute(job, options: RunOptions, mesh=None) -> dict:
    """Checks, (re)starts and runs ``job``; writes its files; returns the summary. CliError before any write."""
    import jax

    from rdrl_jax import driver
    from rdrl_jax.jobs import lanes_of, scheduled_steps

    t_start = time.time()  # --time-limit counts from here: restoring and pretraining take wall-clock too
    mesh = mesh or device_mesh(job.lanes, options.devices)
    resume, overwrite = options.resume, options.overwrite
    if resume and overwrite:
        raise CliError("--resume and --overwrite contradict each other; pass one")
    source = options.from_checkpoint
    if source is not None:  # an export brought from another machine: checked against this run, then resumed
        from experiments.run_transfer import import_run

        import_run(source, job.out, fingerprint=job.fingerprint, replace=overwrite, flag="--from-checkpoint")
        resume, overwrite = True, False
    check_run_dir(job.out, job.fingerprint, resume, overwrite)
    resume_state = None
    if resume:
        try:
            resume_state, name = driver.restore(
                job.out / CKPT_DIR, job.trainer, job.abstract(), job.steps, key_impl=jax.random.key_impl(job.seed_keys)
            )
        except driver.CheckpointError as e:
            raise CliError(f"--resume: {e}") from None
        print(
            f"resuming {job.out} from {name} ({resume_state.evals - 1} of "
            f"{resume_state.success.shape[1] - 1} intervals done)",
            flush=True,
        )

    t_prep = time.time()
    initial = None if resume_state is not None else job.make_initial()
    prep_s = time.time() - t_prep
    if overwrite:
        clear_run(job.out)
    job.out.mkdir(parents=True, exist_ok=True)
    if not resume:
        (job.out / RUN_FILE).write_text(json.dumps(job.fingerprint, indent=2, default=str))

    total = scheduled_steps(job.trainer, job.steps)
    start = 0 if resume_state is None else int(resume_state.env_step[resume_state.evals - 1])
    wandb_args = None
    if options.wandb:
        wandb_args = dict(
            project=options.wandb_project,
            name=job.out.name,
            dir=str(job.out),
            config={**job.fingerprint, "out": str(job.out)},
            resume="allow",
        )
    desc = f"{'+'.join(job.variants)} {job.task}-{job.robot} x{job.lanes}"
    t0 = time.time()
    with RunLogger(
        job.out,
        desc,
        total,
        job.lanes,
        tensorboard=not options.no_tensorboard,
        wandb_args=wandb_args,
        start_step=start,
        labels=job.labels,
    ) as logger:
        limit = options.time_limit
        on_eval = logger if limit is None else stop_at_time_limit(logger, t_start, limit * 60.0, total)
        state, curves = driver.run(
            job.trainer,
            job.seed_keys,
            job.steps,
            initial=initial,
            resume=resume_state,
            mesh=mesh,
            checkpoints=job.out / CKPT_DIR if options.checkpoint_every else None,
            checkpoint_every=max(options.checkpoint_every, 1),
            checkpoint_meta={"variants": job.variants},
            on_eval=on_eval,
        )
    wall = time.time() - t0
    rows = write_lanes(job.out / "curves.csv", curves, job)
    rates = logger.rates[1:] or logger.rates  # the first chunk of a process includes the compile
    summary = {
        "variants": job.variants,
        "task": job.task,
        "robot": job.robot,
        "seeds": job.seeds,
        "lanes": job.lanes,
        **({"seed_index": job.seed_index} if job.seed_index is not None else {}),
        "env_steps": int(curves.env_step[-1]),
        "resumed_from_step": start if resume else None,
        "wall_s": round(wall, 2),
        "prepare_s": round(prep_s, 2),
        "env_steps_per_s_all_seeds": round(sum(r[0] for r in rates) / len(rates), 1) if rates else None,
        "updates_per_s_all_seeds": round(sum(r[1] for r in rates) / len(rates), 1) if rates else None,
        "devices": [str(d) for d in mesh.devices.flat],
        "config": job.config,
    }
    if len(job.variants) == 1:
        summary.update(aggregate(curves, job.labels))
    else:
        summary["per_variant"] = {v: aggregate(lanes_of(curves, i, job.seeds)) for i, v in enumerate(job.entries)}
        summary["diverged_seeds"] = [job.labels[i] for i, d in enumerate(curves.diverged) if bool(d)]
    if summary.get("diverged_seeds"):
        print(f"warning: diverged and left out of the aggregates: {', '.join(summary['diverged_seeds'])}")
    if job.after is not None:
        job.after(state, summary)
    (job.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    print_table(curves, job.labels)
    print(f"wrote {rows} rows to {job.out / 'curves.csv'} ({wall:.1f} s)")
    return summary


def device_mesh(lanes: int, devices: int | None = None):
    """The seed mesh over the first ``devices`` visible devices (default: all); CliError when there are fewer or
    when ``lanes`` (seeds x stacked variants) don't divide over them."""
    import jax

    from rdrl_jax import sharding

    visible = jax.devices()
    if devices is not None and not 1 <= devices <= len(visible):
        raise CliError(f"--devices {devices}: {len(visible)} device(s) visible ({visible[0].platform})")
    mesh = sharding.seed_mesh(visible[:devices] if devices else None)
    try:
        sharding.check_divisible(lanes, mesh)
    except sharding.ShardingError as e:
        raise CliError(str(e)) from None
    return mesh


def stop_at_time_limit(on_eval, t0: float, limit_s: float, total: int):
    """``on_eval`` that raises ``RunStopped`` after a checkpointed evaluation when one more interval (timed like
    the last one, compile included the first time, so the guess errs long) would end past ``limit_s``."""

    def call(record):
        on_eval(record)
        if record.env_step >= total or not record.checkpointed:
            return
        elapsed = time.time() - t0
        if elapsed + record.seconds > limit_s:
            raise RunStopped(
                f"stopped at env step {record.env_step:,} of {total:,} after {elapsed / 60:.1f} min "
                f"(--time-limit {limit_s / 60:g}); the checkpoint is saved: run the same command with "
                "--resume to continue",
                record.env_step,
                total,
            )

    return call


def print_table(curves, labels=None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="per-seed results")
    for col in ("seed", "final success", "best success", "final return", "diverged"):
        table.add_column(col, justify="right")
    for s in range(curves.success.shape[0]):
        table.add_row(
            labels[s] if labels else str(s),
            f"{float(curves.success[s, -1]):.2f}",
            f"{float(curves.success[s].max()):.2f}",
            f"{float(curves.ret[s, -1]):.2f}",
            "yes" if bool(curves.diverged[s]) else "no",
        )
    Console().print(table)
