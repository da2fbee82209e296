"""Seeds over several GPUs of one host: one sweep group on 1, 2, 4, 8 devices, its scaling measured.

A sweep group is one program over ``lanes`` = stacked variants x seeds (``rdrl sweep``): 8 variants of one
program x 3 seeds = 24 lanes. Their differences are data, so the group's cost is that of ``lanes`` lanes of any
one of its variants, which is what this benchmark builds. For each device count D it shards the lanes over the
first D devices exactly as ``rdrl train`` / ``rdrl sweep`` do (``rdrl_jax.sharding``: every device runs the
seed-vmapped program on its own block of lanes), fills the replay rings past ``learning_starts`` and times
whole training chunks (env steps, replay, updates: ``ShardedPrograms.chunk``, the driver's program).

What is recorded, per D (one JSON record each, appended as measured, so a job cut off keeps what it timed):
  * seed-updates/s and env-steps/s of the whole group and per device;
  * ``efficiency``: rate(D) / (D x rate(1)) for the same group, the number to hold at >= 0.9;
  * ``efficiency_same_load``: rate(D) / (D x rate of ONE device running lanes/D lanes), measured in the same
    run (``--load-baseline``). Seeds are independent, so a D-device group can only lose to D one-device runs
    of its blocks through the host (launches, transfers) or the interconnect; the first number also carries
    the per-device rate's fall with fewer lanes (a GPU is not saturated by 3 lanes of the SAC shape), which
    is a property of the group size, not of the sharding. The two together say which it is;
  * ``collectives``: the communication ops in the compiled chunk program (all-reduce, all-gather, ...): seeds
    are independent, so the count should be 0 on every D; anything else would be NCCL traffic.

Usage (on a GPU host; NVLink multicast off, as ``lab/gpu/gpu_scaling.sh`` sets it):
  JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 python -m benchmarks.scaling --task PickCube --robot panda \\
      --variant demos-prefill-none-none --lanes 24 --devices 1 2 4 8
Appends records to ``benchmarks/results/scaling.json``; ``rdrl plan --devices D`` reads the efficiencies.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import re
import statistics
import time

import jax
import numpy as np

from benchmarks.records import add_trainer_args, append, trainer_overrides
from rdrl_jax import sharding, variants

RESULTS = pathlib.Path(__file__).parent / "results" / "scaling.json"
# HLO op names that move data between devices (XLA's spellings, with their async -start forms).
COLLECTIVE_OPS = (
    "all-reduce",
    "all-gather",
    "reduce-scatter",
    "all-to-all",
    "collective-permute",
    "collective-broadcast",
    "send",
    "recv",
)
_OP = re.compile(r"=\s*[^=]*?\b(" + "|".join(re.escape(o) for o in COLLECTIVE_OPS) + r")(?:-start)?\(")


def count_collectives(hlo_text: str) -> dict[str, int]:
    """{op: count} of the cross-device ops in a compiled module's HLO text (empty when there are none)."""
    counts: dict[str, int] = {}
    for m in _OP.finditer(hlo_text):
        counts[m.group(1)] = counts.get(m.group(1), 0) + 1
    return counts


def build(task: str, robot: str, variant: str, **overrides):
    """(trainer, variant config) as ``rdrl train`` builds them for ``variant`` on ``task``-``robot``."""
    import envs

    env = envs.make(task, robot)
    config = variants.make_config(variant, **overrides)
    return variants.build(config, env), config


def start_state(trainer, config, lanes: int, mesh):
    """Initial seed states for ``lanes`` lanes sharded over ``mesh`` (a random offline ring when the variant
    reads one: its contents do not change the cost), and the replicated clock."""
    from benchmarks.loop_throughput import random_offline

    keys = sharding.shard_seeds(jax.random.split(jax.random.key(0), lanes), mesh)
    progs = sharding.make_sharded_programs(trainer, mesh)
    if config.variant.source == "none":
        seeds = progs.init(keys)
    else:
        offline = random_offline(trainer, lanes, config.offline_capacity, jax.random.key(1))
        seeds = progs.init(keys, sharding.shard_seeds(offline, mesh))
    return progs, seeds, sharding.replicate(trainer.init_clock(), mesh)


