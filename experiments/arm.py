"""``rdrl arm``: run one arm of a study and file its table in the results ledger.

  rdrl arm --study pickcube_panda_v1 --next --time-limit 9        # the first arm not yet in the ledger
  rdrl arm --study pickcube_panda_v1 --variant none-none-none-none --setting PickCube-panda

An arm is an ``rdrl train`` job in ``<runs>/<study>/<task>-<robot>/<variant>/``. If that directory holds a
checkpoint the job resumes from it, so an arm longer than one stretch of GPU time is finished by calling the
same command again (``--time-limit`` stops cleanly after a checkpoint, exit status 3). When the run reaches the
study's step budget its ``curves.csv`` goes to ``results/<study>/<task>-<robot>/<variant>.csv`` with a JSON
record beside it (``experiments.study.file_arm``). Every stretch is logged in the run directory's
``stretches.jsonl``; the record's wall-clock is their sum.

``--from-checkpoint DIR`` continues an arm or part from an export of its checkpoint made on another machine
(``rdrl checkpoint export``, ``experiments.checkpoint``; the GPU job ``lab/gpu/study_gpu.sh`` packs one for
an unfinished arm): it is checked against the arm's run, written into its run directory and resumed.

``--seed-index K`` runs one seed of the arm alone (a part, ``experiments.seed_parts``), filed as
``<variant>.seed<K>``; the last part merges them into the arm. ``--next --budget-minutes`` takes a part when the
whole arm does not fit the budget but one seed does, and continues an arm that has parts filed part by part.
"""

from __future__ import annotations

import argparse
import os
import pathlib

from experiments import arm_group, costs, seed_parts
from experiments.arm_run import (
    arm_config,
    arm_options,
    pretrain_store_of,
    record_extra,
    run_stretch,
    study_ref,
    train_argv,
)
from experiments.errors import CliError
from experiments.run_dir import CKPT_DIR
from experiments.study import REPO, Arm, Study, check_demos, file_arm, load_study, read_record, run_dir, status
from rdrl_jax.sharding import usable_devices

DEFAULT_RUNS = "runs/studies"
# The one arm filed so far took 1.75 times its plan estimate (SAC on an H200: 220 s against 126 s), mostly fixed
# costs (compile, evaluation) that weigh less in longer arms; an arm cut off by the end of a session's device time
# is lost with its machine. So --budget-minutes counts estimates 1.5 times.
BUDGET_MARGIN = 1.5


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rdrl arm", description="Run one arm of a study; file it in the ledger when done.")
    p.add_argument("--study", required=True, help="a study file or a name in experiments/studies/")
    pick = p.add_mutually_exclusive_group(required=True)
    pick.add_argument("--next", action="store_true", help="the first arm of the study not yet in the ledger")
    pick.add_argument("--variant", help="this variant (with --setting when the study has several settings)")
    p.add_argument("--setting", default=None, help="TASK-ROBOT of the arm (default: the study's only setting)")
    p.add_argument(
        "--seed-index",
        type=int,
        default=None,
        metavar="K",
        help="with --variant: run only seed K of the arm (a part, filed as <variant>.seed<K>; the last "
        "part merges them into the arm's table)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="MIN",
        help="stop cleanly after a checkpoint before MIN minutes (exit status 3); default: no limit",
    )
    p.add_argument("--runs", default=DEFAULT_RUNS, help=f"root of the arms' run directories (default {DEFAULT_RUNS})")
    p.add_argument("--ledger", default=None, help="results ledger directory (default: the repository's results/)")
    p.add_argument(
        "--group",
        action="store_true",
        help="run the arm together with the study's other missing arms of its setting that share its "
        "program, as one stacked job over as many devices as divide its lanes "
        "(experiments.arm_group); each arm is filed on its own",
    )
    p.add_argument(
        "--compile-cache",
        default=None,
        metavar="DIR",
        help="persistent XLA compilation cache, so that a resumed stretch skips the compile (a PickCube "
        "arm's took 9.6 minutes on 2 busy CPU cores); default: $JAX_COMPILATION_CACHE_DIR if "
        "set, else <runs>/jax_cache; 'off': none",
    )
    p.add_argument(
        "--budget-minutes",
        type=float,
        default=None,
        metavar="MIN",
        help="with --next: skip queued arms whose `rdrl plan` estimate is over MIN device minutes (an "
        "arm already started here is continued whatever its cost); none fits: nothing runs",
    )
    p.add_argument(
        "--budget-margin",
        type=float,
        default=BUDGET_MARGIN,
        help=f"an arm fits when margin x its estimate is within the budget (default {BUDGET_MARGIN:g})",
    )
    p.add_argument(
        "--budget-device",
        default="H100",
        help="whose benchmark records price the arms for --budget-minutes (default H100)",
    )
    p.add_argument(
        "--from-checkpoint",
        default=None,
        metavar="DIR",
        help="continue the arm or part from an export of its checkpoint brought from another machine "
        "(rdrl checkpoint export; experiments.checkpoint): refused when it is another run's; with "
        "--next, the arm or part it was exported from",
    )
    p.add_argument("--dry-run", action="store_true", help="print the rdrl train (or sweep) command and exit")
    return p


