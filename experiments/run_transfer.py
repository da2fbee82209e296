"""A run directory's latest checkpoint as a portable export, and back (``rdrl checkpoint``'s work;
``rdrl train`` / ``rdrl arm --from-checkpoint`` import with it). The format and why: ``experiments.checkpoint``.
"""

from __future__ import annotations

import json
import pathlib

from experiments.errors import CliError
from experiments.run_dir import CKPT_DIR, RUN_FILE, clear_run, short_repr
from rdrl_jax import portable

STRETCHES = "stretches.jsonl"
EXPORT_DIR_LIMIT_MIB = 64  # what comes back from a lent machine in all


def _du(path: pathlib.Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def export_run(run_dir, out_dir, *, part_mib: float = 15.0, max_mib: float | None = None) -> dict:
    """Writes the latest checkpoint of ``run_dir`` as an export in ``out_dir``; returns the manifest."""
    from rdrl_jax.checkpoint import CheckpointDir

    run_dir = pathlib.Path(run_dir)
    ckpt = CheckpointDir(run_dir / CKPT_DIR)
    try:
        run = json.loads((run_dir / RUN_FILE).read_text())
        path = pathlib.Path(ckpt.path("latest"))
    except (OSError, ValueError) as e:
        raise CliError(f"{run_dir}: not a run directory with a checkpoint ({str(e).splitlines()[0][:160]})") from None
    name = path.name
    entry = ckpt.index()["checkpoints"][name]
    stretches = run_dir / STRETCHES
    meta = {
        "run_dir": str(run_dir),
        "run": run,
        "checkpoint": {"name": name, **entry},
        "stretches": stretches.read_text().splitlines() if stretches.is_file() else [],
        "orbax_bytes": _du(path),
    }
    tree = ckpt.restore("latest")
    try:
        return portable.write(
            tree,
            out_dir,
            meta,
            part_bytes=int(part_mib * 2**20),
            max_bytes=None if max_mib is None else int(max_mib * 2**20),
        )
    except portable.PortableError as e:
        raise CliError(f"{run_dir} at env step {entry['step']:,}: {e}") from None


def unfinished_runs(root) -> list[pathlib.Path]:
    """Run directories under ``root`` with a checkpoint but no ``summary.json`` (not finished), newest first."""
    root = pathlib.Path(root)
    found = [p.parent.parent for p in root.rglob(f"{CKPT_DIR}/index.json")] if root.is_dir() else []
    found = [d for d in found if not (d / "summary.json").is_file() and (d / RUN_FILE).is_file()]
    return sorted(found, key=lambda d: (d / CKPT_DIR / "index.json").stat().st_mtime, reverse=True)


def describe(manifest: dict, out_dir) -> str:
    meta, sizes = manifest["meta"], manifest["sizes"]
    mib = 2**20
    rows = "; ".join(f"{path}: {b['kept']} of {b['rows']} rows" for path, b in manifest["buffers"].items())
    return (
        f"exported {meta['run_dir']} at env step {meta['checkpoint']['step']:,} to {out_dir}: "
        f"{len(manifest['parts'])} part(s) + {portable.MANIFEST}, {sizes['stored_bytes'] / mib:.2f} MiB "
        f"(orbax checkpoint {meta['orbax_bytes'] / mib:.1f} MiB, state {sizes['state_bytes'] / mib:.1f} MiB)"
        + (f"; replay kept {rows}" if rows else "")
    )


# --- import -------------------------------------------------------------------------------------------


def _first_difference(a: dict, b: dict):
    diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return diff[0] if diff else None


def _step_of(run_dir: pathlib.Path) -> int | None:
    try:
        index = json.loads((run_dir / CKPT_DIR / "index.json").read_text())
        return int(index["checkpoints"][index["latest"]]["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def exported_from(source) -> str:
    """The run directory an export was made from, as recorded (CliError when ``source`` is no export)."""
    try:
        return str(portable.read_manifest(source)["meta"]["run_dir"])
    except portable.PortableError as e:
        raise CliError(f"--from-checkpoint: {e}") from None
    except (KeyError, TypeError):
        raise CliError(f"--from-checkpoint: {source} is not an export of a run directory") from None


def export_step(source) -> int:
    """The env step of an export's checkpoint (0 when unreadable: the import then says why)."""
    try:
        return int(portable.read_manifest(source)["meta"]["checkpoint"]["step"])
    except (portable.PortableError, KeyError, TypeError, ValueError):
        return 0


def import_run(
    source, run_dir=None, *, fingerprint: dict | None = None, replace: bool = False, flag: str = "import"
) -> bool:
    """Writes the export ``source`` into ``run_dir`` (default: the one it was exported from); True when written,
    False when ``run_dir`` already holds the same run at the same or a later env step. ``fingerprint``: the run
    the caller is about to resume, which the export must be. ``replace``: whatever run ``run_dir`` holds goes.
    Every check (CliError, one line) comes before the first write."""
    from rdrl_jax.checkpoint import CheckpointDir

    source = pathlib.Path(source)
    try:
        manifest = portable.read_manifest(source)
    except portable.PortableError as e:
        raise CliError(f"{flag}: {e}") from None
    meta = manifest["meta"]
    run, entry = meta.get("run"), meta.get("checkpoint") or {}
    if not isinstance(run, dict) or "step" not in entry:
        raise CliError(f"{flag}: {source} is an export of a tree, not of a run directory (no run.json in it)")
    if fingerprint is not None:
        now = json.loads(json.dumps(fingerprint, default=str))
        k = _first_difference(run, now)
        if k is not None:
            raise CliError(
                f"{flag}: {source} is from a different run ({k}: {short_repr(run.get(k))} there, "
                f"{short_repr(now.get(k))} now)"
            )
    run_dir = pathlib.Path(run_dir if run_dir is not None else meta["run_dir"])
    step = int(entry["step"])
    if run_dir.exists() and not run_dir.is_dir():
        raise CliError(f"{flag}: {run_dir} exists and is not a directory")
    if (run_dir / RUN_FILE).is_file() and not replace:
        try:
            here = json.loads((run_dir / RUN_FILE).read_text())
        except ValueError:
            here = {}
        k = _first_difference(here, run)
        if k is not None:
            raise CliError(
                f"{flag}: {run_dir} holds another run ({k}: {short_repr(here.get(k))} there, "
                f"{short_repr(run.get(k))} in {source}); choose another run directory or replace it "
                "(--overwrite)"
            )
        have = _step_of(run_dir)
        if have is not None and have >= step:
            print(
                f"{run_dir} already holds this run at env step {have:,} (the export: {step:,}); nothing imported",
                flush=True,
            )
            return False
    try:
        tree, _ = portable.read(source)
    except portable.PortableError as e:
        raise CliError(f"{flag}: {e}") from None
    run_dir.mkdir(parents=True, exist_ok=True)
    clear_run(run_dir)
    (run_dir / RUN_FILE).write_text(json.dumps(run, indent=2, default=str))
    stretches = meta.get("stretches") or []
    (run_dir / STRETCHES).write_text("".join(line + "\n" for line in stretches))
    extra = {k: v for k, v in entry.items() if k not in ("name", "step", "metric")}
    CheckpointDir(run_dir / CKPT_DIR).save(step, tree, metric=entry.get("metric"), meta=extra)
    print(f"imported {source} into {run_dir} at env step {step:,} (exported from {meta['run_dir']})", flush=True)
    return True
