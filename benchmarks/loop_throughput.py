"""Where the training loop's time goes: one real iteration of ``rdrl train``, split into its parts.

The bare update (``benchmarks.update_throughput``) times gradient steps on one fixed batch. Inside
``rdrl train`` an iteration also steps the envs, stages and commits episodes, samples slices from the replay
ring and evaluates every ``eval_every`` steps. This benchmark builds the real trainer of a variant on a real
task, fills its ring past ``learning_starts``, then times, each as one jitted program over the vmapped seeds,
``n`` iterations of:
  * ``loop``:      ``Trainer.iteration`` as ``rdrl train`` runs it (collection + sampled updates);
  * ``collect``:   the collection half alone (env steps, staging, the episode commit and resets);
  * ``learn``:     the update burst alone, sampling from the ring (``Trainer.learn``);
  * ``sample``:    the replay draws alone (``Trainer.sample_batch``, as many as the burst makes);
  * ``bare``:      the same burst on one fixed batch (what ``update_throughput`` measures);
  * ``evaluate``:  one evaluation (``Trainer.evaluate``), amortised over the iterations between two.
Rates are seed-updates/s (updates x seeds / s); ``loop_fraction_of_bare`` is the loop's share (target >= 0.85).
Parts overlap nothing and the loop is not their sum exactly (XLA schedules the whole iteration together).

Usage (the variant's shape comes from its name, as in ``rdrl train``):
  JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 python -m benchmarks.loop_throughput --task PickCube --robot panda \
      --variants none-none-none-none demos-prefill-none-none --seeds 3 8
Appends one JSON record per (variant, seeds) to ``benchmarks/results/loop_throughput.json``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp

from benchmarks.records import add_trainer_args, append, trainer_overrides
from rdrl_jax import replay, variants
from rdrl_jax.loop import compiler_options

RESULTS = pathlib.Path(__file__).parent / "results" / "loop_throughput.json"
PARTS = ("loop", "collect", "learn", "sample", "bare")


def random_offline(trainer, n_seeds: int, capacity: int, key):
    """An offline ring of random full-length episodes (the prefill shape needs one; its values do not matter)."""
    t, d, a = trainer.config.episode_length, trainer.obs_size, trainer.env.action_size
    rows = capacity // t
    k = jax.random.split(key, 3)
    buf = replay.init_buffer(capacity, t, d, a)
    buf = replay.add_episodes(
        buf,
        jax.random.normal(k[0], (rows, t + 1, d)),
        jax.random.uniform(k[1], (rows, t, a), minval=-1, maxval=1),
        jax.random.normal(k[2], (rows, t)),
        trainer.agent.config.gamma,
    )
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n_seeds,) + x.shape), buf)


def programs(trainer, n: int):
    """The timed programs, each ``(seeds, clock) -> something to block on``; n iterations apiece."""
    vm = lambda f: jax.vmap(f, in_axes=(0, None))  # noqa: E731
    upi = trainer.config.updates_per_iteration

    def loop(seeds, clock):
        def body(carry, _):
            s, c = carry
            s, m = vm(trainer.iteration)(s, c)
            return (s, trainer.advance(c)), jax.tree.leaves(m)[0]

        return jax.lax.scan(body, (seeds, clock), None, length=n)  # ((seeds, clock), metrics)

    def collect(seeds, clock):
        def body(carry, _):
            s, c = carry
            return (vm(trainer.collect)(s, c), trainer.advance(c)), None

        (s, _), _ = jax.lax.scan(body, (seeds, clock), None, length=n)
        return s.buffer.insert, s.env_state.obs

    def learn(seeds, clock):
        del clock
        return jax.lax.scan(
            lambda s, _: (lambda o: (o[0], jax.tree.leaves(o[1])[0]))(jax.vmap(trainer.learn)(s)), seeds, None, length=n
        )[1]

    def sample(seeds, clock):
        del clock

        def one(seed):
            def body(acc, k):
                b = trainer.sample_batch(seed, k)  # Slices, or a HybridBatch for the hybrid trainers
                return acc + sum(jnp.sum(x) for x in jax.tree.leaves(b) if jnp.issubdtype(x.dtype, jnp.floating)), None

            return jax.lax.scan(body, 0.0, jax.random.split(seed.key, n * upi))[0]

        return jax.vmap(one)(seeds)

    def bare(seeds, clock):
        del clock

        def one(seed):
            batch = trainer.sample_batch(seed, seed.key)
            agent, metrics = trainer.agent.update_many(seed.agent, lambda k: batch, seed.key, n * upi)
            return jax.tree.leaves(metrics)[0], jax.tree.leaves(agent)[0]

        return jax.vmap(one)(seeds)

    return {"loop": loop, "collect": collect, "learn": learn, "sample": sample, "bare": bare}


def time_program(fn, args, repeats: int, opts, compiled=None) -> tuple[float, float]:
    """(compile + first call s, median s per call) of ``jit(fn)(*args)`` (or of ``compiled``, already built)."""
    t0 = time.perf_counter()
    compiled = compiled or jax.jit(fn, compiler_options=opts).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)


def measure(
    task: str, robot: str, variant: str, n_seeds: int, iterations: int, repeats: int, parts=PARTS, **overrides
) -> dict:
    import envs

    env = envs.make(task, robot)
    config = variants.make_config(variant, **overrides)
    trainer = variants.build(config, env)
    cfg = trainer.config
    opts = compiler_options(env)
    keys = jax.random.split(jax.random.key(0), n_seeds)
    offline = None
    if config.variant.source != "none":
        offline = random_offline(trainer, n_seeds, config.offline_capacity, jax.random.key(1))
    init = jax.jit(jax.vmap(trainer.init_seed), compiler_options=opts)
    seeds = init(keys) if offline is None else init(keys, offline)
    clock = trainer.init_clock()
    progs = programs(trainer, iterations)
    # Fill the ring to learning_starts with the timed loop program itself (one compile fewer; the iterations
    # before learning_starts skip their updates), then one call more so that updates run.
    t0 = time.perf_counter()
    loop = jax.jit(progs["loop"], compiler_options=opts).lower(seeds, clock).compile()
    fill_calls = -(-cfg.learning_starts // (cfg.steps_per_iteration * iterations)) + 1
    for _ in range(fill_calls):
        (seeds, clock), _ = loop(seeds, clock)
    jax.block_until_ready(seeds.buffer.count)
    fill_s = time.perf_counter() - t0
    rec = {
        "benchmark": "loop_throughput",
        "task": task,
        "robot": robot,
        "variant": variant,
        "seeds": n_seeds,
        "iterations_per_call": iterations,
        "repeats": repeats,
        "num_envs": cfg.num_envs,
        "steps_per_iteration": cfg.steps_per_iteration,
        "updates_per_iteration": cfg.updates_per_iteration,
        "batch_slices": config.agent.batch_size + (config.offline_batch if config.prefill else 0),
        "critics": config.agent.num_critics,
        "buffer_capacity": cfg.buffer_capacity,
        "buffer_rows": int(seeds.buffer.rows),
        "env_steps_before_timing": int(clock.env_step),
        "compile_plus_fill_s": round(fill_s, 2),
        "parts": {},
    }
    for part in parts:
        first, dt = time_program(progs[part], (seeds, clock), repeats, opts, loop if part == "loop" else None)
        per_iter_ms = 1e3 * dt / iterations
        entry = {"compile_plus_first_call_s": round(first, 2), "ms_per_iteration": round(per_iter_ms, 3)}
        if part in ("loop", "learn", "bare"):
            entry["seed_updates_per_s"] = round(n_seeds * cfg.updates_per_iteration * iterations / dt, 1)
        rec["parts"][part] = entry
        print(
            f"{variant} seeds={n_seeds} {part:8s} {per_iter_ms:9.3f} ms/iteration "
            + (f"{entry['seed_updates_per_s']:>9,.0f} seed-updates/s" if "seed_updates_per_s" in entry else ""),
            flush=True,
        )
    first, dt = time_program(jax.vmap(trainer.evaluate), (seeds, keys), repeats, opts)
    rec["parts"]["evaluate"] = {
        "compile_plus_first_call_s": round(first, 2),
        "ms_per_call": round(1e3 * dt, 3),
        "ms_per_iteration_amortised": round(1e3 * dt / cfg.iterations_per_eval, 3),
    }
    p = rec["parts"]
    if "loop" in p and "bare" in p:
        rec["loop_fraction_of_bare"] = round(p["loop"]["seed_updates_per_s"] / p["bare"]["seed_updates_per_s"], 3)
        loop_ms = p["loop"]["ms_per_iteration"] + p["evaluate"]["ms_per_iteration_amortised"]
        rec["train_fraction_of_bare_with_eval"] = round(p["bare"]["ms_per_iteration"] / loop_ms, 3)
        rec["share_of_loop"] = {
            k: round(p[k]["ms_per_iteration"] / p["loop"]["ms_per_iteration"], 3)
            for k in ("collect", "sample", "bare")
            if k in p
        }
    device = jax.devices()[0]
    rec.update(
        device=f"{device.platform}:{device.device_kind}",
        jax=jax.__version__,
        matmul_precision=os.environ.get("JAX_DEFAULT_MATMUL_PRECISION", str(jax.config.jax_default_matmul_precision)),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )
    return rec


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="PickCube", help="task name (as rdrl train --task)")
    p.add_argument("--robot", default="panda", help="robot name (as rdrl train --robot)")
    p.add_argument(
        "--variants",
        nargs="+",
        default=["none-none-none-none"],
        metavar="VARIANT",
        help="variant names (rdrl variants lists them); their shape sets critics, UTD and batch",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[3], help="vmapped seed counts to time")
    p.add_argument("--iterations", type=int, default=10, help="training iterations per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per part (the median is kept)")
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS, help="which parts to time")
    add_trainer_args(p)
    p.add_argument("--out", type=pathlib.Path, default=RESULTS, help="JSON file the records are appended to")
    args = p.parse_args(argv)
    if min(args.seeds) < 1 or args.iterations < 1 or args.repeats < 1:
        p.error("--seeds, --iterations and --repeats must be positive")
    for name in args.variants:
        if name not in variants.list_variants():
            p.error(f"unknown variant {name!r} (rdrl variants lists them)")
    records = []
    for name in args.variants:
        for s in args.seeds:
            rec = measure(
                args.task, args.robot, name, s, args.iterations, args.repeats, args.parts, **trainer_overrides(args)
            )
            append([rec], args.out)  # at once: a job cut off by its lease keeps what it measured
            records.append(rec)
    return records


if __name__ == "__main__":
    main()
