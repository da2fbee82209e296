"""``rdrl sweep``: many variants x settings x seeds, restartable, one program per group of same-shaped variants.

  rdrl sweep --variants none-none-none-none demos-prefill-bc-none demos-prefill-cql-h-none \\
      --settings PickCube-panda PushCube-panda --demos 'demos/{task}-{robot}.h5' --seeds 4 --steps 100000

What is stacked: variants whose online programs are identical (``rdrl_jax.variants.program_key``: they differ
only in the pretraining method, demos-vs-rollout, or traced hyperparameters) are concatenated along the seed
axis and run as ONE vmapped (and device-sharded) program of entries x seeds lanes; their differences are data
(the pretrained parameters, the offline ring, ``state.hparams``). Prefill variants with and without aux-BC
share a program too (aux-BC weight 1 / 0, ``variants.harmonise``). ``--hparams critic_lr=3e-4,1e-3
gamma=0.8,0.9`` adds the product of those values as further entries of every variant, in the same programs:
the results table's ``hparams`` column names each entry's point. Variants whose programs differ in shape or
in static settings (critic count, UTD, mixer) run one group after another.

Layout: ``<out>/<task>-<robot>/<group>/`` is an ``rdrl train`` run directory per group (checkpoints, tb,
curves.csv, summary.json); ``<out>/results.csv`` concatenates every group's table and ``<out>/sweep.json``
lists the groups. ``--resume`` skips finished groups, resumes interrupted ones and starts the rest.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import pathlib

from experiments.errors import CliError
from experiments.run_dir import CKPT_DIR


def build_parser(sub=None) -> argparse.ArgumentParser:
    from experiments.train import add_train_args

    desc = "Variants x settings x seeds; same-program variants stacked on the seed axis; restartable."
    p = sub.add_parser("sweep", help=desc, description=desc) if sub else argparse.ArgumentParser("rdrl sweep")
    add_train_args(p)
    p.add_argument("--variants", nargs="+", required=True, help="variant names (rdrl variants lists them)")
    p.add_argument("--settings", nargs="+", required=True, help="TASK-ROBOT, e.g. PickCube-panda (or PointReach)")
    p.set_defaults(func=run, out="runs/sweep")
    return p


def parse_setting(s: str) -> tuple[str, str]:
    import envs

    task, _, robot = s.partition("-")
    robot = robot or "panda"
    if task not in envs.TASKS + envs.TOY_TASKS:
        raise CliError(f"--settings {s}: unknown task {task!r}; valid: {', '.join(envs.TASKS + envs.TOY_TASKS)}")
    if task not in envs.TOY_TASKS and robot not in envs.ROBOTS:
        raise CliError(f"--settings {s}: unknown robot {robot!r}; valid: {', '.join(envs.ROBOTS)}")
    return task, robot


def groups(config) -> list[list[tuple[str, dict]]]:
    """The config's (variant, hyperparameter point) entries grouped by shared program (first-seen order): the unit
    that runs as one vmapped program."""
    from rdrl_jax import variants

    entries = config.entries()
    configs = [config.variant_config(n, p) for n, p in entries]
    return [[entries[i] for i in g] for g in variants.stack_groups(configs)]


def group_dir(group: list) -> str:
    names = list(dict.fromkeys(n for n, _ in group))
    base = "+".join(names) if len(names) <= 2 else f"{names[0]}+{len(names) - 1}-more"
    return base if len(group) == len(names) else f"{base}-x{len(group) // len(names)}"


def run(args) -> int:
    from experiments.execute import RunOptions
    from experiments.train import check_args, run_config

    check_args(args)
    settings = [parse_setting(s) for s in dict.fromkeys(args.settings)]
    if args.demos is not None and len(settings) > 1 and "{task}" not in args.demos:
        raise CliError(
            "--demos: with several --settings use a pattern with {task} and {robot} (e.g. 'demos/{task}-{robot}.h5')"
        )
    configs = [
        run_config(
            args,
            task=task,
            robot=robot,
            demos=None if args.demos is None else args.demos.format(task=task, robot=robot),
        )
        for task, robot in settings
    ]
    return sweep(configs, RunOptions.from_args(args))


def sweep(configs: list, options) -> int:
    """Runs every setting's config (a ``RunConfig`` per setting, the same variants) as groups of one program each,
    under ``options.out``; what ``rdrl sweep`` and a study's stacked group (``experiments.arm_group``) run."""
    from experiments.execute import device_mesh, execute
    from experiments.run_dir import check_run_dir
    from experiments.train import entry_configs, load_demos, make_env, variants_job

    for config in configs:
        entry_configs(config)  # unknown names fail here, before anything is built
    out = pathlib.Path(options.out)

    # Everything is checked (envs, datasets, devices, run directories) before the first job writes a file.
    plan = []
    for config in configs:
        env = make_env(config.task, config.robot)
        grouped = groups(config)
        (c0,) = entry_configs(config, [(config.variants[0], {})])  # the demos are read for the first variant
        demos = load_demos(config, env, c0.agent.gamma, c0.train.episode_length, max_transitions=c0.offline_capacity)
        cache: dict = {}
        for g in grouped:
            job = variants_job(
                config,
                options,
                out / f"{config.task}-{config.robot}" / group_dir(g),
                env=env,
                demos=demos,
                cache=cache,
                entries=g,
            )
            device_mesh(job.lanes, options.devices)
            done = (job.out / "summary.json").is_file()
            resume = options.resume and (job.out / CKPT_DIR / "index.json").is_file()
            if not options.resume and not options.overwrite and (job.out / "run.json").exists():
                raise CliError(f"{job.out} already holds a run; pass --resume to continue the sweep")
            if resume:
                check_run_dir(job.out, job.fingerprint, True)
            plan.append((job, dataclasses.replace(options, resume=resume), done and options.resume))

    tables = []
    for job, job_options, skip in plan:
        if skip:
            print(f"{job.out}: finished, skipped")
        else:
            execute(job, job_options)
        tables.append(job.out / "curves.csv")
    rows = concat_tables(tables, out / "results.csv")
    c = configs[0]
    (out / "sweep.json").write_text(
        json.dumps(
            {
                "variants": list(c.variants),
                "settings": [f"{x.task}-{x.robot}" for x in configs],
                "seeds": c.seeds,
                "hparams": [f"{k}={','.join(f'{v:g}' for v in vs)}" for k, vs in c.hparams],
                "groups": [{"dir": str(j.out), "variants": j.entries, "lanes": j.lanes} for j, _, _ in plan],
                "stacking": "same-program entries (variant x hyperparameter point) concatenated on the seed axis; "
                "other groups in sequence",
            },
            indent=2,
        )
    )
    print(f"wrote {rows} rows to {out / 'results.csv'}")
    return 0


def concat_tables(paths, dest: pathlib.Path) -> int:
    rows = 0
    dest.parent.mkdir(parents=True, exist_ok=True)
    with open(dest, "w", newline="") as f:
        w = csv.writer(f)
        for i, p in enumerate(paths):
            with open(p, newline="") as src:
                r = csv.reader(src)
                header = next(r)
                if i == 0:
                    w.writerow(header)
                for row in r:
                    w.writerow(row)
                    rows += 1
    return rows
