"""A run's whole state as a few compressed files, small enough to copy off a machine that is lent for minutes.

Why: a GPU machine can be taken back in the middle of a job, and only a few small files come back from it (8
files of at most 16 MiB, 64 MiB in all, no deeper than two folders). A run's orbax checkpoint is a tree of a dozen
or more files four folders deep. Its arrays are zstd-compressed, so the never-written rows of the replay ring
cost little on disk (the state of one PushCube-Panda seed holds 94 MiB, 87 of them the 500,000-transition ring),
but the directory cannot come back as it is, and nothing could continue a run from a copy of it elsewhere. This
format keeps what the state needs, bit for bit, and nothing else:

- **Replay rows that are filled.** In every ``EpisodeBuffer`` of the tree (a dict with its seven fields) the
  trailing rows that are all zero bits in every row-indexed field (obs, action, reward, mc_return, length) are
  dropped, for all lanes at once. A ring fills rows 0, 1, ... in order and only wraps when every row holds an
  episode (``replay.add_episodes``), so what is dropped is the rows never written (and at most a written row
  that happens to be all zeros); they are zeros in a fresh buffer too, so re-creating them as zeros gives the
  same bits, whatever ``insert`` and ``count`` say (both are kept as they are). Sampling with the same key then
  draws the same slices.
- **Compact dtypes where exact.** An integer array is stored in the narrowest integer dtype that holds its
  values, a float array as float16 when every element survives the round trip bit for bit (zeros, small
  integers); everything else keeps its dtype. A leaf whose lanes (axis 0) are all the same bits (the offline
  demo buffer, the hyperparameters) is stored once.
- **Compression.** Each leaf's bytes are shuffled (byte k of every element together, as blosc's shuffle filter:
  the exponent bytes of floats then compress) and deflated (zlib level 6), in blocks of 4 MiB compressed on
  several threads. On the replay rows of PushCube-Panda (the SAC expert's 744 episodes) that is 3.99 MB for the
  5.31 MB of observations in 0.56 s; lzma would save 5 % more in 8 times as long, and XOR-ing each step with the
  one before 2 %, so neither is used.

Measured for PushCube-Panda at 40k env steps (744 of the ring's 10,000 rows filled, per seed, with the expert's
episodes; weights, optimiser moments and the MJX state filled with noise, as trained weights compress like noise):
a SAC seed part 10.4 MiB in one part (orbax: 11.5 MiB in 14 files), a prefill + BC part (5 critics, the offline
ring) 17.4 MiB in 2 parts (orbax 18.9 MiB), a whole 3-seed arm 31.2 MiB (SAC) and 52.0 MiB (prefill + BC, its
offline rings made different per seed: real ones are the same and stored once) (orbax 33.8 and 56.1 MiB); writing
took 2.5-7.4 s and reading 0.5-1.2 s on 2 busy CPU cores.

Layout of an export directory: ``manifest.json`` (format, the caller's ``meta``, the tree's structure, every
leaf's shape, dtype, encoding, place in the stream and CRC-32, and the parts with their sizes and SHA-256) and
``data-000.bin``, ``data-001.bin``, ...: one byte stream cut into parts of at most ``part_bytes`` (default
15 MiB). Reading checks every part's SHA-256 and every leaf's CRC-32. The directory is written beside its
destination and renamed into place when complete.

The tree is what ``rdrl_jax.checkpoint.restore_tree`` gives without a target: nested dicts and lists of arrays,
with None for empty subtrees; :func:`read` gives the same structure back, which ``checkpoint.save_tree`` stores
as the same checkpoint (same leaf paths, shapes and dtypes). ``experiments.checkpoint`` uses it for whole run
directories (``rdrl checkpoint export`` / ``import``, ``rdrl train --from-checkpoint``).
"""

from __future__ import annotations

import concurrent.futures
import datetime
import hashlib
import json
import os
import pathlib
import shutil
import uuid
import zlib

import numpy as np

FORMAT = "rdrl-portable-checkpoint/1"
MANIFEST = "manifest.json"
PART_BYTES = 15 * 2**20  # under the 16 MiB a file that comes back from a lent machine
BLOCK_BYTES = 4 * 2**20
LEVEL = 6
BUFFER_FIELDS = frozenset({"obs", "action", "reward", "mc_return", "length", "insert", "count"})
ROW_FIELDS = ("obs", "action", "reward", "mc_return", "length")


