"""Running and logging one arm's ``rdrl train`` job: the layer ``rdrl arm`` (``experiments.arm``), its stacked
groups (``experiments.arm_group``) and ``rdrl plan`` (which parses an arm's flags to know its shape) share.

A stretch is one process's share of a run: resumed from the run directory's checkpoint if there is one, logged in
its ``stretches.jsonl``; the run's wall-clock is the sum over its stretches.
"""

from __future__ import annotations

import json
import pathlib
import time

from experiments.common import CKPT_DIR, RunStopped
from experiments.study import REPO, Arm, Study


def train_argv(arm: Arm, study: Study, out: pathlib.Path, store: pathlib.Path | None = None) -> list[str]:
    """The ``rdrl train`` arguments of an arm (also what ``rdrl plan`` parses to know the arm's shape); ``store``:
    the pretraining store its pretrainings are shared through (``pretrain_store_of``)."""
    argv = ["--variant", arm.variant, "--task", arm.task, "--robot", arm.robot, "--seeds", str(arm.seeds),
            "--seed", str(arm.seed), "--steps", str(arm.steps), "--out", str(out)]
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


def run_stretch(command: str, argv: list[str], out: pathlib.Path, time_limit=None, from_checkpoint=None) -> float:
    """One stretch of ``rdrl <command> argv`` whose run directory is ``out``: resumed from its checkpoint if it has
    one (or from the export ``from_checkpoint``, imported first unless ``out`` holds the run at that step or a
    later one), logged in ``stretches.jsonl``; re-raises ``RunStopped`` at the time limit. Returns the run's
    wall-clock over all its stretches."""
    from experiments.cli import build_parser as rdrl_parser

    argv = list(argv)
    has_checkpoint = (out / CKPT_DIR / "index.json").is_file()
    if from_checkpoint is not None:
        argv += ["--from-checkpoint", str(from_checkpoint)]  # rdrl train checks it, imports it and resumes
    elif has_checkpoint:
        argv.append("--resume")
    if not has_checkpoint and (out / "run.json").exists():
        argv.append("--overwrite")  # a start that died before its first checkpoint
    if time_limit is not None:
        argv += ["--time-limit", str(time_limit)]
    print(f"rdrl {command} " + " ".join(argv), flush=True)
    args = rdrl_parser().parse_args([command, *argv])
    start, t0, stopped = step_of(out), time.time(), None
    if from_checkpoint is not None:  # the stretch starts where the export (imported when newer) left off
        from experiments.checkpoint import export_step

        start = max(start, export_step(from_checkpoint))
    try:
        args.func(args)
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
    return {"wall_s": round(wall, 1), "stretches": len(stretches),
            "auc_success_per_seed": [round(float(a), 1) for a in aucs.sort_values("seed")["auc"]],
            "auc_basis": "trapezoid of eval success over env steps (rdrl_jax.metrics.auc_table), per seed"}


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
    entry = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "wall_s": round(wall, 1),
             "from_step": start_step, "status": how, "device": str(jax.devices()[0].device_kind)}
    with open(out / "stretches.jsonl", "a") as f:
        f.write(json.dumps(entry) + "\n")
