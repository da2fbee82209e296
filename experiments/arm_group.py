"""``rdrl arm --group``: a study's missing arms that share one program, run as one stacked job and filed one by one.

On a host with several GPUs an arm of 3 seeds cannot use them all; a *group* can: the missing arms of one setting
whose variants share a program (``rdrl_jax.variants.stack_groups``, as ``rdrl sweep`` stacks them) run as one
``rdrl sweep`` job of arms x seeds lanes, sharded over as many of the visible devices as divide the lanes. Entry
i's lane s has seed s's key (``rdrl_jax.jobs.seed_keys``), so every arm gets the seeds it would get alone, and
its results equal a solo run's up to the floating-point reassociation of a wider batch.

Layout: the job lives in ``<runs>/<study>/groups/<task>-<robot>--<group>/<task>-<robot>/<group>/`` (the sweep's
own root, then its run directory), resumed from its checkpoint by calling the same command again, like an arm;
when it reaches the step budget each arm's rows of its ``curves.csv`` go to ``<group>/arms/<variant>/`` with a
per-arm ``summary.json``, and from there into the ledger (``experiments.study.file_arm``) with the group, its lanes
and its devices in the record.

Several workers, one per GPU (``CUDA_VISIBLE_DEVICES=k rdrl arm --study S --next --group``, what
``lab/gpu/host_queue.sh`` starts): a worker *claims* a group before running it (``claim.json`` in the group's
directory, created exclusively) and releases it when it stops, so no two workers run the same group; a claim whose
process is gone (same host, dead pid) is taken over. This is the "queued" strategy ``rdrl plan --devices`` prices.
"""

from __future__ import annotations

import csv
import json
import pathlib

from experiments.arm_run import (
    arm_config,
    arm_options,
    pretrain_store_of,
    record_extra,
    run_stretch,
    stretches_of,
    study_ref,
)
from experiments.errors import CliError
from experiments.study import REPO, Arm, Study, file_arm
from rdrl_jax import claims
from rdrl_jax.sharding import usable_devices


def group_of(head: Arm, todo: list[Arm], study: Study) -> list[Arm]:
    """The arms of ``todo`` in ``head``'s setting that share ``head``'s program, in study order."""
    from experiments.costs import groups

    for g in groups(study, [a for a in todo if a.setting == head.setting]):
        if head in g:
            return g
    raise CliError(f"{head.label} is not among the arms to run")


CLAIM = "claim.json"


def try_claim(out: pathlib.Path) -> bool:
    """Claims the group in ``out`` for this process; False if a live process (or another host) holds it."""
    return claims.try_claim(out / CLAIM)


def release(out: pathlib.Path) -> None:
    """Drops this process's claim on ``out`` (leaves another holder's alone)."""
    claims.release(out / CLAIM)


def next_unclaimed(study: Study, queue: list[Arm], todo: list[Arm], runs: pathlib.Path) -> list[Arm] | None:
    """The first group (in queue order) that this process could claim, claimed; None when every one is held."""
    seen: set = set()
    for head in queue:
        if head in seen:
            continue
        group = group_of(head, todo, study)
        seen.update(group)
        if try_claim(group_dirs(group, runs)[1]):
            return group
    return None


def group_dirs(arms: list[Arm], runs: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """(the sweep's --out root, the group's run directory under it, as ``rdrl sweep`` names it).

    Every group gets its own root: workers running groups at the same time would otherwise write the sweep's
    ``results.csv`` and ``sweep.json`` at one root together."""
    from experiments.sweep import group_dir

    name = group_dir([(a.variant, "") for a in arms])
    root = runs / arms[0].study / "groups" / f"{arms[0].setting}--{name}"
    return root, root / arms[0].setting / name


def sweep_argv(
    arms: list[Arm], study: Study, root: pathlib.Path, devices: int, store: pathlib.Path | None = None
) -> list[str]:
    """The ``rdrl sweep`` command line of a group, as it is shown (it parses to ``arm_run.arm_config(arms)``);
    ``store``: the pretraining store (``arm_run.pretrain_store_of``)."""
    a = arms[0]
    argv = [
        "--variants",
        *[x.variant for x in arms],
        "--settings",
        a.setting,
        "--seeds",
        str(a.seeds),
        "--seed",
        str(a.seed),
        "--steps",
        str(a.steps),
        "--out",
        str(root),
        "--devices",
        str(devices),
    ]
    if any(x.uses_demos for x in arms):
        argv += ["--demos", str(REPO / a.demos)]
        if store is not None:
            argv += ["--pretrain-store", str(store)]
    return argv + list(a.train_args)


def run_group(arms: list[Arm], study: Study, runs: pathlib.Path, ledger: pathlib.Path, time_limit=None) -> int:
    import jax

    lanes = len(arms) * arms[0].seeds
    devices = usable_devices(lanes, len(jax.devices()))
    root, out = group_dirs(arms, runs)
    store = pretrain_store_of(runs)
    print(
        f"group of {len(arms)} arms, {lanes} lanes over {devices} of {len(jax.devices())} device(s): "
        + ", ".join(a.label for a in arms),
        flush=True,
    )
    config = arm_config(arms, study)
    options = arm_options(config, study, root, store, devices=devices)
    wall = run_stretch("sweep", sweep_argv(arms, study, root, devices, store), config, options, out, time_limit)
    for arm, sub in zip(arms, split_arms(out, arms)):
        command = [
            "rdrl",
            "arm",
            "--study",
            study_ref(study),
            "--group",
            "--variant",
            arm.variant,
            "--setting",
            arm.setting,
        ]
        extra = arm_extra(sub, wall, arms, lanes, devices)
        table, _ = file_arm(arm, sub, command, ledger, extra=extra, config=arm_config(arm, study))
        print(f"filed {arm.label} (group of {len(arms)}): {table}")
    return 0


def split_arms(out: pathlib.Path, arms: list[Arm]) -> list[pathlib.Path]:
    """Each arm's rows of the group's ``curves.csv`` and its own ``summary.json``, in ``<out>/arms/<variant>/``."""
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "curves.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    col = header.index("variant")
    dirs = []
    for arm in arms:
        sub = out / "arms" / arm.variant
        sub.mkdir(parents=True, exist_ok=True)
        mine = [r for r in rows if r[col] == arm.variant]
        if not mine:
            raise CliError(f"{out / 'curves.csv'} has no rows of {arm.variant}")
        with open(sub / "curves.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(mine)
        own = {k: v for k, v in summary.items() if k not in ("per_variant", "variants")}
        own.update(
            summary.get("per_variant", {}).get(arm.variant, {}), variants=[arm.variant], group=[a.variant for a in arms]
        )
        (sub / "summary.json").write_text(json.dumps(own, indent=2, default=str))
        dirs.append(sub)
    return dirs


def arm_extra(sub: pathlib.Path, wall: float, arms: list[Arm], lanes: int, devices: int) -> dict:
    """The arm's record fields (``arm_run.record_extra``) with the group's stretches, lanes and devices."""

    extra = record_extra(sub, wall)
    extra.update(
        stretches=len(stretches_of(sub.parent.parent)),
        group=[a.variant for a in arms],
        group_lanes=lanes,
        group_devices=devices,
        rates_basis="env-steps/s and updates/s of the whole group (all its lanes); wall_s the group's",
    )
    return extra
