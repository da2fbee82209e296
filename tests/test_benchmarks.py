"""The benchmarks' own arithmetic: the matmul FLOP count that turns updates/s into TFLOP/s."""

import jax
import jax.numpy as jnp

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


def test_sac_update_flops_agree_with_xla_on_cpu_and_do_not_depend_on_seeds():
    spec = dict(SHAPES["sac"], batch=64)
    agent = SAC.build(SACConfig(num_critics=spec["critics"], batch_size=spec["batch"], horizon=3, hidden=(64, 64)),
                      42, 8, -jnp.ones(8), jnp.ones(8))
    keys = jax.random.split(jax.random.key(0), 4)
    states = jax.vmap(agent.init)(keys)
    batches = jax.vmap(lambda k: random_batch(k, spec["batch"]))(keys)
    one = matmul_flops(agent.update, *jax.tree.map(lambda x: x[0], (states, batches, keys)))
    four = matmul_flops(jax.vmap(agent.update), states, batches, keys)
    assert four == 4 * one
    xla = jax.jit(agent.update).lower(*jax.tree.map(lambda x: x[0], (states, batches, keys))).compile()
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
