"""Pretraining results kept on disk and reused by every run that asks for the same pretraining.

Why: strategy B pretrains offline before the online phase, and most arms of the paper's grid repeat a pretraining
another arm already ran (every ``*-bc-*`` variant of a setting pretrains the same Gaussian BC actor on the same
demos with the same seeds). Within one job ``variants.prepare`` shares them through an in-memory dict; this store
shares them across jobs, processes and restarts on one machine: ``rdrl train`` / ``rdrl sweep --pretrain-store
DIR`` and every study arm (``rdrl arm`` uses ``<runs>/pretrained``).

An entry is keyed by a *fingerprint* of everything its result depends on: the method and its arguments, the
dataset's arrays, the seeds' keys, the env (its class, sizes, physics options and MuJoCo model bytes), the source
of ``rdrl_jax`` and ``envs`` and the platform (jax version, backend, device kind, matmul precision, XLA flags). Same
fingerprint, same bits: the project's determinism (same seed, same result on the same device) makes a loaded
entry equal to a recomputed one, which ``tests/test_pretrain_store.py`` checks. Any change to the code or the
inputs gives a new fingerprint, so a stale entry is never used; old entries are left for the user to delete.

Layout: ``<root>/<digest>/`` is a ``pretrain.save_pretrained`` directory (``selected/``, ``final/``, ``meta.json``
with the fingerprint), written under a temporary name and renamed when complete, so a reader never sees half an
entry. Workers of one host (one per GPU) that need the same entry at once do not both compute it: the first
*claims* it (``<digest>.claim``, ``rdrl_jax.claims``) and the others wait for it, or take over if it dies.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import os
import pathlib
import shutil
import socket
import time
from collections.abc import Callable

import jax
import numpy as np

from rdrl_jax import checkpoint, claims
from rdrl_jax import pretrain as pt

FORMAT = 1
_PACKAGES = ("rdrl_jax", "envs")
_SKIP = ("validation",)  # envs/validation: ManiSkill comparison tools, never on a training path


def digest(tree) -> str:
    """sha256 over a pytree's leaves (shape, dtype and bytes; typed PRNG keys by their key data)."""
    h = hashlib.sha256()
    for x in jax.tree.leaves(checkpoint._unkey(tree)):  # typed keys as their raw data, as checkpoints store them
        a = np.ascontiguousarray(np.asarray(x))
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


