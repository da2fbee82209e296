"""The training driver: restartable and device-sharded, around ``rdrl_jax.loop``'s programs.

The one driver: :func:`run` is what the CLI calls; :func:`train` is the same loop for library
callers and tests (no checkpoints, the final seeds returned). A run of a million env steps must survive being
killed, and its result must not depend on whether it was. So the whole run state lives in one pytree,
:class:`RunState` (the seed-stacked ``SeedState`` with its replay buffers, optimiser states and PRNG keys, the
shared ``Clock``, and the evaluation curves so far), and it is checkpointed at evaluation boundaries. Resuming
restores that pytree and continues the same sequence of jitted chunks, so a resumed run is bit-exact the run that
never stopped (on CPU; tested on PointReach). The schedule (:func:`schedule`): evaluation at 0 and every
``iterations_per_eval`` iterations, ``total_steps`` rounded up to whole intervals, evaluation keys folded from each
seed's run key (``train.eval_keys``).

Why checkpoints are safe against a kill mid-save: ``rdrl_jax.checkpoint.CheckpointDir`` writes each checkpoint
with orbax (temporary directory, renamed when complete) and then atomically replaces ``index.json``; a resume
reads only checkpoints the index names, newest first, and falls back to the next one if a restore fails.

File I/O here is limited to the checkpoint directory; logs, tables and progress bars are the callers' (the
``on_eval`` callback receives every evaluation as plain numpy).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rdrl_jax import sharding
from rdrl_jax.checkpoint import CheckpointDir, stored_abstract
from rdrl_jax.loop import Curves, Trainer


class CheckpointError(ValueError):
    """No usable checkpoint (missing, unreadable or made by a different run); one line for the CLI."""


@dataclasses.dataclass
class RunState:
    """Everything a run needs to continue. ``seeds``/``clock`` live on devices, the curves on the host.

    The curves have a fixed shape ([S, K] with K = evaluations of the whole run, NaN until recorded) so a
    checkpoint's structure is known before it is read.
    """

    seeds: Any  # SeedState stacked over seeds (and stacked variants)
    clock: Any  # loop.Clock
    evals: int  # evaluations recorded so far
    env_step: np.ndarray  # [K] int32
    success: np.ndarray  # [S, K] float32, success at the end of the rollout (the paper's metric)
    ret: np.ndarray  # [S, K] float32
    success_once: np.ndarray | None = None  # [S, K] float32, success at any step of the rollout (recorded too)

    def curves(self) -> Curves:
        k = self.evals
        once = None if self.success_once is None else jnp.asarray(self.success_once[:, :k])
        return Curves(
            jnp.asarray(self.env_step[:k]),
            jnp.asarray(self.success[:, :k]),
            jnp.asarray(self.ret[:, :k]),
            jnp.asarray(sharding.to_host(self.seeds.diverged)),
            once,
        )


@dataclasses.dataclass
class EvalRecord:
    """One evaluation as the callbacks see it (numpy; per seed)."""

    index: int  # 0 = before training
    env_step: int
    total_steps: int  # the scheduled end (rounded up to whole intervals)
    success: np.ndarray  # [S]
    ret: np.ndarray  # [S]
    diverged: np.ndarray  # [S] bool
    metrics: dict | None  # last update's metrics per seed (None at index 0 and until the first update)
    seconds: float  # wall time of the chunk before this evaluation (0 at index 0 / right after a resume)
    env_steps_in_chunk: int  # per seed
    updates_in_chunk: int  # per seed
    checkpointed: bool = False
    success_once: np.ndarray | None = None  # [S] success at any step of the rollout (``success`` is at the end)


def schedule(trainer: Trainer, total_steps: int) -> tuple[int, int, int]:
    """(iterations per evaluation, number of chunks, scheduled total steps): ``total_steps`` rounded up to whole
    evaluation intervals (``schedule_of`` the trainer's config)."""
    return schedule_of(trainer.config, total_steps)


def schedule_of(config, total_steps: int) -> tuple[int, int, int]:
    """``schedule`` from a TrainConfig alone, without building a trainer (``rdrl plan``'s estimates)."""
    n = config.iterations_per_eval
    chunks = -(-int(total_steps) // (n * config.steps_per_iteration))
    return n, chunks, chunks * n * config.steps_per_iteration


def updates_between(
    first_end: int, last_end: int, learning_starts: int, steps_per_iteration: int, updates_per_iteration: int
) -> int:
    """Gradient steps per seed of the iterations that end at env steps ``first_end``, ``first_end +
    steps_per_iteration``, ... up to ``last_end``: each one ending at E >= ``learning_starts`` runs its burst of
    ``updates_per_iteration`` (``Trainer.iteration``). The one count of updates: a run's (:func:`updates_until`,
    ``rdrl plan``'s estimates), a chunk's (:func:`updates_in_chunk`) and residual RL's burn-in
    (``hybrid.sac.burn_in_updates``)."""
    if learning_starts > first_end:  # the first iteration that learns
        first_end += -(-(learning_starts - first_end) // steps_per_iteration) * steps_per_iteration
    return max(0, (last_end - first_end) // steps_per_iteration + 1) * updates_per_iteration


def updates_until(config, env_step: int) -> int:
    """Gradient steps per seed of a run (TrainConfig ``config``) whose iterations end at or before ``env_step``."""
    return updates_between(
        config.steps_per_iteration,
        env_step,
        config.learning_starts,
        config.steps_per_iteration,
        config.updates_per_iteration,
    )


def updates_in_chunk(
    end_step: int, iterations: int, steps_per_iteration: int, learning_starts: int, updates_per_iteration: int
) -> int:
    """Gradient steps per seed in a chunk of ``iterations`` that ends at env step ``end_step``.

    An iteration ending at env step E runs its update burst iff E >= ``learning_starts`` (``Trainer.iteration``),
    so a chunk before learning starts updates nothing and its metrics are the NaN placeholders of
    ``Trainer.skip_learning``: the driver reports them as None (nothing to log, no 0/0 scalars).
    """
    return updates_between(
        end_step - (iterations - 1) * steps_per_iteration,
        end_step,
        learning_starts,
        steps_per_iteration,
        updates_per_iteration,
    )


# --- checkpoint pytree <-> RunState ------------------------------------------------------------------


def _is_key_dtype(dtype) -> bool:
    return jnp.issubdtype(dtype, jax.dtypes.prng_key)


def _unkey(tree):
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key_dtype(x.dtype) else x, tree)


def _abstract_unkeyed(abstract_seeds):
    """ShapeDtypeStructs of the seed state with typed keys replaced by their raw key data."""
    return jax.eval_shape(_unkey, abstract_seeds)


def _to_tree(state: RunState) -> dict:
    return {
        "seeds": _unkey(state.seeds),
        "clock": state.clock,
        "evals": np.int32(state.evals),
        "env_step": state.env_step,
        "success": state.success,
        "ret": state.ret,
        "success_once": state.success_once,
    }


def abstract_seeds(trainer: Trainer, seed_keys, offline=None):
    """The seed-stacked ``SeedState``'s shapes and dtypes without computing it (the resume target)."""
    init = jax.vmap(trainer.init_seed)
    return jax.eval_shape(init, seed_keys) if offline is None else jax.eval_shape(init, seed_keys, offline)


def restore(root, trainer: Trainer, abstract, total_steps: int, key_impl=None) -> tuple[RunState, str]:
    """The newest checkpoint under ``root`` that restores into ``abstract`` (a seed-state shape tree).

    Tries the index's checkpoints newest first and warns about each one it skips; raises CheckpointError
    when none is usable. Returns (RunState on the host, checkpoint name).
    """
    ckpt = CheckpointDir(root)
    index = ckpt.index()
    names = sorted(index.get("checkpoints", {}), key=lambda n: -index["checkpoints"][n]["step"])
    if not names:
        raise CheckpointError(f"no checkpoint in {ckpt.root} (nothing to resume)")
    _, k, _ = schedule(trainer, total_steps)
    s = int(jax.tree.leaves(abstract)[0].shape[0])
    target = {
        "seeds": _abstract_unkeyed(abstract),
        "clock": jax.eval_shape(trainer.init_clock),
        "evals": jax.ShapeDtypeStruct((), jnp.int32),
        "env_step": jax.ShapeDtypeStruct((k + 1,), jnp.int32),
        "success": jax.ShapeDtypeStruct((s, k + 1), jnp.float32),
        "ret": jax.ShapeDtypeStruct((s, k + 1), jnp.float32),
        "success_once": jax.ShapeDtypeStruct((s, k + 1), jnp.float32),
    }
    problems = []
    want = _signature(stored_abstract(target))  # as saved: zero-size leaves as their placeholder
    for name in names:
        try:
            have = _signature(_saved_shapes(ckpt.path(name)))
            if have != want:
                diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))[0]
                raise CheckpointError(
                    f"made by a different run ({diff}: {have.get(diff)} saved, {want.get(diff)} expected)"
                )
            tree = ckpt.restore(name, target)
        except Exception as e:  # any failure means "not this one"; the next is tried
            problems.append(f"{name}: {str(e).splitlines()[0][:200] if str(e) else type(e).__name__}")
            warnings.warn(
                f"checkpoint {name} in {ckpt.root} does not restore ({problems[-1]}); trying an older one", stacklevel=2
            )
            continue
        seeds = jax.tree.map(
            lambda r, t: jax.random.wrap_key_data(r, impl=key_impl) if _is_key_dtype(t.dtype) else np.asarray(r),
            tree["seeds"],
            abstract,
        )
        state = RunState(
            seeds=seeds,
            clock=jax.tree.map(jnp.asarray, tree["clock"]),
            evals=int(tree["evals"]),
            env_step=np.asarray(tree["env_step"]),
            success=np.asarray(tree["success"]),
            ret=np.asarray(tree["ret"]),
            success_once=np.asarray(tree["success_once"]),
        )
        return state, name
    raise CheckpointError(f"no checkpoint in {ckpt.root} restores for this run ({'; '.join(problems)})")


_PROGRAMS: dict = {}


def _programs(trainer: Trainer, mesh) -> sharding.ShardedPrograms:
    """One set of jitted programs per (trainer object, mesh): a resume in the same process compiles nothing."""
    key = (id(trainer), mesh)
    if key not in _PROGRAMS or _PROGRAMS[key][0] is not trainer:
        _PROGRAMS[key] = (trainer, sharding.make_sharded_programs(trainer, mesh))
    return _PROGRAMS[key][1]


def _saved_shapes(path):
    """The checkpoint's own tree of array metadata (shape, dtype), read without loading arrays."""
    import orbax.checkpoint as ocp

    ckpt = ocp.StandardCheckpointer()
    try:
        meta = ckpt.metadata(path)
    finally:
        ckpt.close()
    meta = getattr(meta, "item_metadata", meta)
    return getattr(meta, "tree", meta)


def _signature(tree) -> dict:
    """{leaf path: (shape, dtype)}: orbax reads a target of another shape without complaint, so we compare."""
    from rdrl_jax.checkpoint import _key_name

    return {
        "/".join(_key_name(k) for k in path): (tuple(x.shape), str(np.dtype(x.dtype)))
        for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]
    }