class PortableError(ValueError):
    """An export that cannot be written (too large) or read (missing, corrupt, another format); one line."""


# --- the tree's structure --------------------------------------------------------------------------------


def _flatten(tree, leaves: list):
    """A JSON description of ``tree``'s containers; its arrays are appended to ``leaves``."""
    if tree is None:
        return None
    if isinstance(tree, dict):
        return {"dict": {str(k): _flatten(v, leaves) for k, v in tree.items()}}
    if isinstance(tree, (list, tuple)):
        return {"list": [_flatten(v, leaves) for v in tree]}
    leaves.append(np.asarray(tree))
    return {"leaf": len(leaves) - 1}


def _unflatten(spec, leaves: list):
    if spec is None:
        return None
    if "dict" in spec:
        return {k: _unflatten(v, leaves) for k, v in spec["dict"].items()}
    if "list" in spec:
        return [_unflatten(v, leaves) for v in spec["list"]]
    return leaves[spec["leaf"]]


def _buffers(spec, path=()):
    """(path, {field: leaf index}) of every EpisodeBuffer-shaped dict in the structure."""
    if not isinstance(spec, dict):
        return
    if "dict" in spec:
        fields = spec["dict"]
        if BUFFER_FIELDS <= set(fields) and all(
            isinstance(fields[f], dict) and "leaf" in fields[f] for f in BUFFER_FIELDS
        ):
            yield "/".join(path), {f: fields[f]["leaf"] for f in BUFFER_FIELDS}
            return
        for k, v in fields.items():
            yield from _buffers(v, path + (k,))
    elif "list" in spec:
        for i, v in enumerate(spec["list"]):
            yield from _buffers(v, path + (str(i),))


# --- exact encodings -----------------------------------------------------------------------------------


def _bits(x: np.ndarray) -> np.ndarray:
    """The array's raw bits as unsigned integers (so -0.0 and NaN payloads count as set bits)."""
    if x.dtype == bool:
        return x.view(np.uint8)
    return x.view({1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}[x.dtype.itemsize])


def filled_rows(leaves: list, fields: dict) -> tuple[int, int]:
    """(rows kept, rows) of a buffer: rows from the first all-zero one (in every row field, every lane) on go."""
    lead = np.ndim(leaves[fields["insert"]])  # the lane axes before the row axis
    rows = leaves[fields["obs"]].shape[lead]
    used = np.zeros(rows, bool)
    for f in ROW_FIELDS:
        x = _bits(leaves[fields[f]])
        axes = tuple(a for a in range(x.ndim) if a != lead)
        used |= np.any(x != 0, axis=axes) if axes else x != 0
    nz = np.nonzero(used)[0]
    return (int(nz[-1]) + 1 if len(nz) else 0), rows


def _crc(x: np.ndarray) -> int:
    return zlib.crc32(_bits(np.ascontiguousarray(x)).data)


def _narrow(x: np.ndarray) -> np.ndarray:
    """``x`` in a smaller dtype that gives back the same bits, or ``x`` itself."""
    if x.size == 0:
        return x
    if np.issubdtype(x.dtype, np.integer) and x.dtype.itemsize > 1:
        lo, hi = int(x.min()), int(x.max())
        for t in (np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32):
            if np.dtype(t).itemsize < x.dtype.itemsize and np.iinfo(t).min <= lo and hi <= np.iinfo(t).max:
                return x.astype(t)
        return x
    if x.dtype in (np.float32, np.float64):
        for t in (np.float16, np.float32):
            if np.dtype(t).itemsize < x.dtype.itemsize:
                with np.errstate(over="ignore", invalid="ignore"):
                    y = x.astype(t)
                if np.array_equal(_bits(y.astype(x.dtype)), _bits(x)):
                    return y
    return x


def _same_lanes(x: np.ndarray) -> bool:
    if x.ndim == 0 or x.shape[0] < 2 or x.size == 0:
        return False
    b = _bits(x)
    return bool(np.all(b == b[:1]))


def _shuffle(b: bytes, itemsize: int) -> bytes:
    if itemsize == 1:
        return b
    return np.frombuffer(b, np.uint8).reshape(-1, itemsize).T.tobytes()


