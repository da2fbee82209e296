"""The fused Pallas MLP (rdrl_jax.kernels.fused_mlp) against the flax body: values and every gradient.

Without a GPU the kernels run in Pallas' interpret mode, the same kernel code the GPU compiles. Tolerance (float32
on the CPU): for every output and gradient leaf, max |kernel - flax| <= 2e-5 max |flax| + 1e-6. The kernel's
two-pass variance and exp-only Mish round differently from flax's fast variance and tanh(softplus).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import networks as nw
from rdrl_jax.kernels import KernelConfig, fused_mlp, mish_and_slope

RTOL, ATOL = 2e-5, 1e-6
PALLAS = nw.Body(kernel="pallas")
# Interpret mode unrolls each kernel into hundreds of small XLA:CPU fusions; without LLVM's optimisations they compile
# in half the time (same semantics), which keeps this file near a minute on two cores.
jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


def assert_close(got, want):
    for (path, g), w in zip(jax.tree_util.tree_leaves_with_path(got), jax.tree.leaves(want), strict=True):
        g, w = np.asarray(g), np.asarray(w)  # numpy: eager jax ops would each compile, slowly on 2 cores
        assert g.shape == w.shape, jax.tree_util.keystr(path)
        err, scale = float(np.max(np.abs(g - w))), float(np.max(np.abs(w)))
        assert err <= RTOL * scale + ATOL, f"{jax.tree_util.keystr(path)}: max error {err:.3g}, scale {scale:.3g}"


def normal(seed, shape):  # numpy draws: each eager jax.random call would compile, slowly on 2 busy cores
    return np.random.default_rng(seed).standard_normal(shape).astype(np.float32)


def random_params(init, *args, seed=0):
    """Parameters in ``init``'s tree with O(1) activations and non-trivial LayerNorm scales and all biases (the
    initialiser's ones and zeros would hide bugs in their gradients)."""
    leaves, tree = jax.tree_util.tree_flatten_with_path(jax.eval_shape(init, *args))
    out = []
    for i, (path, leaf) in enumerate(leaves):
        n, name = normal(seed + i, leaf.shape), jax.tree_util.keystr(path[-1:])
        out.append(n / np.sqrt(leaf.shape[-2]) if "kernel" in name else (1 + 0.3 * n if "scale" in name else 0.3 * n))
    return jax.tree.unflatten(tree, out)


def mlp_args(params, depth):
    p = params["params"]
    hidden = [
        (p[f"Dense_{i}"]["kernel"], p[f"Dense_{i}"]["bias"], p[f"LayerNorm_{i}"]["scale"], p[f"LayerNorm_{i}"]["bias"])
        for i in range(depth)
    ]
    return hidden, (p[f"Dense_{depth}"]["kernel"], p[f"Dense_{depth}"]["bias"])


def test_mish_and_slope_match_flax_mish_and_autodiff():
    z = np.concatenate([np.linspace(-40.0, 40.0, 801), [-1e4, 1e4, 0.0]]).astype(np.float32)
    value, slope = jax.jit(mish_and_slope)(z)
    np.testing.assert_allclose(value, jax.jit(jax.nn.mish)(z), rtol=2e-6, atol=1e-7)
    np.testing.assert_allclose(slope, jax.jit(jax.vmap(jax.grad(jax.nn.mish)))(z), rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(slope))


# (leading row axes, input width, hidden widths, output width, kernel config): row padding, several row tiles,
# backward tiles larger and smaller than the forward's, 16/32/64-wide chunks, padded inputs and
# outputs, the scalar (critic) head and the matmul head; last the critics' real shape (obs 42 + action 8 in).
SHAPES = [
    ((40,), 5, (16,), 1, KernelConfig(block_rows=16, bwd_block_rows=32)),
    ((5, 26), 50, (128, 48), 3, KernelConfig(block_rows=64, bwd_block_rows=16)),
    ((4, 3), 50, (256, 256, 256), 1, KernelConfig(max_chunk=256)),  # fewer chunks: interpret mode compiles faster
]


def value_and_grads(fn, w):
    """(fn(x, p), d/d(x, p) sum(w sin(fn(x, p)))) in one jitted program: the differentiated forward and the backward."""

    def both(x, p):
        out, vjp = jax.vjp(fn, x, p)
        return out, vjp(jax.tree.map(lambda w, y: w * jnp.cos(y), w, out))

    return jit(both)


@pytest.mark.parametrize("lead,d,hidden,out,config", SHAPES)
def test_values_and_gradients_match_the_flax_mlp(lead, d, hidden, out, config):
    mlp = nw.MLP(hidden, out)
    x = normal(1, (*lead, d))
    params = random_params(mlp.init, jax.random.key(0), x)
    w = normal(3, (*lead, out))  # weighs every output differently
    ref = value_and_grads(lambda x, p: mlp.apply(p, x), w)
    kernel = value_and_grads(lambda x, p: fused_mlp(x, *mlp_args(p, len(hidden)), config), w)
    assert_close(kernel(x, params), ref(x, params))


