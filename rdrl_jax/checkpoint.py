"""Orbax checkpoints of whole pytrees, kept as "latest" and "best", and partial loading of network parameters.

Saving (``CheckpointDir``): every ``save`` writes a new ``step_<n>`` directory with orbax (which writes to a
temporary directory and renames it when complete), then atomically replaces ``index.json`` (write to a temporary
file, ``os.replace``) naming the latest and the best checkpoint, then deletes directories the index no longer
names. A crash at any moment leaves an index that names complete checkpoints only. Typed PRNG keys are stored as
their raw key data and re-wrapped on restore when a target is given.

Partial loading (``transplant``): copies a checkpoint's parameters into freshly initialised ones of a possibly
different architecture, leaf by leaf (leaves matched by their path in the parameter dict):

- same shape: the checkpoint's value;
- path missing in the checkpoint: the fresh value;
- ensemble axis (``ensemble=True``: axis 0 of every leaf, the stacked critics): critics 0..min(n_ckpt, n_new)-1
  come from the checkpoint, critics beyond n_ckpt keep their fresh initialisation (2 offline -> 5 online:
  critics 0 and 1 are the pretrained ones, 2..4 are new; 5 -> 2 keeps the first two);
- input axis of the first layer's kernel (``MLP_0/Dense_0/kernel``, axis -2) when the new network has extra
  inputs: the checkpoint's rows are copied, and the ``n_new - n_old`` new rows are inserted at ``insert_inputs_at``
  (default: at the end) with their fresh initialisation. The actor's input is the state, so CHEQ's lambda
  appended to the state is a new last row: the first n rows come from the checkpoint. A critic's input is
  [state, action], so for the critic the new rows go between the state and the action rows
  (``insert_inputs_at = n_old - action_size``, what ``pretrain.finetune_state`` passes): the action weights stay
  on the action inputs. (The reference code's ``safe_load`` copies the first n rows there too, which shifts the
  action weights by one input; we deliberately keep them aligned.)
- output axis of the last ``Dense_<i>`` layer (kernel axis -1 and bias): the first min(n_old, n_new) output
  units are copied (a wider or narrower output layer). The tanh-Gaussian actor's ``mean`` / ``log_std`` heads
  are separate layers (the reference's shape), so a deterministic actor no longer maps onto its mean head:
  ``pretrain.finetune_state`` refuses an actor whose checkpoint lacks any of the new actor's leaves;
- any other shape difference (hidden widths, depth) raises ``ValueError`` naming the leaf.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

INDEX = "index.json"


# --- typed PRNG keys <-> raw key data ------------------------------------------------------------


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _unkey(tree):
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _rekey(restored, target):
    return jax.tree.map(
        lambda r, t: jax.random.wrap_key_data(r, impl=jax.random.key_impl(t)) if _is_key(t) else r, restored, target
    )


def _abstract(target):
    def leaf(x):
        if isinstance(x, jax.ShapeDtypeStruct):  # already abstract (keeps its sharding, if any)
            return x
        x = jax.random.key_data(x) if _is_key(x) else x
        return jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype if not isinstance(x, jax.Array) else x.dtype)

    return jax.tree.map(leaf, target)


# --- zero-size arrays ---------------------------------------------------------------------------------
# Orbax refuses to save arrays with no elements, and an MJX Data holds some (``act`` of a model without
# actuator state is (0,), stacked (S, E, 0)). They are stored as a one-element placeholder and rebuilt from
# the target's shape on restore (a restore without a target gives the placeholder back).


PLACEHOLDER_SHAPE = (1,)


def _empty(x) -> bool:
    return math.prod(np.shape(x)) == 0


def _as_stored(abstract):
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(PLACEHOLDER_SHAPE, a.dtype) if _empty(a) else a, abstract)


def stored_abstract(target):
    """The shapes a tree is stored with: ``target``'s (abstract) leaves, zero-size ones as their placeholder."""
    return _as_stored(_abstract(target))


