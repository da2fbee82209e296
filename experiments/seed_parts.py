"""Arms run seed by seed: the ledger side of an arm's *parts* (``experiments.study.Arm.part``).

Why: a study arm is the unit that is filed, and an arm cut off by the end of a machine's lease is lost with its
checkpoint. A prefill arm (5 critics, UTD 5) is estimated at 16.3 H100 minutes for its 3 seeds, more than one
10-minute call, while its shape nearly saturates the card at one seed (473 seed-updates/s against 582 at 8), so one
seed alone is estimated at 7.1 minutes (``rdrl plan``'s ``1 seed`` column). A part is that one seed, run with the
key it has in the whole arm (``rdrl train --seed-index``: the same seed, the same pairing with the other arms'
seeds), filed on its own as ``<variant>.seed<k>.csv/.json``; when the last seed is in, ``merge_parts`` writes the
arm's own table and record and removes the parts' files.

The merged table holds exactly the parts' rows in seed order; the merged record keeps every part's record
(``seed_parts``) and sums their wall-clock. Its rates are None: the parts ran one after another, so no
all-seeds rate was measured (``rdrl plan``'s calibration skips such records).
"""

from __future__ import annotations

import datetime
import json
import pathlib

from experiments.study import LEDGER, Arm, arm_paths, filed_parts, read_record, write_atomic

__all__ = ["filed_parts", "merge_parts", "next_part"]  # filed_parts lives in study (its arms table shows parts)


def next_part(arm: Arm, ledger: pathlib.Path = LEDGER) -> Arm | None:
    """The first part of ``arm`` not yet filed (None when every one is)."""
    done = set(filed_parts(arm, ledger))
    return next((arm.part(k) for k in range(arm.seeds) if k not in done), None)


def _same(records: list[dict], key: str):
    values = list(dict.fromkeys(json.dumps(r.get(key), sort_keys=True, default=str) for r in records))
    return records[0].get(key) if len(values) == 1 else [json.loads(v) for v in values]


def merge_parts(arm: Arm, ledger: pathlib.Path = LEDGER) -> tuple[pathlib.Path, pathlib.Path] | None:
    """Writes the arm's table and record from its parts once every seed's part is filed (atomically: table,
    then record, then the parts' files go); None while a part is missing."""
    arm = arm.whole
    parts = [arm.part(k) for k in range(arm.seeds)]
    records = [read_record(p, ledger) for p in parts]
    if any(r is None for r in records):
        return None
    lines = []
    for k, p in enumerate(parts):
        rows = arm_paths(p, ledger)[0].read_text().splitlines()
        lines += rows if k == 0 else rows[1:]  # one header
    table, meta = arm_paths(arm, ledger)
    write_atomic(table, "\n".join(lines) + "\n")
    record = {
        "arm": arm.identity(),
        "command": [r.get("command") for r in records],
        # the parts' run configs differ only in their seed_index: the arm's is theirs with none
        **({"config": {**records[0]["config"], "seed_index": None}} if records[0].get("config") else {}),
        "git_commit": _same(records, "git_commit"),
        "demos": records[0].get("demos"),
        "device": _same(records, "device"),
        "matmul_precision": _same(records, "matmul_precision"),
        "jax": _same(records, "jax"),
        "wall_s": round(sum(r.get("wall_s") or 0.0 for r in records), 1),
        "prepare_s": round(sum(r.get("prepare_s") or 0.0 for r in records), 2),
        "env_steps_per_s": None,
        "updates_per_s": None,
        "auc_success_per_seed": [a for r in records for a in r.get("auc_success_per_seed") or []],
        "final_success": [f for r in records for f in r.get("final_success") or []],
        "stretches": sum(r.get("stretches") or 0 for r in records),
        "auc_basis": records[0].get("auc_basis"),
        "filed": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "seed_parts": records,
    }
    write_atomic(meta, json.dumps(record, indent=2, default=str))
    for p in parts:
        for path in arm_paths(p, ledger):
            path.unlink()
    return table, meta