# --- the driver ---------------------------------------------------------------------------------


def run(
    trainer: Trainer,
    seed_keys,
    total_steps: int,
    *,
    initial=None,
    offline=None,
    resume: RunState | None = None,
    mesh=None,
    checkpoints=None,
    checkpoint_every: int = 1,
    checkpoint_meta: dict | None = None,
    on_eval: Callable[[EvalRecord], None] | None = None,
) -> tuple[RunState, Curves]:
    """Runs (or continues) every seed to ``total_steps``, evaluating and checkpointing on the way.

    Args:
      seed_keys: [S] PRNG keys (S divisible by the mesh's devices).
      initial: optional seed-stacked SeedState to start from (pretrained variants); else ``init(seed_keys[, offline])``.
      resume: a RunState from :func:`restore`; ``initial``/``offline`` are then ignored.
      mesh: a ``sharding.seed_mesh()``; default: all visible devices.
      checkpoints: a directory (``CheckpointDir`` root) or None for no checkpoints.
      checkpoint_every: evaluations between checkpoints (the first and the last evaluation are always saved).
      on_eval: callback per evaluation (also the one at step 0 of a fresh run; not repeated on resume).
    Returns:
      (final RunState, Curves).
    """
    mesh = sharding.seed_mesh() if mesh is None else mesh
    num_seeds = int(jnp.shape(seed_keys)[0])
    sharding.check_divisible(num_seeds, mesh)
    progs = _programs(trainer, mesh)
    n, chunks, scheduled = schedule(trainer, total_steps)
    cfg = trainer.config
    ckpt = CheckpointDir(checkpoints) if checkpoints is not None else None

    def save(state: RunState, force=False) -> bool:
        if ckpt is None or not (force or state.evals == chunks + 1 or (state.evals - 1) % checkpoint_every == 0):
            return False
        k = state.evals - 1
        ok = ~np.asarray(sharding.to_host(state.seeds.diverged))
        metric = float(np.mean(state.success[ok, k])) if ok.any() else float("-inf")
        ckpt.save(
            int(state.env_step[k]),
            _to_tree(state),
            metric=metric,
            meta={"evals": state.evals, **(checkpoint_meta or {})},
        )
        return True

    def evaluate(state: RunState, metrics, seconds, steps_in_chunk) -> EvalRecord:
        k = state.evals
        end = int(state.clock.env_step)
        updates = (
            updates_in_chunk(end, n, cfg.steps_per_iteration, cfg.learning_starts, cfg.updates_per_iteration)
            if steps_in_chunk
            else 0
        )
        if end < cfg.learning_starts:  # the chunk's last iteration did not update: its metrics are placeholders
            metrics = None
        succ, ret, once = sharding.to_host(progs.evaluate(state.seeds, k))
        state.env_step[k] = int(state.clock.env_step)
        state.success[:, k], state.ret[:, k], state.success_once[:, k] = succ, ret, once
        state.evals = k + 1
        return EvalRecord(
            index=k,
            env_step=int(state.clock.env_step),
            total_steps=scheduled,
            success=succ,
            ret=ret,
            diverged=np.asarray(sharding.to_host(state.seeds.diverged)),
            metrics=None if metrics is None else sharding.to_host(metrics),
            seconds=seconds,
            env_steps_in_chunk=steps_in_chunk,
            updates_in_chunk=updates,
            success_once=once,
        )

    def emit(record, state):
        record.checkpointed = save(state)
        if on_eval is not None:
            on_eval(record)

    if resume is not None:
        state = resume
        if state.success.shape != (num_seeds, chunks + 1):
            raise CheckpointError(
                f"checkpoint holds {state.success.shape[0]} seeds x {state.success.shape[1]} "
                f"evaluations, this run has {num_seeds} x {chunks + 1}"
            )
        state.seeds = sharding.shard_seeds(state.seeds, mesh)
        state.clock = sharding.replicate(state.clock, mesh)
    else:
        keys = sharding.shard_seeds(seed_keys, mesh)
        if initial is not None:
            seeds = sharding.shard_seeds(initial, mesh)
        else:
            seeds = progs.init(keys) if offline is None else progs.init(keys, sharding.shard_seeds(offline, mesh))
        state = RunState(
            seeds=seeds,
            clock=sharding.replicate(trainer.init_clock(), mesh),
            evals=0,
            env_step=np.zeros((chunks + 1,), np.int32),
            success=np.full((num_seeds, chunks + 1), np.nan, np.float32),
            ret=np.full((num_seeds, chunks + 1), np.nan, np.float32),
            success_once=np.full((num_seeds, chunks + 1), np.nan, np.float32),
        )
        emit(evaluate(state, None, 0.0, 0), state)

    while state.evals < chunks + 1:
        t0 = time.perf_counter()
        seeds, clock, metrics = progs.chunk(state.seeds, state.clock, n)
        jax.block_until_ready(seeds)
        state.seeds, state.clock = seeds, clock
        emit(evaluate(state, metrics, time.perf_counter() - t0, n * cfg.steps_per_iteration), state)
    return state, state.curves()


