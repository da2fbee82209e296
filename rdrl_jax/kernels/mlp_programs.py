"""The Pallas programs of ``rdrl_jax.kernels.fused_mlp``: one row tile of one MLP, forward and backward.

Each program holds its tile's activations as a list of column chunks (Triton tensors have power-of-two sizes and
cannot be sliced), so every matmul is a sum of chunk products of the tile with tiles of the weights, which are
read straight from their (L2-resident) arrays. The math is in ``fused_mlp``'s docstring.
"""

from __future__ import annotations

import functools
import operator

import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

EPSILON = 1e-6  # flax.linen.LayerNorm's default, as rdrl_jax.layers
HEAD_SCALAR = 1  # an output width of 1 (the critics' Q) is a row reduction, not a 16-wide padded matmul


def mish_and_slope(z):
    """mish(z) and mish'(z) = t + z (1 - t²) σ(z), t = tanh(softplus(z)), written with exp only.

    With w = e^z and n = w (w + 2): t = n / (n + 2) and 1 - t² = 4 (n + 1) / (n + 2)², exact rewrites that
    need no tanh, log1p or sigmoid lowering and keep full relative precision for negative z; z is clamped at
    20 inside the exponent, where t is 1 in float32 anyway.
    """
    w = jnp.exp(jnp.minimum(z, 20.0))
    n = w * (w + 2.0)
    t = n / (n + 2.0)
    return z * t, t + z * (w / (w + 1.0)) * (4.0 * (n + 1.0)) / ((n + 2.0) * (n + 2.0))


def chunk(width: int, cmax: int) -> int:
    return next(c for c in (256, 128, 64, 32, 16) if c <= cmax and width % c == 0)


def padded(width: int, cmax: int) -> int:
    """An input or output width rounded up to whole chunks of min(cmax, next power of two >= max(width, 16))."""
    c = min(cmax, max(16, pl.next_power_of_2(width)))
    return -(-width // c) * c


def _dot(a, b, precision, trans_b=False):
    dims = (((1,), (1 if trans_b else 0,)), ((), ()))
    return lax.dot_general(a, b, dims, precision=precision, preferred_element_type=jnp.float32)


_add = functools.partial(functools.reduce, operator.add)
_cols = lambda j, c: pl.ds(j * c, c)  # noqa: E731  (the j-th chunk of width c)


def _linear(hs, w_ref, width, precision, cmax, bias_ref=None, trans=False):
    """Column chunks of [h_0 | h_1 | ...] @ W (W [K, width]) or of ... @ Wᵀ (W [width, K]), plus the bias."""
    c_in, c_out = hs[0].shape[1], chunk(width, cmax)
    out = []
    for j in range(width // c_out):
        parts = [
            _dot(
                h,
                w_ref[_cols(j, c_out), _cols(i, c_in)] if trans else w_ref[_cols(i, c_in), _cols(j, c_out)],
                precision,
                trans_b=trans,
            )
            for i, h in enumerate(hs)
        ]
        acc = _add(parts)
        out.append(acc if bias_ref is None else acc + bias_ref[_cols(j, c_out)][None, :])
    return out


def _norm(ys, g_ref, s_ref):
    """x̂ and z = x̂ g + s per chunk, and rstd per row, of the chunked rows ys (two-pass mean and variance)."""
    width, c = sum(y.shape[1] for y in ys), ys[0].shape[1]
    mu = _add([jnp.sum(y, axis=1) for y in ys]) / width
    cent = [y - mu[:, None] for y in ys]
    rstd = lax.rsqrt(_add([jnp.sum(d * d, axis=1) for d in cent]) / width + EPSILON)
    x_hat = [d * rstd[:, None] for d in cent]
    z = [xh * g_ref[_cols(j, c)][None, :] + s_ref[_cols(j, c)][None, :] for j, xh in enumerate(x_hat)]
    return x_hat, z, rstd


def _load(ref, width, cmax):
    return [ref[:, _cols(j, chunk(width, cmax))] for j in range(width // chunk(width, cmax))]


def _store(ref, chunks):
    for j, v in enumerate(chunks):
        ref[:, _cols(j, v.shape[1])] = v


def forward_kernel(widths, precision, cmax, x_ref, *refs):
    depth = len(widths) - 2
    params, out_ref, y_refs = refs[: 4 * depth + 1], refs[4 * depth + 1], refs[4 * depth + 2 :]
    h = _load(x_ref, widths[0], cmax)
    for k in range(depth):
        w, b, g, s = params[4 * k : 4 * k + 4]
        y = _linear(h, w, widths[k + 1], precision, cmax, bias_ref=b)
        if y_refs:  # differentiated: keep y_l, the one tensor per layer the backward cannot recompute cheaply
            _store(y_refs[k], y)
        h = [mish_and_slope(zj)[0] for zj in _norm(y, g, s)[1]]
    w_o, c = params[-1], h[0].shape[1]
    if widths[-1] == HEAD_SCALAR:
        out_ref[...] = _add([jnp.sum(hj * w_o[_cols(j, c)][None, :], axis=1) for j, hj in enumerate(h)])
    else:
        _store(out_ref, _linear(h, w_o, widths[-1], precision, cmax))


def backward_kernel(widths, precision, cmax, *refs):
    depth = len(widths) - 2
    params, y_refs, dout_ref = refs[: 4 * depth + 1], refs[4 * depth + 1 : 5 * depth + 1], refs[5 * depth + 1]
    dx_ref, outs = refs[5 * depth + 2], refs[5 * depth + 3 :]
    dy_refs, h_refs, part_refs = outs[:depth], outs[depth : 2 * depth], outs[2 * depth :]
    w_o, c = params[-1], chunk(widths[-2], cmax)
    if widths[-1] == HEAD_SCALAR:
        dout = dout_ref[...]
        delta = [dout[:, None] * w_o[_cols(j, c)][None, :] for j in range(widths[-2] // c)]
    else:
        delta = _linear(_load(dout_ref, widths[-1], cmax), w_o, widths[-2], precision, cmax, trans=True)
    for k in reversed(range(depth)):
        w, _, g, s = params[4 * k : 4 * k + 4]
        width, c = widths[k + 1], chunk(widths[k + 1], cmax)
        x_hat, z, rstd = _norm(_load(y_refs[k], width, cmax), g, s)
        h, slope = zip(*[mish_and_slope(zj) for zj in z])
        _store(h_refs[k], h)  # h_l: the input of layer l + 1's (or the head's) weight gradient
        g_z = [d * sl for d, sl in zip(delta, slope)]
        g_x = [gz * g[_cols(j, c)][None, :] for j, gz in enumerate(g_z)]
        m1 = _add([jnp.sum(gx, axis=1) for gx in g_x]) / width
        m2 = _add([jnp.sum(gx * xh, axis=1) for gx, xh in zip(g_x, x_hat)]) / width
        dy = [rstd[:, None] * (gx - m1[:, None] - xh * m2[:, None]) for gx, xh in zip(g_x, x_hat)]
        _store(dy_refs[k], dy)
        db_ref, dg_ref, ds_ref = part_refs[3 * k : 3 * k + 3]
        for j in range(width // c):  # this tile's sums over rows; XLA adds the tiles
            db_ref[_cols(j, c)] = jnp.sum(dy[j], axis=0)
            dg_ref[_cols(j, c)] = jnp.sum(g_z[j] * x_hat[j], axis=0)
            ds_ref[_cols(j, c)] = jnp.sum(g_z[j], axis=0)
        delta = _linear(dy, w, widths[k], precision, cmax, trans=True)
    _store(dx_ref, delta)
