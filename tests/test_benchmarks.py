"""The benchmarks' own arithmetic: the matmul FLOP count that turns updates/s into TFLOP/s."""

import jax
import jax.numpy as jnp
import pytest

from benchmarks.update_throughput import SHAPES, matmul_flops, random_batch
from rdrl_jax.agents import SAC, SACConfig


def test_matmul_flops_counts_dots_vmaps_and_scans():
    x, w = jnp.ones((32, 50)), jnp.ones((50, 256))
    assert matmul_flops(lambda x, w: x @ w, x, w) == 2 * 32 * 50 * 256
    # vmapped over 8 seeds: 8 times the work, in one batched dot_general
    xs, ws = jnp.ones((8, 32, 50)), jnp.ones((8, 50, 256))
    assert matmul_flops(jax.vmap(lambda x, w: x @ w), xs, ws) == 8 * 2 * 32 * 50 * 256

    def scanned(x, w):
        return jax.lax.scan(lambda c, _: (jnp.tanh(c @ w) @ w.T, None), x, None, length=5)[0]

    assert matmul_flops(scanned, x, w) == 5 * 2 * (2 * 32 * 50 * 256)
    # inside jit and grad too: the backward pass of x @ w holds two more matmuls of the same size
    assert matmul_flops(jax.jit(jax.grad(lambda w: jnp.sum(x @ w))), w) == 2 * 32 * 50 * 256 * 2


def _small_sac_update():
    spec = dict(SHAPES["sac"], batch=64)
    agent = SAC.build(
        SACConfig(num_critics=spec["critics"], batch_size=spec["batch"], horizon=3, hidden=(64, 64)),
        42,
        8,
        -jnp.ones(8),
        jnp.ones(8),
    )
    keys = jax.random.split(jax.random.key(0), 4)
    # Shapes only: the FLOP count reads the jaxpr and the XLA check compiles from shapes, so nothing is computed
    # (eagerly initialising the agent would compile dozens of one-op programs).
    states = jax.eval_shape(jax.vmap(agent.init), keys)
    batches = jax.eval_shape(jax.vmap(lambda k: random_batch(k, spec["batch"])), keys)
    return agent, states, batches, keys


def first(x):
    """Seed 0's slice of a stacked leaf: an array's row, or a ShapeDtypeStruct without its leading axis."""
    if isinstance(x, jax.ShapeDtypeStruct):
        return jax.ShapeDtypeStruct(x.shape[1:], x.dtype)
    return x[0]


def test_sac_update_flops_do_not_depend_on_seeds():
    agent, states, batches, keys = _small_sac_update()
    one = matmul_flops(agent.update, *jax.tree.map(first, (states, batches, keys)))
    four = matmul_flops(jax.vmap(agent.update), states, batches, keys)
    assert four == 4 * one > 0


@pytest.mark.slow  # compiles a whole SAC update with XLA:CPU for its cost analysis
def test_sac_update_flops_agree_with_xla_on_cpu():
    agent, states, batches, keys = _small_sac_update()
    one = matmul_flops(agent.update, *jax.tree.map(first, (states, batches, keys)))
    xla = jax.jit(agent.update).lower(*jax.tree.map(first, (states, batches, keys))).compile()
    xla_flops = xla.cost_analysis()
    xla_flops = (xla_flops[0] if isinstance(xla_flops, (list, tuple)) else xla_flops)["flops"]
    # XLA:CPU also counts the elementwise work (LayerNorm, Mish, Adam), so it is somewhat larger
    assert 0.5 * xla_flops < one <= xla_flops


def test_launches_counts_the_kernels_of_a_compiled_program():
    from benchmarks.update_throughput import launches

    x, w = jnp.ones((8, 16)), jnp.ones((16, 16))

    def hlo(f):
        return jax.jit(f).lower(x, w).compile().as_text()

    one = launches(hlo(lambda x, w: x @ w))
    three = launches(hlo(lambda x, w: jnp.tanh(jnp.tanh(x @ w) @ w) @ w))
    assert one >= 1 and three >= one + 2


