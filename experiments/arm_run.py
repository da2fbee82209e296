"""Running and logging one arm's job: the layer ``rdrl arm`` (``experiments.arm``), its stacked groups
(``experiments.arm_group``) and ``rdrl plan`` (which reads an arm's config to price it) share.

An arm's run config (``rdrl_jax.config.RunConfig``) is built from the arm and its study directly
(:func:`arm_config`): the study's ``train_args`` are parsed once into the config fields and run options they set
(:func:`study_flags`). The ``rdrl train`` command line an arm is shown as (:func:`train_argv`) is rendered from
the same pieces and parses to the same config.

A stretch is one process's share of a run: resumed from the run directory's checkpoint if there is one, logged in
its ``stretches.jsonl``; the run's wall-clock is the sum over its stretches.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import time

from experiments.errors import RunStopped
from experiments.execute import RunOptions
from experiments.run_dir import CKPT_DIR
from experiments.study import REPO, Arm, Study
from rdrl_jax.config import RunConfig


@functools.cache
def _flags(train_args: tuple) -> tuple[dict, dict]:
    from experiments.train import build_parser, check_args, given_flags

    check_args(build_parser().parse_args(list(train_args)))
    return given_flags(list(train_args))


def study_flags(study: Study) -> tuple[dict, dict]:
    """(config fields, run options) that the study's ``train_args`` set (parsed once per distinct list)."""
    fields, options = _flags(tuple(study.train_args))
    return dict(fields), dict(options)


def arm_config(arm: Arm | list[Arm], study: Study) -> RunConfig:
    """The run config of an arm (or part), or of a group of arms of one setting stacked in one program: what
    ``rdrl train`` (a group: ``rdrl sweep``) builds from the arm's flags, built directly."""
    arms = arm if isinstance(arm, list) else [arm]
    a = arms[0]
    own = {
        "task": a.task,
        "robot": a.robot,
        "variants": tuple(x.variant for x in arms),
        "seeds": a.seeds,
        "seed": a.seed,
        "steps": a.steps,
        "seed_index": a.lane,
        "demos": str(REPO / a.demos) if any(x.uses_demos for x in arms) else None,
    }
    fields, _ = study_flags(study)
    return RunConfig(**{**own, **fields})  # the study's flags come last, as on the command line


def arm_options(
    config: RunConfig, study: Study, out: pathlib.Path, store: pathlib.Path | None = None, **options
) -> RunOptions:
    """How the job of an arm's ``config`` runs: in ``out``, with the pretraining ``store`` when it reads demos (the
    others pretrain nothing), the study's run flags and ``options``."""
    _, flags = study_flags(study)
    store = str(store) if store is not None and config.demos is not None else None
    return RunOptions(**{"out": str(out), "pretrain_store": store, **flags, **options})


def train_argv(arm: Arm, study: Study, out: pathlib.Path, store: pathlib.Path | None = None) -> list[str]:
    """The ``rdrl train`` command line of an arm, as it is shown (``--dry-run``, each stretch's log line); it
    parses to :func:`arm_config`. ``store``: the pretraining store its pretrainings are shared through
    (``pretrain_store_of``)."""
    argv = [
        "--variant",
        arm.variant,
        "--task",
        arm.task,
        "--robot",
        arm.robot,
        "--seeds",
        str(arm.seeds),
        "--seed",
        str(arm.seed),
        "--steps",
        str(arm.steps),
        "--out",
        str(out),
    ]
    if arm.lane is not None:
        argv += ["--seed-index", str(arm.lane)]
    if arm.uses_demos:
        argv += ["--demos", str(REPO / arm.demos)]
        if store is not None:
            argv += ["--pretrain-store", str(store)]
    return argv + list(arm.train_args)


def pretrain_store_of(runs: pathlib.Path) -> pathlib.Path:
    """Where every arm under ``runs`` keeps its pretrainings: one store for all studies of the machine (an entry's
    fingerprint holds everything its result depends on, so arms of any study share what they can)."""
    return runs / "pretrained"


def run_stretch(
    command: str,
    argv: list[str],
    config: RunConfig,
    options: RunOptions,
    out: pathlib.Path,
    time_limit=None,
    from_checkpoint=None,
) -> float:
    """One stretch of the job of ``config`` under ``options`` (``rdrl <command> argv``, the line printed) whose run
    directory is ``out``: resumed from its checkpoint if it has one (or from the export ``from_checkpoint``,
    imported first unless ``out`` holds the run at that step or a later one), logged in ``stretches.jsonl``;
    re-raises ``RunStopped`` at the time limit. Returns the run's wall-clock over all its stretches."""
    from experiments import sweep, train

    argv, stretch = list(argv), {}
    has_checkpoint = (out / CKPT_DIR / "index.json").is_file()
    if from_checkpoint is not None:  # rdrl train checks it, imports it and resumes
        argv += ["--from-checkpoint", str(from_checkpoint)]
        stretch["from_checkpoint"] = str(from_checkpoint)
    elif has_checkpoint:
        argv.append("--resume")
        stretch["resume"] = True
    if not has_checkpoint and (out / "run.json").exists():
        argv.append("--overwrite")  # a start that died before its first checkpoint
        stretch["overwrite"] = True
    if time_limit is not None:
        argv += ["--time-limit", str(time_limit)]
        stretch["time_limit"] = float(time_limit)
    print(f"rdrl {command} " + " ".join(argv), flush=True)
    options = dataclasses.replace(options, **stretch)
    start, t0, stopped = step_of(out), time.time(), None
    if from_checkpoint is not None:  # the stretch starts where the export (imported when newer) left off
        from experiments.run_transfer import export_step

        start = max(start, export_step(from_checkpoint))
    try:
        train.train(config, options) if command == "train" else sweep.sweep([config], options)
    except RunStopped as e:
        stopped = e
    log_stretch(out, start, time.time() - t0, "stopped" if stopped else "finished")
    if stopped is not None:
        raise stopped
    return sum(s["wall_s"] for s in stretches_of(out))


def study_ref(study: Study) -> str:
    """How a filed record names its study: the file relative to the repository, else its name."""
    where = study.path if study.path is not None else study.name
    if isinstance(where, pathlib.Path) and REPO in where.resolve().parents:
        where = where.resolve().relative_to(REPO)
    return str(where)


def record_extra(out: pathlib.Path, wall: float) -> dict:
    import pandas as pd

    from rdrl_jax import metrics

    aucs = metrics.auc_table(pd.read_csv(out / "curves.csv"))
    stretches = stretches_of(out)
    return {
        "wall_s": round(wall, 1),
        "stretches": len(stretches),
        "auc_success_per_seed": [round(float(a), 1) for a in aucs.sort_values("seed")["auc"]],
        "auc_basis": "trapezoid of eval success over env steps (rdrl_jax.metrics.auc_table), per seed",
    }


def step_of(out: pathlib.Path) -> int:
    """The env step of the run's latest checkpoint (0 for a fresh start)."""
    try:
        index = json.loads((out / CKPT_DIR / "index.json").read_text())
        return int(index["checkpoints"][index["latest"]]["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def stretches_of(out: pathlib.Path) -> list[dict]:
    path = out / "stretches.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def log_stretch(out: pathlib.Path, start_step: int, wall: float, how: str) -> None:
    import jax

    out.mkdir(parents=True, exist_ok=True)
    entry = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "wall_s": round(wall, 1),
        "from_step": start_step,
        "status": how,
        "device": str(jax.devices()[0].device_kind),
    }
    with open(out / "stretches.jsonl", "a") as f:
        f.write(json.dumps(entry) + "\n")