def _storable(tree):
    return jax.tree.map(lambda x: np.zeros(PLACEHOLDER_SHAPE, np.asarray(x).dtype) if _empty(x) else x, tree)


# --- single pytree save / restore ----------------------------------------------------------------


def save_tree(path, tree) -> None:
    """Saves a pytree to a new directory ``path`` (orbax; atomic rename when complete). ``path`` must not exist."""
    path = os.path.abspath(os.fspath(path))
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path, _storable(_unkey(jax.device_get(tree))))
    ckpt.wait_until_finished()
    ckpt.close()


def restore_tree(path, target=None):
    """Restores a pytree; with ``target`` (a tree of arrays or ShapeDtypeStructs) it has target's structure.

    Without a target the saved structure comes back as nested dicts of arrays (dataclass fields by name).
    """
    path = os.path.abspath(os.fspath(path))
    ckpt = ocp.StandardCheckpointer()
    try:
        if target is None:
            return ckpt.restore(path)
        abstract = _abstract(target)
        restored = ckpt.restore(path, _as_stored(abstract))
        restored = jax.tree.map(lambda r, a: np.zeros(a.shape, a.dtype) if _empty(a) else r, restored, abstract)
        return _rekey(restored, target)
    finally:
        ckpt.close()


# --- a directory of checkpoints with latest / best ---------------------------------------------------


class CheckpointDir:
    """``root/step_<n>`` checkpoints plus ``root/index.json``; keeps the latest and the best (by ``metric``, max)."""

    def __init__(self, root):
        self.root = os.path.abspath(os.fspath(root))

    def index(self) -> dict:
        p = os.path.join(self.root, INDEX)
        if not os.path.isfile(p):
            return {"latest": None, "best": None, "checkpoints": {}}
        with open(p) as f:
            return json.load(f)

    def _write_index(self, index: dict):
        fd, tmp = tempfile.mkstemp(dir=self.root, suffix=".json.tmp")
        with os.fdopen(fd, "w") as f:
            json.dump(index, f, indent=2)
        os.replace(tmp, os.path.join(self.root, INDEX))

    def save(self, step: int, tree, *, metric: float | None = None, meta: dict | None = None) -> dict:
        """Saves ``tree`` as checkpoint ``step``; it becomes latest, and best if ``metric`` beats the best so far."""
        os.makedirs(self.root, exist_ok=True)
        name = f"step_{int(step)}"
        path = os.path.join(self.root, name)
        if os.path.exists(path):
            shutil.rmtree(path)
        save_tree(path, tree)
        index = self.index()
        index["checkpoints"][name] = {
            "step": int(step),
            "metric": None if metric is None else float(metric),
            **(meta or {}),
        }
        index["latest"] = name
        best = index.get("best")
        best_metric = None if best is None else index["checkpoints"].get(best, {}).get("metric")
        if metric is not None and (best_metric is None or float(metric) > best_metric):
            index["best"] = name
        keep = {index["latest"], index["best"]} - {None}
        index["checkpoints"] = {k: v for k, v in index["checkpoints"].items() if k in keep}
        self._write_index(index)
        for entry in os.listdir(self.root):
            if re.fullmatch(r"step_\d+", entry) and entry not in keep:
                shutil.rmtree(os.path.join(self.root, entry), ignore_errors=True)
        return index

    def path(self, which: str = "latest") -> str:
        """The directory of ``"latest"``, ``"best"`` or ``"step_<n>"``."""
        index = self.index()
        name = index.get(which) if which in ("latest", "best") else which
        if name is None or name not in index["checkpoints"]:
            raise FileNotFoundError(f"{self.root}: no {which!r} checkpoint")
        return os.path.join(self.root, name)

    def restore(self, which: str = "latest", target=None):
        return restore_tree(self.path(which), target)

    def meta(self, which: str = "latest") -> dict:
        return self.index()["checkpoints"][os.path.basename(self.path(which))]


