"""A run's directory: the files a run writes there, the check before anything is written (fresh or a matching
``--resume``), clearing it for ``--overwrite``, and the curves table (``curves.csv``)."""

from __future__ import annotations

import csv
import pathlib

from experiments.errors import CliError

RUN_FILE = "run.json"


CKPT_DIR = "checkpoints"


RUN_OUTPUTS = (RUN_FILE, CKPT_DIR, "tb", "curves.csv", "summary.json", "buffer.h5", "buffer.json")


def clear_run(out: pathlib.Path) -> None:
    """Removes a previous run's files from ``out`` (``--overwrite``; called only after every check passed)."""
    import shutil

    for name in RUN_OUTPUTS:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def short_repr(v, n=80) -> str:
    s = repr(v)
    return s if len(s) <= n else s[:n] + "..."


def check_run_dir(out: pathlib.Path, fingerprint: dict, resume: bool, overwrite: bool = False) -> None:
    """Before anything is written: a fresh run needs a directory without a run; ``--resume`` needs a matching one."""
    import json

    has_run = (out / RUN_FILE).is_file() or (out / CKPT_DIR / "index.json").is_file()
    if not resume:
        if has_run and not overwrite:
            raise CliError(
                f"{out} already holds a run; pass --resume to continue it, --overwrite to replace it, "
                "or choose another --out"
            )
        if out.exists() and not out.is_dir():
            raise CliError(f"--out {out} exists and is not a directory")
        return
    if not (out / CKPT_DIR / "index.json").is_file():
        raise CliError(f"--resume: no checkpoint in {out / CKPT_DIR}")
    try:
        saved = json.loads((out / RUN_FILE).read_text())
    except (OSError, ValueError) as e:
        raise CliError(f"--resume: {out / RUN_FILE} is missing or unreadable ({e.__class__.__name__})") from None
    diff = [k for k in sorted(set(saved) | set(fingerprint)) if saved.get(k) != fingerprint.get(k)]
    if diff:
        k = diff[0]
        raise CliError(
            f"--resume: the checkpoint in {out} is from a different run ({k}: "
            f"{short_repr(saved.get(k))} there, {short_repr(fingerprint.get(k))} now)"
        )


def write_lanes(path: pathlib.Path, curves, job) -> int:
    """The tidy table; lane i is entry ``i // seeds`` (variant + hyperparameter point), seed ``i % seeds`` (plus
    the job's ``seed_offset``: a one-seed part of a run keeps its seed's number).

    ``hparams`` is the entry's ``--hparams`` point ("critic_lr=0.001,gamma=0.9"), empty at the defaults.
    ``eval_success`` is the success at the end of the rollout (the paper's metric and the report's);
    ``eval_success_once`` the success at any step of it (the reference logs both).
    """

    rows = 0
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "variant",
                "task",
                "robot",
                "seed",
                "env_step",
                "eval_success",
                "eval_return",
                "diverged",
                "hparams",
                "eval_success_once",
            ]
        )
        for lane in range(curves.success.shape[0]):
            i, s = lane // job.seeds, lane % job.seeds + job.seed_offset
            for k, step in enumerate(curves.env_step):
                w.writerow(
                    [
                        job.variants[i],
                        job.task,
                        job.robot,
                        s,
                        int(step),
                        float(curves.success[lane, k]),
                        float(curves.ret[lane, k]),
                        bool(curves.diverged[lane]),
                        job.points[i],
                        float(curves.success_once[lane, k]),
                    ]
                )
                rows += 1
    return rows