@functools.cache
def code_digest() -> str:
    """sha256 of the Python source of the packages a pretraining runs (``rdrl_jax``, ``envs`` but its validation)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root)
            if any(part in _SKIP for part in rel.parts):
                continue
            h.update(str(rel).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def env_fingerprint(env) -> dict:
    """What identifies an env's dynamics: class, sizes, options and, for MuJoCo envs, the model's bytes."""
    fp = {
        "class": f"{type(env).__module__}.{type(env).__qualname__}",
        "observation_size": int(env.observation_size),
        "action_size": int(env.action_size),
        "episode_length": getattr(env, "episode_length", None),
        "physics": repr(getattr(env, "physics", None)),
        "robot": getattr(getattr(env, "robot", None), "name", None),
    }
    model = getattr(env, "mj_model", None)
    if model is not None:
        import mujoco

        buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        fp["model"] = hashlib.sha256(buf.tobytes()).hexdigest()
    return fp


def platform() -> dict:
    """The numerics' context: one device kind's results are not another's (nor another precision's)."""
    dev = jax.devices()[0]
    return {
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "device_kind": dev.device_kind,
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def fingerprint(method: str, env, dataset, seed_keys, steps: int, kwargs: dict) -> dict:
    """Everything ``pretrain.pretrain(method, env, dataset, seed_keys, steps, **kwargs)`` depends on."""
    return {
        "format": FORMAT,
        "method": method,
        "steps": int(steps),
        "kwargs": {k: (list(v) if isinstance(v, tuple) else v) for k, v in sorted(kwargs.items())},
        "dataset": digest(dataset),
        "seeds": int(np.shape(seed_keys)[0]),
        "seed_keys": digest(seed_keys),
        "env": env_fingerprint(env),
        "code": code_digest(),
        "platform": platform(),
    }


def key_of(fp: dict) -> str:
    return hashlib.sha256(json.dumps(fp, sort_keys=True, default=str).encode()).hexdigest()[:24]


class PretrainStore:
    """A directory of pretraining results (see the module docstring).

    Args:
      root: the directory (created when needed).
      log: optional callable(str) told of every hit, miss and wait.
      poll_s / wait_s: how often and how long to wait for an entry another live process has claimed; after
        ``wait_s`` this process computes it itself (the result is the same; only time is lost).
    """

    def __init__(
        self, root, *, log: Callable[[str], None] | None = None, poll_s: float = 5.0, wait_s: float = 4 * 3600.0
    ):
        self.root = pathlib.Path(root)
        self.log = log or (lambda msg: None)
        self.poll_s, self.wait_s = float(poll_s), float(wait_s)

    def entry(self, fp: dict) -> pathlib.Path:
        return self.root / key_of(fp)

    def load(self, fp: dict, template):
        """The stored result for ``fp`` with ``template``'s structure (a ``pretrain.result_template``), or None."""
        path = self.entry(fp)
        if not (path / "meta.json").exists():
            return None
        meta = json.loads((path / "meta.json").read_text())
        if meta.get("fingerprint") != json.loads(json.dumps(fp, default=str)):
            raise RuntimeError(
                f"pretraining store entry {path} holds another fingerprint (a digest collision or a "
                "hand-edited entry): delete it"
            )
        arrays = {
            k: np.asarray(meta[k], np.asarray(getattr(template, k)).dtype)
            for k in ("eval_step", "eval_return", "eval_success", "selected_step", "selected_return", "diverged")
        }
        return pt.PretrainResult(
            final=checkpoint.restore_tree(path / "final", template.final),
            selected=checkpoint.restore_tree(path / "selected", template.selected),
            method=template.method,
            **{k: jax.numpy.asarray(v) for k, v in arrays.items()},
        )

    def save(self, fp: dict, result) -> pathlib.Path:
        """Writes ``result`` as the entry of ``fp`` (atomically; an entry already there is kept)."""
        path = self.entry(fp)
        tmp = path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        pt.save_pretrained(
            tmp,
            result,
            {
                "fingerprint": fp,
                "host": socket.gethostname(),
                "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            },
        )
        try:
            os.rename(tmp, path)
        except OSError:  # another process finished the same entry first: same bits, keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
        return path

    def get_or_run(self, fp: dict, run: Callable, template: Callable):
        """The stored result of ``fp``; else ``run()``'s, stored. ``template()`` makes the restore target."""
        path, claim = self.entry(fp), self.root / f"{key_of(fp)}.claim"
        label = f"pretraining {fp['method']} ({fp['steps']:,} steps, {fp['seeds']} seeds)"
        deadline = time.monotonic() + self.wait_s
        waited = False
        template = functools.cache(template)  # compiles the agent's init once, and only if an entry is there
        while True:
            found = self.load(fp, template()) if (path / "meta.json").exists() else None
            if found is not None:
                self.log(f"{label}: loaded from the pretraining store, {path}")
                return found
            if claims.try_claim(claim):
                break
            if time.monotonic() > deadline:
                self.log(
                    f"{label}: still claimed by another process after {self.wait_s:.0f} s ({claim}); computing it here"
                )
                break
            if not waited:
                self.log(f"{label}: another process is computing it ({claim}); waiting")
                waited = True
            time.sleep(self.poll_s)
        try:
            self.log(f"{label}: not in the pretraining store; computing it for {path}")
            result = run()
            self.save(fp, result)
            return result
        finally:
            claims.release(claim)