def measure(trainer, config, lanes: int, devices: int, iterations: int, repeats: int) -> dict:
    """One timed configuration: ``lanes`` lanes over the first ``devices`` visible devices."""
    visible = jax.devices()
    if devices > len(visible):
        raise ValueError(f"{devices} devices asked for, {len(visible)} visible")
    mesh = sharding.seed_mesh(visible[:devices])
    sharding.check_divisible(lanes, mesh)
    cfg = trainer.config
    t0 = time.perf_counter()
    progs, seeds, clock = start_state(trainer, config, lanes, mesh)
    compiled = progs.chunk_program(iterations).lower(seeds, clock).compile()
    collectives = count_collectives(compiled.as_text())
    compile_s = time.perf_counter() - t0
    # Fill the rings past learning_starts with the timed program itself, then one call more so updates run.
    t0 = time.perf_counter()
    fill_calls = -(-cfg.learning_starts // (cfg.steps_per_iteration * iterations)) + 1
    for _ in range(fill_calls):
        seeds, clock, _ = compiled(seeds, clock)
    jax.block_until_ready(seeds)
    fill_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        seeds, clock, metrics = compiled(seeds, clock)
        jax.block_until_ready((seeds, metrics))
        times.append(time.perf_counter() - t0)
    dt = statistics.median(times)
    finite = bool(np.all(np.isfinite(np.asarray(jax.tree.leaves(sharding.to_host(metrics))[0]))))
    updates = lanes * cfg.updates_per_iteration * iterations / dt
    env_steps = lanes * cfg.steps_per_iteration * iterations / dt
    return {
        "devices": devices,
        "lanes": lanes,
        "lanes_per_device": lanes // devices,
        "seed_updates_per_s": round(updates, 1),
        "env_steps_per_s": round(env_steps, 1),
        "seed_updates_per_s_per_device": round(updates / devices, 1),
        "env_steps_per_s_per_device": round(env_steps / devices, 1),
        "median_s_per_call": round(dt, 5),
        "iterations_per_call": iterations,
        "repeats": repeats,
        "compile_s": round(compile_s, 2),
        "fill_s": round(fill_s, 2),
        "collectives": collectives,
        "metrics_finite": finite,
        "device_names": [str(d) for d in mesh.devices.flat],
    }


def run(
    task: str,
    robot: str,
    variant: str,
    lanes: int,
    device_counts: list[int],
    iterations: int,
    repeats: int,
    load_baseline: bool = True,
    out: pathlib.Path | None = RESULTS,
    **overrides,
) -> list[dict]:
    """Times the group on every count in ``device_counts``; appends each record to ``out`` at once.

    Order: 1 device, then the largest count, then the others downwards, so that a job cut off by its lease has
    the two ends of the curve first (each configuration compiles its own program: ~1 min on a GPU)."""
    counts = [1] + sorted(set(device_counts) - {1}, reverse=True)
    visible = len(jax.devices())
    if max(counts) > visible:
        raise ValueError(f"--devices {max(counts)}: only {visible} device(s) visible")
    for d in counts:
        if lanes % d:
            raise ValueError(
                f"{lanes} lanes do not divide over {d} devices; pick --lanes as a multiple of "
                f"{np.lcm.reduce(np.asarray(counts))}"
            )
    trainer, config = build(task, robot, variant, **overrides)
    dev = jax.devices()[0]
    common = {
        "benchmark": "scaling",
        "task": task,
        "robot": robot,
        "variant": variant,
        "critics": config.agent.num_critics,
        "utd": config.train.utd,
        "batch_slices": config.agent.batch_size + (config.offline_batch if config.prefill else 0),
        "device": f"{dev.platform}:{dev.device_kind}",
        "visible_devices": visible,
        "jax": jax.__version__,
        "matmul_precision": os.environ.get(
            "JAX_DEFAULT_MATMUL_PRECISION", str(jax.config.jax_default_matmul_precision or "default")
        ),
        "nccl_nvls_enable": os.environ.get("NCCL_NVLS_ENABLE"),
        "run_id": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    records, one_device = [], {}  # one_device: lanes -> seed-updates/s of ONE device running that many lanes

    def keep(rec):
        rec = {**common, **rec, "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
        if out is not None:
            append([rec], out)
        records.append(rec)
        print(
            f"{variant} lanes={rec['lanes']:>3} devices={rec['devices']}: {rec['seed_updates_per_s']:>10,.0f} "
            f"seed-updates/s, {rec['env_steps_per_s']:>10,.0f} env-steps/s"
            + (f", efficiency {rec['efficiency']:.3f}" if "efficiency" in rec else "")
            + (f", same-load {rec['efficiency_same_load']:.3f}" if "efficiency_same_load" in rec else "")
            + f", collectives {rec['collectives'] or 0}",
            flush=True,
        )

    for d in counts:
        per = lanes // d
        if d > 1 and load_baseline and per not in one_device:
            base = measure(trainer, config, per, 1, iterations, repeats)
            one_device[per] = base["seed_updates_per_s"]
            keep({**base, "role": "same-load baseline"})
        rec = measure(trainer, config, lanes, d, iterations, repeats)
        if d == 1:
            one_device[lanes] = rec["seed_updates_per_s"]
        rec["efficiency"] = round(rec["seed_updates_per_s"] / (d * one_device[lanes]), 4)
        if per in one_device and d > 1:
            rec["efficiency_same_load"] = round(rec["seed_updates_per_s"] / (d * one_device[per]), 4)
        keep({**rec, "role": "group"})
    return records


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="PickCube", help="task name (as rdrl train --task)")
    p.add_argument("--robot", default="panda", help="robot name (as rdrl train --robot)")
    p.add_argument(
        "--variant",
        default="demos-prefill-none-none",
        help="the group's program, by one of its variants (its shape: critics, UTD, batch)",
    )
    p.add_argument("--lanes", type=int, default=24, help="stacked variants x seeds of the group (default 8 x 3)")
    p.add_argument(
        "--devices",
        type=int,
        nargs="+",
        default=None,
        help="device counts to time (default: 1, 2, 4, ... up to every visible device)",
    )
    p.add_argument("--iterations", type=int, default=10, help="training iterations per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per configuration (the median is kept)")
    p.add_argument(
        "--no-load-baseline",
        dest="load_baseline",
        action="store_false",
        help="skip the one-device runs at lanes / D lanes (efficiency_same_load)",
    )
    p.add_argument("--num-envs", type=int, default=16, help="training envs per lane (the paper's 16)")
    add_trainer_args(p)
    p.add_argument("--out", type=pathlib.Path, default=RESULTS, help="JSON file the records are appended to")
    args = p.parse_args(argv)
    if args.lanes < 1 or args.iterations < 1 or args.repeats < 1:
        p.error("--lanes, --iterations and --repeats must be positive")
    if args.variant not in variants.list_variants():
        p.error(f"unknown variant {args.variant!r} (rdrl variants lists them)")
    visible = len(jax.devices())
    counts = args.devices or [d for d in (1, 2, 4, 8, 16) if d <= visible]
    if min(counts) < 1:
        p.error("--devices must be positive")
    try:
        return run(
            args.task,
            args.robot,
            args.variant,
            args.lanes,
            counts,
            args.iterations,
            args.repeats,
            args.load_baseline,
            args.out,
            num_envs=args.num_envs,
            **trainer_overrides(args),
        )
    except ValueError as e:
        p.error(str(e))


if __name__ == "__main__":
    main()