# --- partial loading ----------------------------------------------------------------------------


def _key_name(k) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def _lookup(tree, path):
    node = tree
    for k in path:
        name = _key_name(k)
        if isinstance(node, dict) and name in node:
            node = node[name]
        elif hasattr(node, name):
            node = getattr(node, name)
        else:
            return None
    return node


def _last_dense(fresh) -> str | None:
    """The name of the highest-numbered ``Dense_<i>`` inside ``MLP_0`` (the output layer)."""
    names = []
    for path, _ in jax.tree_util.tree_flatten_with_path(fresh)[0]:
        names += [_key_name(k) for k in path if re.fullmatch(r"Dense_\d+", _key_name(k))]
    return max(set(names), key=lambda s: int(s.split("_")[1])) if names else None


def transplant(fresh, loaded, *, ensemble: bool = False, insert_inputs_at: int | None = None):
    """Copies ``loaded`` parameters into the ``fresh`` ones by the rules in the module docstring.

    Args:
      fresh: freshly initialised parameters of the new network (defines the result's structure and shapes).
      loaded: the checkpoint's parameters (nested dicts, e.g. from ``restore_tree`` without a target).
      ensemble: axis 0 of every leaf is the critic-ensemble axis.
      insert_inputs_at: where extra first-layer input rows go (number of old inputs before them); None = end.
    """
    last = _last_dense(fresh)

    def leaf(path, new):
        old = _lookup(loaded, path)
        if old is None:
            return new
        old = jnp.asarray(old, new.dtype)
        if old.shape == new.shape:
            return old
        names = [_key_name(k) for k in path]
        where = "/".join(names)
        if old.ndim != new.ndim:
            raise ValueError(f"cannot load {where}: rank {old.ndim} in the checkpoint, {new.ndim} now")
        layer = names[-2] if len(names) >= 2 else ""
        is_kernel = names[-1] == "kernel"
        first_in = is_kernel and layer == "Dense_0"
        out_axis = new.ndim - 1 if layer == last and names[-1] in ("kernel", "bias") else None
        src = [slice(None)] * new.ndim
        dst = [slice(None)] * new.ndim
        pieces = None  # (dst, src) pairs for the input-row insertion
        for ax in range(new.ndim):
            n_old, n_new = old.shape[ax], new.shape[ax]
            if n_old == n_new:
                continue
            if ensemble and ax == 0:
                m = min(n_old, n_new)
                src[ax], dst[ax] = slice(0, m), slice(0, m)
            elif first_in and ax == new.ndim - 2 and n_new > n_old:
                p = n_old if insert_inputs_at is None else int(insert_inputs_at)
                if not 0 <= p <= n_old:
                    raise ValueError(f"insert_inputs_at={p} outside 0..{n_old} for {where}")
                k = n_new - n_old
                pieces = (ax, [(slice(0, p), slice(0, p)), (slice(p + k, n_new), slice(p, n_old))])
            elif out_axis is not None and ax == out_axis:
                m = min(n_old, n_new)
                src[ax], dst[ax] = slice(0, m), slice(0, m)
            else:
                raise ValueError(
                    f"cannot load {where}: shape {old.shape} in the checkpoint, {new.shape} now "
                    f"(only the ensemble size, extra inputs and output units may differ)"
                )
        out = new
        if pieces is None:
            return out.at[tuple(dst)].set(old[tuple(src)])
        ax, pairs = pieces
        for d, s in pairs:
            dd, ss = list(dst), list(src)
            dd[ax], ss[ax] = d, s
            out = out.at[tuple(dd)].set(old[tuple(ss)])
        return out

    return jax.tree_util.tree_map_with_path(leaf, fresh)


__all__ = ["save_tree", "restore_tree", "CheckpointDir", "transplant"]
