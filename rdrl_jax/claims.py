"""Exclusive claims on shared work by processes of one host: a small JSON file created with ``O_EXCL``.

Workers that share a directory (one per GPU on a host: ``lab/gpu/host_queue.sh``) claim a piece of work before
doing it, so no two do the same: a study's arm group (``experiments/arm_group.py``), one pretraining in the
pretraining store (``rdrl_jax.pretrain_store``). A claim names its host and pid; one made on this host by a process
that no longer runs is *stale* and is taken over; another host's claim cannot be checked from here and is left.
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import socket


def try_claim(path: pathlib.Path) -> bool:
    """Creates the claim file ``path`` for this process; False if a live process (or another host) holds it."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if not stale(path):
                return False
            path.unlink(missing_ok=True)  # the holder is gone: take it over (once)
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(
                {
                    "host": socket.gethostname(),
                    "pid": os.getpid(),
                    "devices": os.environ.get("CUDA_VISIBLE_DEVICES"),
                    "since": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                },
                f,
            )
        return True
    return False


def release(path: pathlib.Path) -> None:
    """Deletes the claim file ``path`` if this process holds it (leaves another holder's alone)."""
    path = pathlib.Path(path)
    try:
        if json.loads(path.read_text()).get("pid") == os.getpid():
            path.unlink()
    except (OSError, ValueError):
        pass


def stale(path: pathlib.Path) -> bool:
    """A claim made on this host by a process that no longer runs (or an unreadable one: a half-written file)."""
    try:
        info = json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError):
        return True
    if info.get("host") != socket.gethostname():
        return False  # another machine's process: it cannot be checked from here
    try:
        os.kill(int(info["pid"]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, KeyError, ValueError, TypeError):
        return False
    return False