def _unshuffle(b: bytes, itemsize: int) -> bytes:
    if itemsize == 1:
        return b
    return np.frombuffer(b, np.uint8).reshape(itemsize, -1).T.tobytes()


def _dtype(name: str) -> np.dtype:
    try:
        return np.dtype(name)
    except TypeError:  # bfloat16 & co.
        import ml_dtypes

        return np.dtype(getattr(ml_dtypes, name))


# --- write / read ----------------------------------------------------------------------------------------


def write(
    tree,
    out_dir,
    meta: dict | None = None,
    *,
    part_bytes: int = PART_BYTES,
    max_bytes: int | None = None,
    threads: int | None = None,
) -> dict:
    """Writes ``tree`` (nested dicts / lists / None / arrays) to the export directory ``out_dir``; returns the
    manifest. ``out_dir`` must be absent, empty or an earlier export (replaced). ``max_bytes``: refuse (before
    anything is written) when the parts would add up to more, with a PortableError saying how much they are."""
    out_dir = pathlib.Path(out_dir)
    leaves: list = []
    structure = _flatten(tree, leaves)
    kept, rows_of = {}, {}
    for path, fields in _buffers(structure):
        n, rows = filled_rows(leaves, fields)
        lead = np.ndim(leaves[fields["insert"]])
        kept[path] = {
            "rows": rows,
            "kept": n,
            "count": np.asarray(leaves[fields["count"]]).ravel().tolist(),
            "insert": np.asarray(leaves[fields["insert"]]).ravel().tolist(),
        }
        for f in ROW_FIELDS:
            rows_of[fields[f]] = (lead, n)

    def prepare(i):
        x = leaves[i]
        entry = {"shape": list(x.shape), "dtype": str(x.dtype), "crc32": _crc(x)}
        if i in rows_of:
            axis, n = rows_of[i]
            x = x[(slice(None),) * axis + (slice(0, n),)]
            entry["rows"] = {"axis": axis, "kept": n}
        if _same_lanes(x):
            x = x[:1]
            entry["same_lanes"] = True
        y = _narrow(x)
        entry["stored_dtype"] = str(y.dtype)
        return entry, memoryview(_shuffle(np.ascontiguousarray(y).tobytes(), y.dtype.itemsize)), x.nbytes

    with concurrent.futures.ThreadPoolExecutor(threads or min(16, os.cpu_count() or 1)) as pool:
        prepared = list(pool.map(prepare, range(len(leaves))))
        # blocks of every leaf compress in parallel (zlib releases the GIL)
        jobs = [
            (i, raw[k : k + BLOCK_BYTES])
            for i, (_, raw, _) in enumerate(prepared)
            for k in range(0, len(raw), BLOCK_BYTES)
        ]
        blocks = list(pool.map(lambda job: zlib.compress(job[1], LEVEL), jobs))
    entries = [entry for entry, _, _ in prepared]
    kept_bytes = int(sum(n for _, _, n in prepared))
    for entry in entries:
        entry["blocks"] = []
    offset, stream = 0, []
    for (i, _), b in zip(jobs, blocks):
        entries[i]["blocks"].append([offset, len(b)])
        stream.append(b)
        offset += len(b)
    total = offset
    if max_bytes is not None and total > max_bytes:
        raise PortableError(
            f"the export does not fit: {total / 2**20:.1f} MiB of compressed state, over the limit "
            f"of {max_bytes / 2**20:.1f} MiB (nothing written)"
        )
    data = b"".join(stream)
    del stream, blocks, prepared
    parts = [data[k : k + part_bytes] for k in range(0, len(data), part_bytes)] or [b""]
    manifest = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "meta": meta or {},
        "sizes": {"state_bytes": int(sum(x.nbytes for x in leaves)), "kept_bytes": kept_bytes, "stored_bytes": total},
        "buffers": kept,
        "structure": structure,
        "leaves": entries,
        "parts": [
            {"name": f"data-{k:03d}.bin", "bytes": len(p), "sha256": hashlib.sha256(p).hexdigest()}
            for k, p in enumerate(parts)
        ],
    }
    _check_destination(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    tmp.mkdir()  # (not tempfile.mkdtemp: its mode 0700 would stay with the export)
    try:
        for p, spec in zip(parts, manifest["parts"]):
            (tmp / spec["name"]).write_bytes(p)
        (tmp / MANIFEST).write_text(_dump(manifest))
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _dump(manifest: dict) -> str:
    """The manifest as JSON: what a person reads indented, the structure and the leaves one line each."""
    machine = {k: manifest[k] for k in ("structure", "leaves")}
    head = json.dumps({k: v for k, v in manifest.items() if k not in machine}, indent=1, default=str)
    tail = ",\n".join(f'"{k}": {json.dumps(v, separators=(",", ":"))}' for k, v in machine.items())
    return head[:-2] + ",\n" + tail + "\n}\n"


def _check_destination(out_dir: pathlib.Path) -> None:
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise PortableError(f"{out_dir} exists and is not a directory")
    if any(out_dir.iterdir()) and not (out_dir / MANIFEST).is_file():
        raise PortableError(f"{out_dir} is neither empty nor an earlier export (no {MANIFEST}); choose another")


def read_manifest(in_dir) -> dict:
    """The export's manifest, checked for its format and its parts' presence and sizes (not their contents)."""
    in_dir = pathlib.Path(in_dir)
    try:
        manifest = json.loads((in_dir / MANIFEST).read_text())
    except FileNotFoundError:
        raise PortableError(f"{in_dir}: no {MANIFEST} (not a checkpoint export)") from None
    except (OSError, ValueError) as e:
        raise PortableError(f"{in_dir / MANIFEST} is unreadable ({e.__class__.__name__})") from None
    if manifest.get("format") != FORMAT:
        raise PortableError(f"{in_dir}: format {manifest.get('format')!r}, this code reads {FORMAT!r}")
    for part in manifest["parts"]:
        p = in_dir / part["name"]
        if not p.is_file():
            raise PortableError(f"{in_dir}: part {part['name']} is missing ({len(manifest['parts'])} parts)")
        if p.stat().st_size != part["bytes"]:
            raise PortableError(
                f"{in_dir}: part {part['name']} has {p.stat().st_size} bytes, the manifest says "
                f"{part['bytes']} (a copy cut short?)"
            )
    return manifest


def read(in_dir, threads: int | None = None) -> tuple[object, dict]:
    """(tree, manifest) of an export; PortableError when a part is missing or corrupt."""
    in_dir = pathlib.Path(in_dir)
    manifest = read_manifest(in_dir)
    chunks = []
    for part in manifest["parts"]:
        b = (in_dir / part["name"]).read_bytes()
        if hashlib.sha256(b).hexdigest() != part["sha256"]:
            raise PortableError(f"{in_dir}: part {part['name']} is corrupt (its SHA-256 is not the manifest's)")
        chunks.append(b)
    data = memoryview(b"".join(chunks))

    def decode(entry):
        raw = b"".join(zlib.decompress(data[o : o + n]) for o, n in entry["blocks"])
        stored = _dtype(entry["stored_dtype"])
        y = np.frombuffer(_unshuffle(raw, stored.itemsize), stored)
        dtype, shape = _dtype(entry["dtype"]), tuple(entry["shape"])
        kept = list(shape)
        if "rows" in entry:
            kept[entry["rows"]["axis"]] = entry["rows"]["kept"]
        if entry.get("same_lanes"):
            y = np.broadcast_to(y.reshape([1] + kept[1:]), kept)
        x = y.reshape(kept).astype(dtype)
        if "rows" in entry:
            full = np.zeros(shape, dtype)
            full[(slice(None),) * entry["rows"]["axis"] + (slice(0, entry["rows"]["kept"]),)] = x
            x = full
        if _crc(x) != entry["crc32"]:
            raise PortableError(f"{in_dir}: a leaf of shape {shape} does not decode to its CRC-32")
        return x

    with concurrent.futures.ThreadPoolExecutor(threads or min(16, os.cpu_count() or 1)) as pool:
        leaves = list(pool.map(decode, manifest["leaves"]))
    return _unflatten(manifest["structure"], leaves), manifest


__all__ = ["FORMAT", "MANIFEST", "PART_BYTES", "PortableError", "write", "read", "read_manifest", "filled_rows"]
