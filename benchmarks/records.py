"""The benchmarks' result files (each one JSON list of records under benchmarks/results/, appended to as records
are measured, so a job cut off by its lease keeps what it measured) and the flags the benchmarks share."""

from __future__ import annotations

import json
import os
import pathlib

from rdrl_jax import defaults


def add_trainer_args(p) -> None:
    """The trainer-shape flags of the benchmarks that build a real trainer (loop_throughput, scaling)."""
    p.add_argument(
        "--batch-size",
        type=int,
        default=defaults.BATCH_SIZE,
        help="online slices per update (default %(default)s, the paper's)",
    )
    p.add_argument(
        "--learning-starts",
        type=int,
        default=defaults.LEARNING_STARTS,
        help="transitions collected before timing (default %(default)s)",
    )
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=list(defaults.HIDDEN),
        help="hidden widths (default %(default)s, the paper's)",
    )
    p.add_argument(
        "--buffer-capacity",
        type=int,
        default=defaults.BUFFER_CAPACITY,
        help="online ring size in transitions (default %(default)s)",
    )


def trainer_overrides(args) -> dict:
    """``variants.make_config`` keywords from :func:`add_trainer_args`' flags."""
    return dict(
        batch_size=args.batch_size,
        learning_starts=args.learning_starts,
        hidden=tuple(args.hidden),
        buffer_capacity=args.buffer_capacity,
    )


def append(records: list[dict], path: pathlib.Path) -> None:
    """Appends ``records`` to the JSON list at ``path`` (created, with its folder, if missing).

    The new list is written beside the old one and renamed over it, so a kill mid-write loses nothing."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(path.read_text()) if path.exists() else []
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(old + list(records), indent=1) + "\n")
    os.replace(tmp, path)
