"""Forward + backward of the critic ensemble's MLPs: the flax body against the fused Pallas kernel (GPU).

One timed step is what the SAC critic loss asks of the ensemble: Q for every critic of every seed on a batch of
slices, and the gradient of a scalar of it w.r.t. every parameter and the action. Shapes (``benchmarks/
update_throughput.py``): obs 42 + action 8 in, 3 x 256 hidden, 1 out; ``sac`` 2 critics x 1024 slices of h = 3
(3,072 rows per MLP), ``prefill`` 5 critics x 2,048 slices (6,144 rows), each vmapped over ``--seeds``.
FLOPs are the matmuls' 2 M N K summed over forward, input- and weight-gradient products (3x the forward's).

It first checks the kernel against flax on the device (float32 and the default precision), then times each
body, ``pallas`` with the launch parameters of ``--configs`` (block_rows/bwd_block_rows/num_warps/max_chunk).
Appends one JSON record per timing to ``--out``; stops starting new timings when ``--deadline`` s are spent.

  JAX_DEFAULT_MATMUL_PRECISION=tensorfloat32 python -m benchmarks.fused_mlp [--seeds 8] [--shapes sac prefill]
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.records import append
from rdrl_jax import defaults
from rdrl_jax import networks as nw
from rdrl_jax.kernels import KernelConfig, fused_mlp

RESULTS = pathlib.Path(__file__).parent / "results" / "fused_mlp.json"
SHAPES = {
    "sac": dict(critics=defaults.NUM_CRITICS, slices=defaults.BATCH_SIZE, horizon=defaults.HORIZON),
    "prefill": dict(
        critics=defaults.PREFILL_CRITICS, slices=defaults.BATCH_SIZE + defaults.PREFILL_BATCH, horizon=defaults.HORIZON
    ),
}
HIDDEN, OBS, ACT = defaults.HIDDEN, 42, 8  # a Panda cube task's observation and action sizes


def parse_config(spec: str) -> KernelConfig:
    """``64/32/8/64`` -> KernelConfig(block_rows=64, bwd_block_rows=32, num_warps=8, max_chunk=64)."""
    rows, bwd, warps, chunk = (int(v) for v in spec.split("/"))
    return KernelConfig(rows, bwd, warps, chunk).check()


def config_label(c: KernelConfig) -> str:
    return f"{c.block_rows}/{c.bwd_block_rows}/{c.num_warps}/{c.max_chunk}"


def inputs(shape: str, seeds: int):
    spec = SHAPES[shape]
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((seeds, spec["slices"], spec["horizon"], OBS), np.float32)
    act = np.tanh(rng.standard_normal((seeds, spec["slices"], spec["horizon"], ACT), np.float32))
    net = nw.CriticEnsemble(HIDDEN, spec["critics"])
    params = jax.jit(jax.vmap(net.init))(jax.random.split(jax.random.key(0), seeds), obs[:, :2], act[:, :2])
    # Non-trivial LayerNorm parameters, so that every gradient is exercised.
    params = jax.tree.map(lambda p: p + 0.05 * jax.random.normal(jax.random.key(1), p.shape), params)
    return net, params, jnp.asarray(obs), jnp.asarray(act)


def apply_fn(net, body: str, config: KernelConfig | None):
    """q(params, obs, act) -> [critics, slices, h] for one seed, as the flax body or the kernel."""
    if body == "xla":
        return net.apply

    def q(params, obs, act):
        p = params["params"]["VmapCritic_0"]["MLP_0"]
        n = len(HIDDEN)
        hidden = [
            (
                p[f"Dense_{i}"]["kernel"],
                p[f"Dense_{i}"]["bias"],
                p[f"LayerNorm_{i}"]["scale"],
                p[f"LayerNorm_{i}"]["bias"],
            )
            for i in range(n)
        ]
        head = (p[f"Dense_{n}"]["kernel"], p[f"Dense_{n}"]["bias"])
        x = jnp.concatenate([obs, act], axis=-1)
        # over the stacked critics: Pallas' batching rule makes them (and the seeds) grid axes
        return jax.vmap(lambda h, hd: fused_mlp(x, h, hd, config)[..., 0])(hidden, head)

    return q


def grads_fn(q):
    def loss(params, obs, act):  # weighs every Q differently
        out = q(params, obs, act)
        return jnp.sum(jnp.cos(jnp.arange(out.size, dtype=jnp.float32)).reshape(out.shape) * out), out

    return jax.vmap(jax.value_and_grad(loss, argnums=(0, 2), has_aux=True))


def check(shape: str, configs, seeds: int = 2) -> list[dict]:
    """Max relative error of Q and of every gradient leaf, kernel vs flax, under float32 and the default precision."""
    net, params, obs, act = inputs(shape, seeds)
    out = []
    default = jax.config.jax_default_matmul_precision
    for precision in ("float32", str(default)):
        with jax.default_matmul_precision(precision) if precision != "None" else contextlib.nullcontext():
            want = jax.jit(grads_fn(apply_fn(net, "xla", None)))(params, obs, act)
            for config in configs:
                got = jax.jit(grads_fn(apply_fn(net, "pallas", config)))(params, obs, act)
                errs = [
                    float(jnp.max(jnp.abs(g - w)) / (jnp.max(jnp.abs(w)) + 1e-30))
                    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want))
                ]
                out.append(
                    dict(
                        precision=precision,
                        config=config_label(config),
                        max_rel_error=max(errs),
                        q_rel_error=errs[1] if len(errs) > 1 else None,
                    )
                )
                print(
                    f"check {shape} {precision:14s} {config_label(config):12s} max rel err {max(errs):.2e}", flush=True
                )
    return out


def flops(shape: str, seeds: int) -> float:
    spec = SHAPES[shape]
    rows = spec["slices"] * spec["horizon"] * spec["critics"] * seeds
    widths = (OBS + ACT, *HIDDEN, 1)
    return 3 * 2.0 * rows * sum(a * b for a, b in zip(widths[:-1], widths[1:]))


def time_body(shape: str, seeds: int, body: str, config, steps: int, repeats: int, forward_only=False) -> dict:
    net, params, obs, act = inputs(shape, seeds)
    q = apply_fn(net, body, config)
    one = jax.vmap(q) if forward_only else grads_fn(q)

    def many(params):
        def step(p, _):
            out = one(p, obs, act)
            if forward_only:
                return jax.tree.map(lambda x: x + 1e-9 * jnp.mean(out), p), None
            (_, _), (g, _) = out  # a dependent chain of steps: each starts from the last one's parameters
            return jax.tree.map(lambda x, d: x - 1e-9 * d, p, g), None

        return jax.lax.scan(step, params, None, length=steps)[0]

    t0 = time.perf_counter()
    many = jax.jit(many).lower(params).compile()
    params = jax.block_until_ready(many(params))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        params = jax.block_until_ready(many(params))
        times.append(time.perf_counter() - t0)
    ms = 1e3 * statistics.median(times) / steps
    device = jax.devices()[0]
    fl = flops(shape, seeds) / (3 if forward_only else 1)
    spec = SHAPES[shape]
    return {
        "benchmark": "fused_mlp",
        "shape": shape,
        "seeds": seeds,
        "critics": spec["critics"],
        "mlps": seeds * spec["critics"],
        "rows_per_mlp": spec["slices"] * spec["horizon"],
        "widths": [OBS + ACT, *HIDDEN, 1],
        "body": body,
        "config": config_label(config) if config else None,
        "pass": "forward" if forward_only else "forward+backward",
        "ms": round(ms, 4),
        "matmul_tflops": round(fl / ms / 1e9, 2),
        "steps_per_call": steps,
        "repeats": repeats,
        "compile_plus_first_call_s": round(compile_s, 2),
        "device": f"{device.platform}:{device.device_kind}",
        "matmul_precision": os.environ.get(
            "JAX_DEFAULT_MATMUL_PRECISION", str(jax.config.jax_default_matmul_precision)
        ),
        "jax": jax.__version__,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[8])
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    p.add_argument("--configs", type=parse_config, nargs="+", default=[KernelConfig()], metavar="R/BR/W/C")
    p.add_argument("--no-check", action="store_true", help="skip the on-device comparison with flax")
    p.add_argument("--forward", action="store_true", help="also time the forward pass alone")
    p.add_argument("--steps-per-call", type=int, default=10)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--deadline", type=float, default=1e9, help="seconds after which no new timing starts")
    p.add_argument("--slices", type=int, help="override every shape's slices (a quick run on the CPU)")
    p.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = p.parse_args(argv)
    if args.slices:
        for spec in SHAPES.values():
            spec["slices"] = args.slices
    start = time.perf_counter()
    print("device", jax.devices()[0].device_kind, "jax", jax.__version__, flush=True)
    checks = [] if args.no_check else check("sac", args.configs[:1])
    if checks:  # check_s: compiles included (on an H100 the first check took most of a 100 s deadline)
        append(
            [
                {
                    "benchmark": "fused_mlp_check",
                    "device": jax.devices()[0].device_kind,
                    "jax": jax.__version__,
                    "shape": "sac",
                    "seeds": 2,
                    "check_s": round(time.perf_counter() - start, 1),
                    "results": checks,
                }
            ],
            args.out,
        )
    # flax and the first config on every shape first, then the other configs on the first shape (a sweep that a
    # deadline may cut short)
    bodies = [("xla", None), ("pallas", args.configs[0])]
    plan = [
        (shape, seeds, body, config, fwd)
        for fwd in ([False, True] if args.forward else [False])
        for shape in args.shapes
        for seeds in args.seeds
        for body, config in bodies
    ]
    plan += [(args.shapes[0], args.seeds[0], "pallas", c, False) for c in args.configs[1:]]
    records = []
    for shape, seeds, body, config, fwd in plan:
        if time.perf_counter() - start > args.deadline:
            print(f"SKIP (deadline) {shape} {seeds} {body} {config}", flush=True)
            continue
        rec = time_body(shape, seeds, body, config, args.steps_per_call, args.repeats, fwd)
        print(
            f"{shape:8s} seeds={seeds:2d} {body:6s} {rec['config'] or '':12s} {rec['pass']:17s} {rec['ms']:8.3f} ms  "
            f"{rec['matmul_tflops']:6.1f} TFLOP/s  (compile {rec['compile_plus_first_call_s']} s)",
            flush=True,
        )
        records.append(rec)
        append([rec], args.out)
    return records


if __name__ == "__main__":
    main()
