"""Seed-updates per second of the SAC update in the paper's shapes, vmapped over 1, 8 and 32 seeds.

Shapes: obs 42, action 8 (Panda PickCube), MLP 256x3 with LayerNorm + Mish, slices of h = 3.
  * ``sac``:     batch 1024 slices, 2 critics (UTD 1 schedule)
  * ``prefill``: batch 1024 online + 1024 offline slices, 5 critics (RLPD-style prefill)
  * ``naive``:   batch 1024 one-step transitions (h = 1), 5 critics: the issue's "naive flax SAC" reference
One "update" is a full SAC gradient step: critic, actor and temperature steps plus the Polyak update.
FLOPs per update are the matmul FLOPs of one seed's update, counted exactly from its jaxpr
(``matmul_flops``: 2 M N K per ``dot_general``, what the TF32 peak is about); achieved TFLOP/s = FLOPs x
seed-updates/s.  XLA's own cost analysis is recorded beside it (``xla_flops_per_update``) but not used: on
the H100 (jax 0.11.2) it fell from 12.9 to 4.7 GFLOP per seed between 1 and 32 vmapped seeds, although the
per-seed work is the same (on the CPU it stays at 13.0). Appends one JSON record per configuration to
``benchmarks/results/update_throughput.json``.

The memory floor: ``matmul_io_bytes`` counts the bytes the update's matmuls read and write, each operand
once. Any implementation that keeps activations in device memory between layers moves at least that, so
FLOPs / (those bytes / HBM bandwidth) bounds its TFLOP/s (``matmul_io_floor_tflops``, with the datasheet
bandwidth). For the paper's shapes in float32 that bound is ~31 % of the H100's TF32 peak: above it lies
only cross-layer fusion (activations kept on chip) or narrower activations (``mish-bf16``).

Hidden-layer variants (``--bodies``) measure what each piece of the paper's layer costs: ``mish`` (the
default: Linear -> LayerNorm -> Mish in float32), ``relu``, ``mish-noln`` (no LayerNorm), ``relu-noln``,
``mish-bf16`` (hidden layers computed in bfloat16, parameters and outputs float32), ``mish-fused``
(``rdrl_jax.layers``' recomputing LayerNorm + Mish op instead of flax's LayerNorm and autodiff; 27 % slower
on an H100), ``mish-pallas`` (each MLP as fused Pallas kernels, ``rdrl_jax.kernels.fused_mlp``). ``--profile`` adds a
per-kernel breakdown of one traced call (``benchmarks.kernel_profile``) to each record. ``--parts critic actor``
times the critic step or the actor + temperature step alone (a coarser breakdown that needs no profiler).

Usage:
  JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 python -m benchmarks.update_throughput [--seeds 1 8 32]
      [--bodies mish relu mish-bf16] [--parts update critic actor] [--profile]
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import pathlib
import re
import statistics
import time

import jax
import jax.numpy as jnp

from benchmarks import kernel_profile
from benchmarks.records import append
from rdrl_jax import defaults
from rdrl_jax.agents import SAC, SACConfig
from rdrl_jax.networks import ACTIVATIONS, Body
from rdrl_jax.types import Slices

RESULTS = pathlib.Path(__file__).parent / "results" / "update_throughput.json"
# What one timed "update" is: the whole SAC step, or only its critic or actor (+ temperature) half.
PARTS = {"update": "update", "critic": "critic_step", "actor": "actor_step"}
SHAPES = {
    "sac": dict(batch=defaults.BATCH_SIZE, critics=defaults.NUM_CRITICS, horizon=defaults.HORIZON),
    # prefill: an offline batch beside every online one, the prefill rule's ensemble
    "prefill": dict(
        batch=defaults.BATCH_SIZE + defaults.PREFILL_BATCH, critics=defaults.PREFILL_CRITICS, horizon=defaults.HORIZON
    ),
    # the scale reference given for a naive flax SAC update (one-step transitions, 5 critics, batch
    # 1024, 6,359 seed-updates/s at 32 seeds on the H100); run it with --bodies relu-noln to compare
    "naive": dict(batch=1024, critics=5, horizon=1),
}
FLOPS_BASIS = "matmul FLOPs of one seed's update from its jaxpr (benchmarks.update_throughput.matmul_flops)"
# Dense (no sparsity) TF32 tensor-core peaks, for the fraction-of-peak column.
TF32_PEAK_TFLOPS = {"H100 SXM": 494.7, "H100 PCIe": 378.0, "H100": 494.7, "H200": 494.7}


def parse_body(spec: str) -> Body:
    """``activation[-noln][-bf16][-fused][-pallas]`` -> Body, e.g. ``relu-noln``, ``mish-bf16`` or ``mish-pallas``."""
    act, *flags = spec.split("-")
    if act not in ACTIVATIONS or not set(flags) <= {"noln", "bf16", "fused", "pallas"}:
        raise argparse.ArgumentTypeError(
            f"bad body {spec!r}: want ACTIVATION[-noln][-bf16][-fused][-pallas] with "
            f"ACTIVATION one of {', '.join(ACTIVATIONS)}"
        )
    body = Body(
        act,
        "noln" not in flags,
        "bfloat16" if "bf16" in flags else "float32",
        "fused" in flags,
        "pallas" if "pallas" in flags else "xla",
    )
    try:
        return body.check()
    except ValueError as e:  # e.g. relu-pallas: the kernel is the paper's layer only
        raise argparse.ArgumentTypeError(f"bad body {spec!r}: {e}") from None


# Datasheet HBM bandwidths (TB/s), for the matmul-I/O memory floor.
HBM_TB_PER_S = {"H100 SXM": 3.35, "H100 PCIe": 2.0, "H100": 3.35, "H200": 4.8}


def peak_for(device, table=TF32_PEAK_TFLOPS) -> float | None:
    kind = getattr(device, "device_kind", "")
    for name, peak in table.items():
        if name.replace(" ", "").lower() in kind.replace(" ", "").lower():
            return peak
    return None


def io_floor_tflops(flops: float, io_bytes: float, tb_per_s: float | None) -> float | None:
    """The TFLOP/s an update could reach if it moved only its matmuls' operands and outputs at ``tb_per_s``
    (and its matmuls ran at any speed): FLOPs over the time those bytes take."""
    return round(flops / (io_bytes / (tb_per_s * 1e12)) / 1e12, 1) if tb_per_s else None


def matmul_flops(fn, *args) -> int:
    """Matmul FLOPs of ``fn(*args)``: 2 x (output size) x (contracted size) summed over every ``dot_general``
    of its jaxpr, nested calls included, ``scan`` bodies times their length (``while`` bodies and ``cond``
    branches count once, the largest branch)."""
    return _jaxpr_matmuls(jax.make_jaxpr(fn)(*args).jaxpr)[0]


def matmul_io_bytes(fn, *args) -> int:
    """Bytes the matmuls of ``fn(*args)`` read and write if each reads its two operands once and writes its
    output once (same counting rules as ``matmul_flops``).  A memory floor: an implementation that keeps
    every activation between matmuls in device memory, with all the elementwise work (LayerNorm, Mish,
    their gradients, the losses) fused into the matmuls' prologues and epilogues, moves at least this."""
    return _jaxpr_matmuls(jax.make_jaxpr(fn)(*args).jaxpr)[1]


