"""Memory-lean hidden-layer pieces: Mish and LayerNorm -> activation with hand-written derivatives.

Why: on a GPU the SAC update is bound by memory traffic, not matmuls (``benchmarks/update_throughput.py``
records the matmul-I/O floor beside the measured rate). Autodiff of ``LayerNorm`` followed by
``x * tanh(softplus(x))`` keeps several full-size intermediates for the backward pass (the normalised
input, tanh, sigmoid, ...) and reads them back. Here the forward pass keeps only what it must — the
layer input ``y`` and two numbers per row (mean, 1/std) — and the backward pass recomputes the rest
inside one fused elementwise/row-reduction program. Same function, same parameters (``scale``,
``bias`` as in ``flax.linen.LayerNorm``), gradients equal to autodiff's up to rounding
(``tests/test_layers.py``). On XLA:CPU it cuts the bytes the SAC update touches by about a quarter, but on
an H100 the update ran 27 % slower with it (``benchmarks/NOTES.md``), so networks use it only when asked
(``Body(fused=True)``, ``fused_layer_norm=True``).

Statistics and the activation are computed in float32 whatever the input dtype (bfloat16 inputs give
bfloat16 outputs), as ``flax.linen.LayerNorm(force_float32_reductions=True)`` does.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

EPSILON = 1e-6  # flax.linen.LayerNorm's default


@jax.custom_jvp
def mish(x):
    """mish(x) = x tanh(softplus(x)) (Misra 2019); its derivative written out so that autodiff keeps one
    tensor (the derivative) instead of the chain tanh, softplus, sigmoid."""
    return x * jnp.tanh(jax.nn.softplus(x))


@mish.defjvp
def _mish_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    value, slope = _mish_and_slope(x)
    return value, t * slope


def _mish_and_slope(x):
    """mish(x) and d mish / dx = tanh(sp) + x (1 - tanh(sp)^2) sigmoid(x), sp = softplus(x)."""
    tsp = jnp.tanh(jax.nn.softplus(x))
    return x * tsp, tsp + x * (1.0 - tsp * tsp) * jax.nn.sigmoid(x)


def _stats(y32):
    mu = jnp.mean(y32, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(y32 - mu), axis=-1, keepdims=True)
    return mu, jax.lax.rsqrt(var + EPSILON)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def layer_norm_act(y, scale, bias, act: Callable):
    """act(LayerNorm(y) * scale + bias) over the last axis, with a recomputing backward pass.

    LayerNorm (Ba et al. 2016): x_hat = (y - mean(y)) / sqrt(var(y) + eps), z = x_hat * scale + bias.
    Backward, with g_z = act'(z) g and g_x = g_z * scale (per row, means over the feature axis):
      dL/dy = rstd (g_x - mean(g_x) - x_hat mean(g_x x_hat)),  dL/dscale = sum_rows g_z x_hat,
      dL/dbias = sum_rows g_z.
    """
    return _forward(y, scale, bias, act)[0]


def _forward(y, scale, bias, act):
    chex.assert_shape([scale, bias], (y.shape[-1],))
    y32 = y.astype(jnp.float32)
    mu, rstd = _stats(y32)
    z = (y32 - mu) * rstd * scale + bias
    return act(z).astype(y.dtype), (y, mu, rstd, scale, bias)


def _backward(act, residuals, g):
    y, mu, rstd, scale, bias = residuals
    x_hat = (y.astype(jnp.float32) - mu) * rstd
    z = x_hat * scale + bias
    _, act_vjp = jax.vjp(act, z)
    g_z = act_vjp(g.astype(jnp.float32))[0]
    rows = tuple(range(g_z.ndim - 1))
    g_x = g_z * scale
    g_y = rstd * (g_x - jnp.mean(g_x, axis=-1, keepdims=True) - x_hat * jnp.mean(g_x * x_hat, axis=-1, keepdims=True))
    return g_y.astype(y.dtype), jnp.sum(g_z * x_hat, axis=rows), jnp.sum(g_z, axis=rows)


layer_norm_act.defvjp(_forward, _backward)


class LayerNormAct(nn.Module):
    """``act(nn.LayerNorm()(y))`` as one fused, recomputing op; parameters named as flax's LayerNorm's."""

    act: Callable = mish

    @nn.compact
    def __call__(self, y):
        scale = self.param("scale", nn.initializers.ones, (y.shape[-1],), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (y.shape[-1],), jnp.float32)
        return layer_norm_act(y, scale, bias, self.act)