def train(trainer: Trainer, seed_keys, total_steps: int, offline=None, progress=None, initial=None, mesh=None):
    """:func:`run` without checkpoints, returning the final seeds: (SeedState stacked over seeds, Clock, Curves).

    Args:
      seed_keys: [S] PRNG keys, one per seed (``jax.random.split(jax.random.key(s0), S)`` or others).
      offline: optional EpisodeBuffer stacked over seeds ([S, ...]).
      progress: optional callable(env_step, scheduled total steps, success [S]) after each evaluation.
      initial: optional SeedState stacked over seeds to start from instead of ``init(seed_keys[, offline])``
        (e.g. with pretrained parameters or a rollout-filled offline buffer); the clock starts at 0.
      mesh: as :func:`run` (default: every visible device).
    The schedule rounds ``total_steps`` up to a whole number of evaluation intervals.
    """
    on_eval = None if progress is None else (lambda r: progress(r.env_step, r.total_steps, r.success))
    state, curves = run(trainer, seed_keys, total_steps, initial=initial, offline=offline, mesh=mesh, on_eval=on_eval)
    return state.seeds, state.clock, curves


__all__ = [
    "RunState",
    "EvalRecord",
    "CheckpointError",
    "schedule",
    "updates_in_chunk",
    "abstract_seeds",
    "restore",
    "run",
    "train",
]