def _jaxpr_matmuls(jaxpr) -> tuple[int, int]:
    """(FLOPs, operand + output bytes) of the ``dot_general``s of ``jaxpr``."""
    from jax.extend import core

    def sub(p):
        if isinstance(p, core.ClosedJaxpr):
            return [p.jaxpr]
        if isinstance(p, core.Jaxpr):
            return [p]
        if isinstance(p, (tuple, list)):
            return [j for q in p for j in sub(q)]
        return []

    def nbytes(aval):
        return math.prod(aval.shape) * aval.dtype.itemsize

    flops = io = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            (contract, _), _ = eqn.params["dimension_numbers"]
            lhs, rhs, out = eqn.invars[0].aval, eqn.invars[1].aval, eqn.outvars[0].aval
            flops += 2 * math.prod(out.shape) * math.prod(lhs.shape[i] for i in contract)
            io += nbytes(lhs) + nbytes(rhs) + nbytes(out)
            continue
        inner = [_jaxpr_matmuls(j) for p in eqn.params.values() for j in sub(p)]
        if not inner:
            continue
        if eqn.primitive.name == "cond":
            f, b = max(inner)
        elif eqn.primitive.name == "scan":
            f, b = (eqn.params["length"] * sum(x[i] for x in inner) for i in (0, 1))
        else:
            f, b = (sum(x[i] for x in inner) for i in (0, 1))
        flops, io = flops + f, io + b
    return flops, io


