"""Seeds (and variants stacked along the seed axis) spread over every visible device.

Why ``shard_map`` rather than letting the compiler partition a jitted ``vmap``: every seed is independent, so
the ideal program is "each device runs the vmapped program on its own block of seeds" with no communication
at all. ``shard_map`` says exactly that: the per-device body is the unchanged seed-vmapped program of
``rdrl_jax.loop.make_programs`` on ``S / D`` seeds; the shared ``Clock`` is replicated. With automatic
partitioning the compiler could choose to all-gather a batched gather/scatter (the replay sampling) and
nothing would tell us.

Per-seed results equal a one-device run up to floating-point reassociation of batched matmuls (the same
tolerance as vmapped-vs-separate seeds in ``tests/test_train.py``); success flags agree exactly in the test.

Multi-host: after ``jax.distributed.initialize()`` on every host, ``jax.devices()`` lists all hosts' devices,
so ``seed_mesh()`` spans them and the same code runs; host-side reads go through :func:`to_host`, which
all-gathers non-addressable arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "seed"


class ShardingError(ValueError):
    """Seeds cannot be spread over the devices (the message is one line for the CLI)."""


def seed_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"seed"`` over ``devices`` (default: all visible devices, every host)."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devices), (AXIS,))


def check_divisible(num_seeds: int, mesh: Mesh) -> None:
    d = mesh.devices.size
    if num_seeds % d:
        raise ShardingError(
            f"{num_seeds} seeds (x stacked variants) do not divide over {d} devices; "
            f"use a multiple of {d} or limit devices (CUDA_VISIBLE_DEVICES)"
        )


def seed_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def shard_seeds(tree, mesh: Mesh):
    """Places every leaf of a seed-stacked pytree with its leading axis split over the mesh."""
    return jax.device_put(tree, seed_sharding(mesh))


def replicate(tree, mesh: Mesh):
    return jax.device_put(tree, replicated(mesh))


def to_host(tree):
    """numpy copies of a (possibly multi-host) pytree; non-addressable arrays are all-gathered first."""

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(one, tree)


@dataclasses.dataclass(frozen=True)
class ShardedPrograms:
    """``make_programs``' three programs, each run per device block of seeds under ``shard_map``.

    ``chunk(seeds, clock, n) -> (seeds, clock, metrics)``; ``evaluate(seeds, index) -> (success at the end [S],
    return [S], success once [S])`` (``Trainer.evaluate``'s tuple)
    (evaluation keys folded from each seed's key, as ``rdrl_jax.loop.eval_keys``); ``init(keys[, offline])``.
    ``chunk_program(n)`` is the jitted program ``chunk`` runs for ``n`` iterations (to ``.lower()`` it: the
    scaling benchmark reads its compiled HLO for collectives, of which there should be none).
    """

    mesh: Mesh
    init: Callable
    chunk: Callable
    evaluate: Callable
    chunk_program: Callable[[int], Any]


def make_sharded_programs(trainer, mesh: Mesh) -> ShardedPrograms:
    """Wraps ``rdrl_jax.loop.make_programs(trainer)`` so each device runs it on its own seeds."""
    from rdrl_jax.loop import compiler_options, eval_keys, make_programs

    init, chunk, evaluate = make_programs(trainer, top_level=False)
    opts = compiler_options(trainer.env)  # on the outer jits: nested ones may not carry compiler options
    init_opts = compiler_options(trainer.env, run_once=True)
    seed, rep = P(AXIS), P()

    def smap(f, in_specs, out_specs):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)

    chunk_cache: dict[int, Any] = {}
    # Donating the old state halves peak memory (buffers dominate it); CPU ignores donation with a warning.
    donate = () if jax.default_backend() == "cpu" else (0,)

    def chunk_program(n: int):
        if n not in chunk_cache:
            chunk_cache[n] = jax.jit(
                smap(lambda s, c: chunk(s, c, n), (seed, rep), (seed, rep, seed)),
                donate_argnums=donate,
                compiler_options=opts,
            )
        return chunk_cache[n]

    def chunk_n(seeds, clock, n: int):
        return chunk_program(n)(seeds, clock)

    eval_cache: dict[int, Any] = {}

    def evaluate_i(seeds, index: int):
        # ``train.eval_keys`` with the index as data, so one compile serves every evaluation.
        if "f" not in eval_cache:

            def body(s, i):
                return evaluate(s, eval_keys(s, i))

            # ``seed`` as a prefix spec: every output of the evaluation tuple is per seed.
            eval_cache["f"] = jax.jit(smap(body, (seed, rep), seed), compiler_options=opts)
        return eval_cache["f"](seeds, np.int32(index))

    def init_fn(keys, offline=None):
        if offline is None:
            return jax.jit(smap(lambda k: init(k), (seed,), seed), compiler_options=init_opts)(keys)
        return jax.jit(smap(lambda k, o: init(k, o), (seed, seed), seed), compiler_options=init_opts)(keys, offline)

    return ShardedPrograms(mesh, init_fn, chunk_n, evaluate_i, chunk_program)


def usable_devices(lanes: int, visible: int) -> int:
    """The most devices, at most ``visible``, that ``lanes`` divide over (1 always does): how many a stacked
    group of ``lanes`` seeds x variants is sharded over."""
    return max(d for d in range(1, visible + 1) if lanes % d == 0)