def compile_cache_dir(option: str | None, runs: pathlib.Path, environ) -> pathlib.Path | None:
    """Where ``rdrl arm`` keeps compiled programs: ``--compile-cache`` (``off``: nowhere), else the environment's
    ``JAX_COMPILATION_CACHE_DIR``, else ``<runs>/jax_cache`` (every arm's run directory is under ``runs``, so its
    compiled programs stay on the machine that holds its checkpoints)."""
    if option is not None:
        return None if option.lower() == "off" else pathlib.Path(option)
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(environ["JAX_COMPILATION_CACHE_DIR"])
    return runs / "jax_cache"


def use_compile_cache(where: pathlib.Path, min_compile_s: float = 2.0) -> None:
    """Turn on JAX's persistent compilation cache in ``where`` for this process (the arm runs in it).  A cached
    executable is the one the compiler would build, so results are unchanged; only the compile is skipped."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    where.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(where))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
    # a cache JAX has already opened (from $JAX_COMPILATION_CACHE_DIR, say) stays open, whatever the option now
    # says, until it is reset
    compilation_cache.reset_cache()


def choose(study: Study, args, ledger: pathlib.Path) -> Arm | None:
    done, stale, missing = status(study, ledger)
    if args.next and args.from_checkpoint is not None:
        return exported_unit(study, stale + missing, args.from_checkpoint)
    if args.next:
        todo = stale + missing
        queue = [a for a in study.arms() if a in todo]
        return pick_next(
            queue, study, pathlib.Path(args.runs), ledger, args.budget_minutes, args.budget_device, args.budget_margin
        )
    arms = [a for a in study.arms() if a.variant == args.variant]
    if args.setting is not None:
        arms = [a for a in arms if a.setting == args.setting]
    if not arms:
        raise CliError(
            f"study {study.name} has no arm {args.variant} in {args.setting or 'its settings'}; "
            f"arms: {', '.join(a.label for a in study.arms())}"
        )
    if len(arms) > 1:
        raise CliError(f"{args.variant} runs in several settings of {study.name}: pass --setting")
    return arms[0] if args.seed_index is None else arms[0].part(args.seed_index)


def run_arm(
    arm: Arm, study: Study, runs: pathlib.Path, ledger: pathlib.Path, time_limit=None, from_checkpoint=None
) -> int:
    out, store = run_dir(arm, runs), pretrain_store_of(runs)
    config = arm_config(arm, study)
    wall = run_stretch(
        "train",
        train_argv(arm, study, out, store),
        config,
        arm_options(config, study, out, store),
        out,
        time_limit,
        from_checkpoint,
    )
    command = ["rdrl", "arm", "--study", study_ref(study), "--variant", arm.variant, "--setting", arm.setting]
    if arm.lane is not None:
        command += ["--seed-index", str(arm.lane)]
    table, meta = file_arm(arm, out, command, ledger, extra=record_extra(out, wall), config=config)
    print(f"filed {arm.label}: {_shown(table, ledger)}")
    if arm.lane is not None:
        merged = seed_parts.merge_parts(arm, ledger)
        left = arm.seeds - len(seed_parts.filed_parts(arm.whole, ledger)) if merged is None else 0
        print(
            f"filed {arm.whole.label} from its {arm.seeds} seed parts: {_shown(merged[0], ledger)}"
            if merged
            else f"{arm.whole.label}: {left} of its {arm.seeds} seed parts still to run"
        )
    return 0


def exported_unit(study: Study, todo: list[Arm], source) -> Arm:
    """``--next --from-checkpoint``: the arm or part of ``todo`` whose run directory the export came from (its
    last three components: study, setting, arm or part name)."""
    from experiments.run_transfer import exported_from

    tail = pathlib.Path(exported_from(source)).parts[-3:]
    for arm in todo:
        for unit in [arm] + [arm.part(k) for k in range(arm.seeds)]:
            if run_dir(unit, pathlib.Path()).parts[-3:] == tail:
                return unit
    raise CliError(
        f"--from-checkpoint: {source} was exported from {'/'.join(tail)}, not a missing arm or part of {study.name}"
    )


def _shown(path: pathlib.Path, ledger: pathlib.Path) -> pathlib.Path:
    return path.relative_to(ledger.parent) if ledger.parent in path.parents else path


class NothingFits(CliError):
    """``--budget-minutes``: every queued arm is estimated over the budget (exit status 0: not an error)."""


def pick_next(
    queue: list[Arm],
    study: Study,
    runs: pathlib.Path,
    ledger: pathlib.Path,
    budget=None,
    device: str = "H100",
    margin: float = BUDGET_MARGIN,
) -> Arm | None:
    """What ``--next`` runs: an arm or part already started under ``runs`` first (its checkpoint is on this
    machine, so leaving it would waste that work); else, in queue order, the next part of an arm that has parts
    filed, or the whole arm, or (when the whole does not fit) its first part, whichever first has an ``rdrl plan``
    estimate on ``device``, times ``margin``, within ``budget`` minutes (no budget: the first arm's). None when
    the queue is empty; ``NothingFits`` when nothing fits."""
    if not queue:
        return None
    for arm in queue:
        for unit in [arm] + [arm.part(k) for k in range(arm.seeds)]:
            if (run_dir(unit, runs) / CKPT_DIR / "index.json").is_file() and read_record(unit, ledger) is None:
                return unit
    # an arm with parts filed goes on part by part: running it whole would discard them
    options = [
        [seed_parts.next_part(a, ledger)] if seed_parts.filed_parts(a, ledger) else [a, a.part(0)] for a in queue
    ]
    if budget is None:
        return options[0][0]
    records = costs.load_records(device, study.matmul_precision)
    factor, _, prepare = costs.calibration(study, device, records, ledger)
    priced = []
    for units in options:
        for unit in units:
            minutes = costs.estimate(unit, study, records, factor, prepare)["minutes"]
            priced.append((minutes, unit))
            if minutes * margin <= budget:
                print(
                    f"{unit.label}: estimated {minutes:.1f} {device} minutes (x {margin:g}), within the budget "
                    f"of {budget:g}",
                    flush=True,
                )
                return unit
    cheapest = min(priced, key=lambda c: c[0])
    raise NothingFits(
        f"no missing arm or seed part of {study.name} fits {budget:g} minutes (cheapest: "
        f"{cheapest[1].label}, estimated {cheapest[0]:.1f} on {device}, x {margin:g})"
    )


def _run_group(args, study: Study, arm: Arm, ledger: pathlib.Path) -> int:
    """``--group``: the arm's group (with ``--next``: the first group no other worker has claimed), claimed while
    it runs."""
    import jax

    runs = pathlib.Path(args.runs)
    _, stale, missing = status(study, ledger)
    # an arm with seed parts filed goes on part by part (rdrl arm --next), not inside a group
    todo = [a for a in stale + missing if not seed_parts.filed_parts(a, ledger)]
    if args.dry_run:
        group = arm_group.group_of(arm, todo, study)
        root, _ = arm_group.group_dirs(group, runs)
        lanes = len(group) * arm.seeds
        print(
            "rdrl sweep "
            + " ".join(
                arm_group.sweep_argv(
                    group, study, root, usable_devices(lanes, len(jax.devices())), pretrain_store_of(runs)
                )
            )
        )
        return 0
    if args.next:
        group = arm_group.next_unclaimed(study, [a for a in study.arms() if a in todo], todo, runs)
        if group is None:
            print(f"study {study.name}: every missing arm's group is claimed by another worker")
            return 0
    else:
        group = arm_group.group_of(arm, todo, study)
    out = arm_group.group_dirs(group, runs)[1]
    if not args.next and not arm_group.try_claim(out):
        raise CliError(f"{arm.label}: its group is claimed by another worker ({out / arm_group.CLAIM})")
    try:
        for a in group:
            check_demos(study, a)
        return arm_group.run_group(group, study, runs, ledger, args.time_limit)
    finally:
        arm_group.release(out)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    study = load_study(args.study)
    ledger = pathlib.Path(args.ledger) if args.ledger else REPO / "results"
    if args.budget_minutes is not None and (not args.next or args.group):
        raise CliError("--budget-minutes picks among the queue: use it with --next and without --group")
    if args.seed_index is not None and (args.next or args.group):
        raise CliError("--seed-index names one seed of one arm: use it with --variant and without --group")
    if args.from_checkpoint is not None and args.group:
        raise CliError(
            "--from-checkpoint continues one arm or part; for a group: rdrl checkpoint import DIR, "
            "then rdrl arm --next --group"
        )
    try:
        arm = choose(study, args, ledger)
    except NothingFits as e:
        print(e)
        return 0
    if arm is None:
        print(f"study {study.name}: every arm is in the ledger ({ledger / study.name})")
        return 0
    if not args.next and (read_record(arm, ledger) is not None or read_record(arm.whole, ledger) is not None):
        print(f"{arm.label}: already in the ledger; nothing to do")
        return 0
    parts = seed_parts.filed_parts(arm.whole, ledger)
    if arm.lane is None and parts and not args.group:
        raise CliError(
            f"{arm.label}: seeds {', '.join(map(str, parts))} are filed as parts; run the rest with "
            "--seed-index (or --next), or remove their files to run the arm whole"
        )
    check_demos(study, arm)
    import jax

    # Deliberate, per study, and recorded with the arm: TF32 is ~1.5x faster than full float32 on an H100.
    jax.config.update("jax_default_matmul_precision", study.matmul_precision)
    cache = compile_cache_dir(args.compile_cache, pathlib.Path(args.runs), os.environ)
    if cache is not None and not args.dry_run:
        use_compile_cache(cache)
    if args.group:
        return _run_group(args, study, arm, ledger)
    if args.dry_run:
        runs = pathlib.Path(args.runs)
        extra = [] if args.from_checkpoint is None else ["--from-checkpoint", args.from_checkpoint]
        print("rdrl train " + " ".join(train_argv(arm, study, run_dir(arm, runs), pretrain_store_of(runs)) + extra))
        return 0
    return run_arm(arm, study, pathlib.Path(args.runs), ledger, args.time_limit, args.from_checkpoint)