def test_kernel_profile_classifies_hlo_and_sums_per_update():
    from benchmarks.kernel_profile import classify_hlo, summarize

    hlo = "\n".join(
        [
            '  %cublas-gemm.3 = (f32[64,256]{1,0}, s8[0]{0}) custom-call(%p0, %p1), custom_call_target="__cublas$gemm",'
            ' metadata={op_name="jit(many)/MLP/Dense_1/dot_general"}',
            "  %input_reduce_fusion.7 = f32[64]{0} fusion(%x), kind=kInput, calls=%fused_r,"
            ' metadata={op_name="jit(many)/MLP/LayerNorm_1/reduce_sum"}',
            "  ROOT %loop_tanh_fusion = f32[64,256]{1,0} fusion(%y), kind=kLoop, calls=%fused_t,"
            ' metadata={op_name="jit(many)/MLP/mish/tanh"}',
            "  %gemm_fusion_dot.2 = f32[64,64]{1,0} fusion(%a, %b), kind=kCustom, calls=%g,"
            ' backend_config={"fusion_backend_config":{"kind":"__triton_gemm"}}',
            "  %copy.1 = f32[64,256]{0,1} copy(%z)",
            # a LayerNorm sum fed by a gemm is a reduction: operand and computation names do not count
            "  %input_add_reduce_fusion.1 = f32[64]{0} fusion(%cublas-gemm.3, %x), kind=kInput, calls=%fused_gemm_sum",
        ]
    )
    kinds = classify_hlo(hlo)
    assert kinds["cublas-gemm.3"][0] == "matmul" and kinds["gemm_fusion_dot.2"][0] == "matmul"
    assert kinds["input_reduce_fusion.7"] == ("reduction", "jit(many)/MLP/LayerNorm_1/reduce_sum")
    assert kinds["loop_tanh_fusion"][0] == "elementwise" and kinds["copy.1"][0] == "other"
    assert kinds["input_add_reduce_fusion.1"][0] == "reduction"
    # two updates traced: 4 gemm calls of 10 us, 2 reductions of 5 us, one unknown op of 2 us
    events = [("cublas-gemm.3", 10_000)] * 4 + [("input_reduce_fusion.7", 5_000)] * 2 + [("mystery", 2_000)]
    rec = summarize(events, hlo, wall_s=100e-6, updates=2)
    assert rec["us_per_update_by_category"] == {"matmul": 20.0, "reduction": 5.0, "elementwise": 0.0, "other": 1.0}
    assert rec["device_busy_us_per_update"] == 26.0 and rec["wall_us_per_update"] == 50.0
    assert rec["device_busy_fraction"] == 0.52 and rec["kernels_per_update"] == 3.5
    assert rec["top_ops"][0]["op"] == "cublas-gemm.3" and rec["top_ops"][0]["calls_per_update"] == 2
    assert "us_per_update_by_scope" not in rec
    # by named scope: the deepest listed scope on each op's op_name path; unlisted or missing -> "other"
    scoped = summarize(events, hlo, wall_s=100e-6, updates=2, scopes=("MLP", "LayerNorm_1"))
    assert scoped["us_per_update_by_scope"] == {"MLP": 20.0, "LayerNorm_1": 5.0, "other": 1.0}
    from benchmarks.kernel_profile import format_profile

    text = format_profile(scoped, unit="step")
    assert "us/step: wall 50  busy 26" in text and "by scope: MLP 20  LayerNorm_1 5  other 1" in text
    assert "by scope" not in format_profile(rec)
    from benchmarks.kernel_profile import scope_of

    assert scope_of("jit(f)/vmap(sense)/cos", ("sense",)) == "sense"  # a scope opened inside vmap
    assert scope_of("jit(f)/transpose(jvp(MLP))/dot", ("MLP",)) == "MLP"
    assert scope_of("jit(f)/vmap()/sin", ("sense",)) == "other"