def test_triton_lowering_of_the_critic_shape_runs_without_a_gpu():
    """Lowering for CUDA builds the kernels' Triton IR on any machine, so CI catches what the GPU lowering rejects
    (power-of-two sizes, unsupported ops); compiling that IR to GPU code needs a GPU."""
    mlp, x = nw.MLP((256, 256, 256), 1), normal(1, (3072, 50))
    params = random_params(mlp.init, jax.random.key(0), x)
    loss = lambda x, p: jnp.sum(fused_mlp(x, *mlp_args(p, 3), KernelConfig(interpret=False)))  # noqa: E731
    text = jax.jit(jax.grad(loss, argnums=(0, 1))).trace(x, params).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("__gpu$xla.gpu.triton") == 2  # the forward and the backward kernel


def critic_inputs(seeds=2, batch=(4, 3)):
    return normal(3, (seeds, *batch, 42)), np.tanh(normal(4, (seeds, *batch, 8)))


def test_critic_ensemble_under_vmap_over_seeds_matches_flax_compiles_once_and_is_one_launch():
    hidden, (obs, act) = (32, 64), critic_inputs()
    ref, fused = nw.CriticEnsemble(hidden, 3), nw.CriticEnsemble(hidden, 3, body=PALLAS)
    keys = jax.random.split(jax.random.key(0), 2)
    # one parameter tree for both kernels (init runs the flax layers, so the initial values are the same too)
    assert jax.eval_shape(jax.vmap(fused.init), keys, obs, act) == jax.eval_shape(jax.vmap(ref.init), keys, obs, act)
    params = random_params(jax.vmap(ref.init), keys, obs, act)

    def grads(net):  # the critic loss differentiates the parameters, the actor loss the action
        def loss(p, o, a):
            q = net.apply(p, o, a)
            return jnp.sum(jnp.cos(q)), q

        return jit(jax.vmap(jax.value_and_grad(loss, argnums=(0, 2), has_aux=True)))

    step, want = grads(fused), grads(ref)
    for i in range(3):  # new values, same shapes: no retrace
        assert_close(step(params, obs + i, act), want(params, obs + i, act))
    assert step._cache_size() == 1
    # seeds x critics is one pallas_call forward (Pallas' batching rule makes both vmapped axes grid axes)
    assert str(jax.make_jaxpr(jax.vmap(fused.apply))(params, obs, act)).count("pallas_call") == 1


def test_actors_with_the_pallas_body_match_flax():
    obs = normal(3, (20, 42))
    for make in (nw.TanhGaussianActor, nw.DeterministicActor):  # a 32-wide matmul head; an 8-wide padded one
        ref, fused = make(8, (16, 16, 32)), make(8, (16, 16, 32), body=PALLAS)
        params = random_params(ref.init, jax.random.key(0), obs)
        w = jax.tree.map(lambda y: normal(2, y.shape), jax.eval_shape(ref.apply, params, obs))
        assert_close(
            value_and_grads(lambda o, p: fused.apply(p, o), w)(obs, params),
            value_and_grads(lambda o, p: ref.apply(p, o), w)(obs, params),
        )


def test_bad_inputs_say_what_is_wrong():
    x = jnp.ones((4, 6))
    layer = (jnp.ones((6, 32)), jnp.zeros(32), jnp.ones(32), jnp.zeros(32))
    head = (jnp.ones((32, 1)), jnp.zeros(1))
    with pytest.raises(ValueError, match="multiple of 16"):
        fused_mlp(
            x, [(jnp.ones((6, 24)), jnp.zeros(24), jnp.ones(24), jnp.zeros(24))], (jnp.ones((24, 1)), jnp.zeros(1))
        )
    with pytest.raises(ValueError, match=r"hidden layer 0: want W \[5, width\]"):
        fused_mlp(jnp.ones((4, 5)), [layer], head)
    with pytest.raises(ValueError, match="head: want W"):
        fused_mlp(x, [layer], (jnp.ones((16, 1)), jnp.zeros(1)))
    with pytest.raises(TypeError, match="float32"):
        fused_mlp(x.astype(jnp.bfloat16), [layer], head)
    with pytest.raises(ValueError, match="at least one hidden layer"):
        fused_mlp(x, [], head)
    with pytest.raises(ValueError, match="no rows"):
        fused_mlp(jnp.ones((0, 6)), [layer], head)
    with pytest.raises(ValueError, match="power of two"):
        fused_mlp(x, [layer], head, KernelConfig(block_rows=48))
    with pytest.raises(ValueError, match="valid: xla, pallas"):
        nw.Body(kernel="triton").check()
    for body in (
        nw.Body("relu", kernel="pallas"),
        nw.Body(dtype="bfloat16", kernel="pallas"),
        nw.Body(layer_norm=False, kernel="pallas"),
        nw.Body(fused=True, kernel="pallas"),
    ):
        with pytest.raises(ValueError, match="Mish in float32 only"):
            body.check()


def test_agent_configs_select_the_kernel():
    from rdrl_jax.agents import SAC, SACConfig

    agent = SAC.build(SACConfig(hidden=(32, 32), batch_size=4, mlp_kernel="pallas"), 6, 2, -jnp.ones(2), jnp.ones(2))
    assert agent.nets.critic.body.kernel == agent.nets.actor.body.kernel == "pallas"
    with pytest.raises(ValueError, match="valid: xla, pallas"):
        SAC.build(SACConfig(mlp_kernel="cuda"), 6, 2, -jnp.ones(2), jnp.ones(2))
