"""The fused LayerNorm -> activation op and Mish: the same function and gradients as flax + autodiff."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import layers


def reference(y, scale, bias, act):
    ln = nn.LayerNorm()
    return act(ln.apply({"params": {"scale": scale, "bias": bias}}, y))


def inputs(key, rows=6, width=32):
    k = jax.random.split(key, 3)
    y = 3.0 * jax.random.normal(k[0], (rows, width)) + 1.0
    return y, 1.0 + 0.3 * jax.random.normal(k[1], (width,)), 0.2 * jax.random.normal(k[2], (width,))


def test_mish_and_its_derivative_match_autodiff():
    x = jnp.linspace(-12.0, 12.0, 401)
    np.testing.assert_allclose(layers.mish(x), jax.nn.mish(x), rtol=1e-6, atol=1e-7)
    g = jax.vmap(jax.grad(layers.mish))(x)
    g_ref = jax.vmap(jax.grad(jax.nn.mish))(x)
    np.testing.assert_allclose(g, g_ref, rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(g_ref))) > 1.0  # the slope overshoots 1 near x = 1.5: a real check


@pytest.mark.parametrize("jit", [True, False])
@pytest.mark.parametrize("act", [layers.mish, jax.nn.relu, jax.nn.silu])
def test_layer_norm_act_value_and_gradients_match_flax_layer_norm(act, jit):
    y, scale, bias = inputs(jax.random.key(0))
    w = jax.random.normal(jax.random.key(1), y.shape)  # a loss that weighs every output differently

    def loss(fn):
        return lambda y, s, b: jnp.sum(w * fn(y, s, b))

    fused = lambda y, s, b: layers.layer_norm_act(y, s, b, act)  # noqa: E731
    ref = lambda y, s, b: reference(y, s, b, act)  # noqa: E731
    np.testing.assert_allclose(fused(y, scale, bias), ref(y, scale, bias), rtol=1e-5, atol=1e-5)
    grad = jax.grad(loss(fused), argnums=(0, 1, 2))
    got = (jax.jit(grad) if jit else grad)(y, scale, bias)
    want = jax.grad(loss(ref), argnums=(0, 1, 2))(y, scale, bias)
    for g, r in zip(got, want):
        assert float(jnp.max(jnp.abs(r))) > 1e-3
        np.testing.assert_allclose(g, r, rtol=2e-4, atol=2e-5)


def test_layer_norm_act_under_vmap_and_extra_batch_axes():
    y, scale, bias = inputs(jax.random.key(2), rows=8)
    ys = jnp.stack([y, 2.0 * y - 1.0, -y])  # [3, 8, 32]
    f = lambda y: jnp.sum(layers.layer_norm_act(y, scale, bias, layers.mish) ** 2)  # noqa: E731
    per = jax.vmap(jax.grad(f))(ys)
    for i in range(3):
        np.testing.assert_allclose(per[i], jax.grad(f)(ys[i]), rtol=1e-6, atol=1e-7)
    # rank 3 directly: parameter gradients sum over every leading axis
    g3 = jax.grad(lambda s: jnp.sum(layers.layer_norm_act(ys, s, bias, layers.mish)))(scale)
    g2 = sum(jax.grad(lambda s: jnp.sum(layers.layer_norm_act(ys[i], s, bias, layers.mish)))(scale) for i in range(3))
    np.testing.assert_allclose(g3, g2, rtol=1e-5, atol=1e-5)


def test_bfloat16_inputs_keep_float32_statistics_and_parameter_gradients():
    y, scale, bias = inputs(jax.random.key(3))
    y16 = y.astype(jnp.bfloat16)
    out = layers.layer_norm_act(y16, scale, bias, layers.mish)
    assert out.dtype == jnp.bfloat16
    ref = reference(y16.astype(jnp.float32), scale, bias, jax.nn.mish)
    np.testing.assert_allclose(out.astype(jnp.float32), ref, rtol=2e-2, atol=2e-2)
    gy, gs, gb = jax.grad(
        lambda y, s, b: jnp.sum(layers.layer_norm_act(y, s, b, layers.mish).astype(jnp.float32)), argnums=(0, 1, 2)
    )(y16, scale, bias)
    assert gy.dtype == jnp.bfloat16 and gs.dtype == jnp.float32 and gb.dtype == jnp.float32


def test_module_has_flax_layer_norm_parameters_and_compiles_once():
    y, _, _ = inputs(jax.random.key(4))
    params = layers.LayerNormAct().init(jax.random.key(0), y)
    flax_params = nn.LayerNorm().init(jax.random.key(0), y)
    assert jax.tree.map(jnp.shape, params) == jax.tree.map(jnp.shape, flax_params)
    traces = []

    @jax.jit
    def f(p, y):
        traces.append(1)
        return layers.LayerNormAct().apply(p, y)

    f(params, y)
    f(params, y + 1.0)
    assert len(traces) == 1