def test_parse_body_round_trips_and_rejects_bad_specs():
    import argparse

    import pytest

    from benchmarks.update_throughput import body_label, parse_body
    from rdrl_jax.networks import Body

    assert parse_body("mish") == Body()
    assert parse_body("relu-noln-bf16") == Body("relu", False, "bfloat16")
    assert parse_body("mish-fused") == Body(fused=True)
    assert parse_body("mish-pallas") == Body(kernel="pallas")
    for spec in ("mish", "relu-noln", "mish-bf16", "silu-noln-bf16", "mish-bf16-fused", "mish-pallas"):
        assert body_label(parse_body(spec)) == spec
    for spec in ("mish-fp8", "relu-pallas"):
        with pytest.raises(argparse.ArgumentTypeError, match="bad body"):
            parse_body(spec)


def test_matmul_io_bytes_counts_operands_and_outputs_once_per_matmul():
    from benchmarks.update_throughput import matmul_io_bytes

    x, w = jnp.ones((32, 50)), jnp.ones((50, 256))
    assert matmul_io_bytes(lambda x, w: jnp.tanh(x @ w), x, w) == 4 * (32 * 50 + 50 * 256 + 32 * 256)
    xb = x.astype(jnp.bfloat16)
    assert matmul_io_bytes(lambda x, w: x @ w, xb, w.astype(jnp.bfloat16)) == 2 * (32 * 50 + 50 * 256 + 32 * 256)
    scanned = lambda x, w: jax.lax.scan(lambda c, _: (c @ w[:, :50], None), x, None, length=3)[0]  # noqa: E731
    assert matmul_io_bytes(scanned, x, w) == 3 * 4 * (32 * 50 + 50 * 50 + 32 * 50)


def test_io_floor_is_flops_over_the_time_the_bytes_take():
    from benchmarks.update_throughput import HBM_TB_PER_S, io_floor_tflops, peak_for

    # 1 TFLOP moving 1 TB at 2 TB/s takes 0.5 s: 2 TFLOP/s
    assert io_floor_tflops(1e12, 1e12, 2.0) == 2.0
    assert io_floor_tflops(1e12, 1e12, None) is None

    class Dev:
        device_kind = "NVIDIA H100 80GB HBM3"

    assert peak_for(Dev(), HBM_TB_PER_S) == 3.35 and peak_for(Dev()) == 494.7


def _xspace(lines: str) -> str:
    """A one-GPU-plane XSpace text proto: kernel metadata 1-3, stat 1 is ``hlo_op``."""
    return f"""planes {{ id: 1 name: "/device:GPU:0" {lines}
      event_metadata {{ key: 1 value {{ id: 1 name: "loop_fusion_kernel_a" }} }}
      event_metadata {{ key: 2 value {{ id: 2 name: "loop_fusion_kernel_b" }} }}
      event_metadata {{ key: 3 value {{ id: 3 name: "sm90_xmma_gemm" }} }}
      stat_metadata {{ key: 1 value {{ id: 1 name: "hlo_op" }} }} }}
    planes {{ id: 2 name: "/host:CPU" lines {{ id: 1 name: "python" events {{ metadata_id: 1 duration_ps: 99 }} }}
      event_metadata {{ key: 1 value {{ id: 1 name: "host" }} }} }}"""


def test_kernel_profile_reads_gpu_stream_lines_by_hlo_op():
    from jax.profiler import ProfileData

    from benchmarks.kernel_profile import device_op_events

    # Raw GPU layout: kernels on a stream line, two of them from one fusion; a derived module line spanning all.
    stream = """lines { id: 1 name: "Stream #13(Compute)"
        events { metadata_id: 1 offset_ps: 0 duration_ps: 5000000 stats { metadata_id: 1 str_value: "fusion.3" } }
        events { metadata_id: 2 offset_ps: 6000000 duration_ps: 1000000 stats { metadata_id: 1 str_value: "fusion.3" } }
        events { metadata_id: 3 offset_ps: 8000000 duration_ps: 2000000 } }
      lines { id: 2 name: "XLA Modules" events { metadata_id: 1 offset_ps: 0 duration_ps: 10000000 } }"""
    events, seen = device_op_events(ProfileData.from_text_proto(_xspace(stream)))
    assert sorted(events) == [("fusion.3", 1000), ("fusion.3", 5000), ("sm90_xmma_gemm", 2000)]
    assert seen == ["/device:GPU:0|Stream #13(Compute)", "/device:GPU:0|XLA Modules"]
    # Where an "XLA Ops" line exists it alone is read (the stream kernels would count the same time twice).
    both = (
        stream
        + """
      lines { id: 3 name: "XLA Ops" events { metadata_id: 3 offset_ps: 0 duration_ps: 7000000 } }"""
    )
    events, _ = device_op_events(ProfileData.from_text_proto(_xspace(both)))
    assert events == [("sm90_xmma_gemm", 7000)]