def launches(hlo_text: str) -> int:
    """Kernels one call of an optimised HLO module launches, roughly: its fusion and custom-call (cuBLAS,
    cuDNN) instructions.  At small batches hundreds of launches per update can cost more than the matmuls."""
    return len(re.findall(r"= [^=]*? (?:fusion|custom-call)\(", hlo_text))


def random_batch(key, batch, horizon=3, obs=42, act=8) -> Slices:
    k = jax.random.split(key, 4)
    return Slices(
        jax.random.normal(k[0], (batch, horizon + 1, obs)),
        jax.random.uniform(k[1], (batch, horizon, act), minval=-1, maxval=1),
        jax.random.normal(k[2], (batch, horizon)),
        jax.random.normal(k[3], (batch, horizon)),
    )


def measure(
    shape: str,
    seeds: int,
    steps_per_call: int,
    repeats: int,
    body: Body = Body(),
    profile: bool = False,
    dump_hlo: pathlib.Path | None = None,
    part: str = "update",
) -> dict:
    spec = SHAPES[shape]
    config = SACConfig(
        num_critics=spec["critics"],
        batch_size=spec["batch"],
        horizon=spec["horizon"],
        activation=body.activation,
        layer_norm=body.layer_norm,
        compute_dtype=body.dtype,
        fused_layer_norm=body.fused,
        mlp_kernel=body.kernel,
    )
    agent = SAC.build(config, 42, 8, -jnp.ones(8), jnp.ones(8))
    keys = jax.random.split(jax.random.key(0), seeds)
    states = jax.jit(jax.vmap(agent.init))(keys)
    batches = jax.jit(jax.vmap(lambda k: random_batch(k, spec["batch"], spec["horizon"])))(keys)
    step = getattr(agent, PARTS[part])

    def loss_of(aux):  # one scalar per seed to block on and check for finiteness
        return jax.tree.leaves(aux)[0]

    one = jax.jit(jax.vmap(step))
    compiled_one = one.lower(states, batches, keys).compile()
    kernels = launches(compiled_one.as_text())
    if dump_hlo is not None:  # the optimised HLO of one update, to read the fusions offline
        dump_hlo.mkdir(parents=True, exist_ok=True)
        suffix = "" if part == "update" else f"-{part}"
        (dump_hlo / f"{shape}-{body_label(body)}-{seeds}{suffix}.hlo.txt").write_text(compiled_one.as_text())
    xla = compiled_one.cost_analysis()
    xla = xla[0] if isinstance(xla, (list, tuple)) else xla
    xla_flops = float(xla.get("flops", float("nan"))) / seeds
    first = jax.tree.map(lambda x: x[0], (states, batches, keys))
    flops = float(matmul_flops(step, *first))
    io_bytes = float(matmul_io_bytes(step, *first))

    def many(states, batches, key):
        # The same batch each step: this measures the update, not the sampler.
        def body(s, k):
            s, aux = jax.vmap(step)(s, batches, jax.random.split(k, seeds))
            return s, loss_of(aux)

        return jax.lax.scan(body, states, jax.random.split(key, steps_per_call))

    t0 = time.perf_counter()
    many = jax.jit(many, donate_argnums=0).lower(states, batches, jax.random.key(1)).compile()
    states, loss = many(states, batches, jax.random.key(1))
    jax.block_until_ready(loss)
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        states, loss = many(states, batches, jax.random.key(2 + r))
        jax.block_until_ready(loss)
        times.append(time.perf_counter() - t0)
    dt = statistics.median(times)
    updates_per_s = seeds * steps_per_call / dt
    device = jax.devices()[0]
    peak = peak_for(device)
    tflops = flops * updates_per_s / 1e12
    hbm = peak_for(device, HBM_TB_PER_S)
    floor = io_floor_tflops(flops, io_bytes, hbm)
    breakdown = None
    if profile:
        breakdown = kernel_profile.profile(many, (states, batches, jax.random.key(99)), 2, steps_per_call)
    return {
        "benchmark": "update_throughput",
        "shape": shape,
        "part": part,
        "seeds": seeds,
        "batch_slices": spec["batch"],
        "horizon": spec["horizon"],
        "critics": spec["critics"],
        "obs": 42,
        "act": 8,
        "hidden": [256, 256, 256],
        "body": body_label(body),
        "activation": body.activation,
        "layer_norm": body.layer_norm,
        "compute_dtype": body.dtype,
        "fused_layer_norm": body.fused,
        "mlp_kernel": body.kernel,
        "seed_updates_per_s": round(updates_per_s, 1),
        "flops_per_update": flops,
        "flops_basis": FLOPS_BASIS,
        "xla_flops_per_update": xla_flops,
        "kernels_per_update": kernels,
        "matmul_io_bytes_per_update": io_bytes,
        "achieved_matmul_io_tb_per_s": round(io_bytes * updates_per_s / 1e12, 3),
        "hbm_tb_per_s_datasheet": hbm,
        "matmul_io_floor_tflops": floor,
        "matmul_io_floor_fraction_of_tf32_peak": round(floor / peak, 4) if floor and peak else None,
        "achieved_tflops": round(tflops, 2),
        "fraction_of_tf32_peak": round(tflops / peak, 4) if peak else None,
        "tf32_peak_tflops": peak,
        "median_s_per_call": dt,
        "updates_per_call": steps_per_call,
        "repeats": repeats,
        "compile_plus_first_call_s": round(compile_s, 2),
        "device": f"{device.platform}:{device.device_kind}",
        "matmul_precision": os.environ.get(
            "JAX_DEFAULT_MATMUL_PRECISION", str(jax.config.jax_default_matmul_precision)
        ),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax": jax.__version__,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "final_loss_finite": bool(jnp.all(jnp.isfinite(loss))),
        **({"profile": breakdown} if breakdown is not None else {}),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8, 32])
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    p.add_argument("--steps-per-call", type=int, default=50)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument(
        "--bodies",
        type=parse_body,
        nargs="+",
        default=[Body()],
        metavar="BODY",
        help="hidden-layer variants: ACTIVATION[-noln][-bf16][-fused][-pallas] (default: mish)",
    )
    p.add_argument(
        "--parts",
        nargs="+",
        default=["update"],
        choices=list(PARTS),
        help="time the whole update or only its critic / actor step (a breakdown without a profiler)",
    )
    p.add_argument("--profile", action="store_true", help="add a per-kernel breakdown of one traced call")
    p.add_argument("--dump-hlo", type=pathlib.Path, metavar="DIR", help="write each update's optimised HLO here")
    p.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = p.parse_args(argv)
    records = []
    for shape in args.shapes:
        for body in args.bodies:
            for part in args.parts:
                for s in args.seeds:
                    records.append(
                        report(
                            measure(
                                shape, s, args.steps_per_call, args.repeats, body, args.profile, args.dump_hlo, part
                            )
                        )
                    )
                    append(records[-1:], args.out)  # at once: a job cut off by its lease keeps what it measured
    return records


def body_label(body: Body) -> str:
    """The ``--bodies`` spelling of ``body`` (inverse of ``parse_body``)."""
    return (
        body.activation
        + ("" if body.layer_norm else "-noln")
        + ("-bf16" if body.dtype == "bfloat16" else "")
        + ("-fused" if body.fused else "")
        + ("-pallas" if body.kernel == "pallas" else "")
    )


def report(rec: dict) -> dict:
    print(
        f"{rec['shape']:8s} {rec['body']:14s} {rec['part']:6s} seeds={rec['seeds']:3d} "
        f"{rec['seed_updates_per_s']:>10,.0f} seed-updates/s "
        f"{rec['achieved_tflops']:7.2f} TFLOP/s  frac={rec['fraction_of_tf32_peak']}  "
        f"{rec['flops_per_update'] / 1e9:.2f} GFLOP/update  {rec['kernels_per_update']} kernels",
        flush=True,
    )
    if rec.get("profile"):
        print(kernel_profile.format_profile(rec["profile"]), flush=True)
    return rec


if __name__ == "__main__":
    main()
