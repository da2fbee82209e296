"""The benchmarks' result files: each is one JSON list of records under benchmarks/results/, appended to as
records are measured, so a job cut off by its lease keeps what it measured."""

from __future__ import annotations

import json
import os
import pathlib


def append(records: list[dict], path: pathlib.Path) -> None:
    """Appends ``records`` to the JSON list at ``path`` (created, with its folder, if missing).

    The new list is written beside the old one and renamed over it, so a kill mid-write loses nothing."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(path.read_text()) if path.exists() else []
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(old + list(records), indent=1) + "\n")
    os.replace(tmp, path)