def test_update_parts_split_the_update_flops():
    from benchmarks.update_throughput import PARTS

    config = SACConfig(num_critics=2, batch_size=32, horizon=3, hidden=(32, 32))
    agent = SAC.build(config, 42, 8, -jnp.ones(8), jnp.ones(8))
    state = jax.eval_shape(agent.init, jax.random.key(0))  # shapes suffice for a jaxpr's FLOPs
    batch, key = jax.eval_shape(lambda k: random_batch(k, 32), jax.random.key(1)), jax.random.key(2)
    flops = {part: matmul_flops(getattr(agent, name), state, batch, key) for part, name in PARTS.items()}
    # the update is a critic step, an actor (+ temperature) step and a matmul-free Polyak average
    assert flops["critic"] > 0 and flops["actor"] > 0
    assert flops["critic"] + flops["actor"] == flops["update"]


TINY_LOOP = [
    "--task",
    "PointReach",
    "--seeds",
    "2",
    "--iterations",
    "2",
    "--repeats",
    "1",
    "--batch-size",
    "16",
    "--learning-starts",
    "64",
    "--hidden",
    "16",
    "16",
    "--buffer-capacity",
    "5000",
]


def check_loop_record(r):
    loop = r["parts"]["loop"]
    rate = r["seeds"] * r["updates_per_iteration"] * 1e3 / loop["ms_per_iteration"]
    assert abs(loop["seed_updates_per_s"] - rate) / rate < 0.01
    assert r["loop_fraction_of_bare"] > 0 and r["parts"]["evaluate"]["ms_per_call"] > 0
    assert r["env_steps_before_timing"] >= 64  # the ring was filled past learning_starts, so updates ran


@pytest.mark.slow  # three compiles of a whole training iteration: minutes on a 2-core CPU
def test_loop_throughput_times_a_real_iteration(tmp_path):
    """The loop benchmark times a real (tiny) SAC iteration and its parts and appends one record per run."""
    import json

    from benchmarks import loop_throughput

    out = tmp_path / "loop.json"
    (rec,) = loop_throughput.main(TINY_LOOP + ["--parts", "loop", "sample", "bare", "--out", str(out)])
    assert set(rec["parts"]) == {"loop", "sample", "bare", "evaluate"} and rec["updates_per_iteration"] == 64
    check_loop_record(rec)
    assert set(rec["share_of_loop"]) == {"sample", "bare"}
    loop_throughput.main(TINY_LOOP + ["--parts", "sample", "--out", str(out)])
    assert len(json.loads(out.read_text())) == 2  # appended, not overwritten


@pytest.mark.slow
def test_loop_throughput_every_part_of_the_prefill_shape(tmp_path):
    from benchmarks import loop_throughput

    (rec,) = loop_throughput.main(TINY_LOOP + ["--variants", "demos-prefill-none-none", "--out", str(tmp_path / "l")])
    assert set(rec["parts"]) == {*loop_throughput.PARTS, "evaluate"}
    assert rec["updates_per_iteration"] == 320 and rec["critics"] == 5 and rec["batch_slices"] == 32  # UTD 5
    check_loop_record(rec)
    assert set(rec["share_of_loop"]) == {"collect", "sample", "bare"}


def test_loop_throughput_rejects_bad_input():
    from benchmarks import loop_throughput

    with pytest.raises(SystemExit):
        loop_throughput.main(["--variants", "no-such-variant"])
    with pytest.raises(SystemExit):
        loop_throughput.main(["--seeds", "0"])
