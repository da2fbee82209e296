"""The paper's MLP (Linear -> LayerNorm -> Mish per hidden layer, then a plain Linear) as fused Pallas kernels.

For one MLP with hidden layers l = 1..L and a row x of the input (h_0 = x):
  y_l = h_{l-1} W_l + b_l,   x̂_l = (y_l - mean(y_l)) rstd_l,   rstd_l = 1 / sqrt(var(y_l) + eps),
  z_l = x̂_l g_l + s_l,       h_l = mish(z_l) = z_l tanh(softplus(z_l)),   out = h_L W_o + b_o,
with mean and var over a row's features (flax's ``LayerNorm``: scale g, bias s, eps = 1e-6). The backward pass,
from δ_L = dout W_oᵀ down (per row, means over features; Σ over rows):
  g_z = δ_l mish'(z_l),   g_x = g_z g_l,   dy_l = rstd_l (g_x - mean(g_x) - x̂_l mean(g_x x̂_l)),
  δ_{l-1} = dy_l W_lᵀ,   dx = δ_0,   dW_l = h_{l-1}ᵀ dy_l,   db_l = Σ dy_l,   dg_l = Σ g_z x̂_l,   ds_l = Σ g_z,
  dW_o = h_Lᵀ dout,   db_o = Σ dout.

Why: at width 256 the update's gemms are memory-bound and half its time is LayerNorm / Mish kernels that XLA
keeps apart from them (``benchmarks/NOTES.md``). Here a program owns a tile of rows and keeps its activations in
registers through every layer, streaming each layer's weights (an MLP's ~200k floats do not fit shared memory;
one MLP's programs read the same weights, from L2). The forward writes the output and, when differentiated, each
layer's pre-norm y_l; the backward kernel recomputes x̂, z, h, mish' from y_l and writes dy_l, h_l and per-tile
sums of db, dg, ds. The weight gradients, which contract over rows, are batched matmuls in plain XLA.

A stack of MLPs (seeds x critics) is ``jax.vmap`` over stacked parameters: Pallas' batching rule makes each
vmapped axis a grid axis, so the stack is one launch per kernel. Triton tensors have power-of-two sizes and
cannot be sliced, so a row tile's activations are a list of column chunks (16 to ``max_chunk`` wide) and each
matmul a sum of chunk products; hidden widths must be multiples of 16, inputs and outputs are zero-padded to
whole chunks. Without a GPU the same kernels run in Pallas' interpret mode.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

from rdrl_jax.kernels.mlp_programs import HEAD_SCALAR, backward_kernel, forward_kernel, padded


class KernelConfig(NamedTuple):
    """Launch parameters; rows per program must be powers of two >= 16 (Triton's smallest matmul)."""

    block_rows: int = 64  # rows per forward program: live activations are block_rows x width floats
    bwd_block_rows: int = 32  # the backward holds about three times as many live chunks per row
    num_warps: int = 8
    max_chunk: int = 64  # widest column chunk: bigger ones mean fewer, larger matmuls and more live registers
    interpret: bool | None = None  # None: interpret mode unless the default backend is a GPU

    def check(self) -> KernelConfig:
        for name, n in zip(
            ("block_rows", "bwd_block_rows", "max_chunk"), (self.block_rows, self.bwd_block_rows, self.max_chunk)
        ):
            if n < 16 or n & (n - 1):
                raise ValueError(f"KernelConfig.{name} must be a power of two >= 16, got {n}")
        return self


class _Meta(NamedTuple):  # everything static about one call: the custom_vjp's non-differentiable argument
    rows: int
    dims: tuple  # (in, hidden_1, ..., hidden_L, out)
    precision: lax.Precision | None  # None: Triton's and XLA's default, TF32 on the GPU
    interpret: bool
    config: KernelConfig


def _operands(params, widths):
    """The kernels' parameter operands: W_1 with zero rows up to the padded input width, the head padded (or a
    vector for a scalar head); biases of the head are added outside the kernel."""
    hidden, (w_o, _) = params
    ops = []
    for k, (w, b, g, s) in enumerate(hidden):
        ops += [jnp.pad(w, ((0, widths[0] - w.shape[0]), (0, 0))) if k == 0 else w, b, g, s]
    ops.append(w_o[:, 0] if widths[-1] == HEAD_SCALAR else jnp.pad(w_o, ((0, 0), (0, widths[-1] - w_o.shape[1]))))
    return ops


def _whole(x):  # the whole array, the same block for every program
    return pl.BlockSpec(x.shape, lambda i: (0,) * x.ndim)


def _tiled(tr, width):  # rows [i tr, (i + 1) tr) of a [rows, width] array, or of a [rows] one for the scalar head
    return pl.BlockSpec((tr,), lambda i: (i,)) if width == HEAD_SCALAR else pl.BlockSpec((tr, width), lambda i: (i, 0))


def _layout(meta, tr):
    """(padded widths, padded rows, tiles) for row tiles of ``tr``; the scalar head keeps width 1."""
    d, *hidden, o = meta.dims
    tr = min(tr, max(16, pl.next_power_of_2(meta.rows)))
    rows = -(-meta.rows // tr) * tr
    cmax = meta.config.max_chunk
    return (padded(d, cmax), *hidden, HEAD_SCALAR if o == 1 else padded(o, cmax)), tr, rows


def _shape(rows, width):
    return jax.ShapeDtypeStruct((rows,) if width == HEAD_SCALAR else (rows, width), jnp.float32)


def _call(meta, kernel, widths, tr, rows, args, in_specs, out_shape, out_specs):
    kwargs = {}
    if not meta.interpret:
        from jax.experimental.pallas import triton as plgpu  # only where the Triton lowering runs

        kwargs["compiler_params"] = plgpu.CompilerParams(num_warps=meta.config.num_warps)
    body = functools.partial(kernel, widths, meta.precision, meta.config.max_chunk)
    return pl.pallas_call(
        body,
        grid=(rows // tr,),
        in_specs=in_specs,
        out_specs=out_specs,
        out_shape=out_shape,
        interpret=meta.interpret,
        **kwargs,
    )(*args)


def _forward(meta, x, params, keep: bool):
    widths, tr, rows = _layout(meta, meta.config.block_rows)
    ops, kept = _operands(params, widths), widths[1:-1] if keep else ()
    xp = jnp.pad(x, ((0, rows - meta.rows), (0, widths[0] - x.shape[1])))
    res = _call(
        meta,
        forward_kernel,
        widths,
        tr,
        rows,
        [xp, *ops],
        [_tiled(tr, widths[0])] + [_whole(p) for p in ops],
        [_shape(rows, w) for w in (widths[-1], *kept)],
        [_tiled(tr, w) for w in (widths[-1], *kept)],
    )
    out = res[0][: meta.rows]
    out = (out[:, None] if widths[-1] == HEAD_SCALAR else out[:, : meta.dims[-1]]) + params[1][1]
    return out, res[1:]


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _mlp(meta, x, params):
    return _forward(meta, x, params, keep=False)[0]


def _mlp_fwd(meta, x, params):  # the residuals: the inputs and each layer's y_l
    out, ys = _forward(meta, x, params, keep=True)
    return out, (x, params, ys)


def _mlp_bwd(meta, residuals, g):
    x, params, ys = residuals
    widths, tr, _ = _layout(meta, meta.config.bwd_block_rows)
    f_rows = ys[0].shape[0]  # the forward's padded rows: whole backward tiles unless these are larger
    rows = -(-f_rows // tr) * tr
    ys = [jnp.pad(y, ((0, rows - f_rows), (0, 0))) for y in ys] if rows > f_rows else ys
    hidden, tiles = widths[1:-1], rows // tr
    ops = _operands(params, widths)
    gp = g[:, 0] if widths[-1] == HEAD_SCALAR else jnp.pad(g, ((0, 0), (0, widths[-1] - g.shape[1])))
    gp = jnp.pad(gp, ((0, rows - meta.rows),) + ((0, 0),) * (gp.ndim - 1))  # padded rows carry no gradient
    part = [jax.ShapeDtypeStruct((tiles, w), jnp.float32) for w in hidden for _ in range(3)]
    part_specs = [pl.BlockSpec((None, w), lambda i: (i, 0)) for w in hidden for _ in range(3)]
    out_shape = [_shape(rows, widths[0])] + [_shape(rows, w) for w in hidden] * 2 + part
    out_specs = [_tiled(tr, widths[0])] + [_tiled(tr, w) for w in hidden] * 2 + part_specs
    in_specs = [_whole(p) for p in ops] + [_tiled(tr, w) for w in hidden] + [_tiled(tr, widths[-1])]
    dx, *outs = _call(meta, backward_kernel, widths, tr, rows, [*ops, *ys, gp], in_specs, out_shape, out_specs)
    depth = len(hidden)
    dys, hs, parts = outs[:depth], outs[depth : 2 * depth], outs[2 * depth :]
    einsum = functools.partial(jnp.einsum, precision=meta.precision)
    grads = []
    for k in range(depth):  # dW_l = h_{l-1}ᵀ dy_l; padded rows have dy = 0, so they add nothing
        dw = einsum("rk,rn->kn", x, dys[0][: meta.rows]) if k == 0 else einsum("rk,rn->kn", hs[k - 1], dys[k])
        grads.append((dw, *(p.sum(0) for p in parts[3 * k : 3 * k + 3])))
    scalar = widths[-1] == HEAD_SCALAR
    dw_o = einsum("rk,r->k", hs[-1], gp)[:, None] if scalar else einsum("rk,ro->ko", hs[-1], gp)[:, : meta.dims[-1]]
    return dx[: meta.rows, : meta.dims[0]], (tuple(grads), (dw_o, g.sum(0)))


_mlp.defvjp(_mlp_fwd, _mlp_bwd)


def _precision():
    """The in-kernel matmul precision: IEEE float32 where JAX is asked for float32/highest, else Triton's TF32 (what
    XLA's own GPU gemms do at the default precision)."""
    asked = str(jax.config.jax_default_matmul_precision or "").lower()
    return lax.Precision.HIGHEST if asked in ("float32", "highest") else None


def fused_mlp(x, hidden: Sequence[tuple], head: tuple, config: KernelConfig | None = None):
    """out = MLP(x) as above, over the last axis of ``x`` [..., in] (every leading axis is rows).

    ``hidden``: one ``(W [in, width], b, scale, bias)`` per Linear -> LayerNorm -> Mish layer (flax's ``Dense`` and
    ``LayerNorm`` parameters); ``head``: ``(W [width, out], b)``. Everything float32. Differentiable in ``x`` and
    every parameter (``jax.custom_vjp``); vmap over stacked parameters for a stack of MLPs in one launch.
    """
    config = (config or KernelConfig()).check()
    if not hidden:
        raise ValueError("fused_mlp needs at least one hidden layer")
    dtypes = {str(jnp.result_type(a)) for a in [x, *(a for layer in hidden for a in layer), *head]}
    if dtypes != {"float32"}:
        raise TypeError(f"fused_mlp computes in float32; got dtypes {sorted(dtypes)}")
    dims = [x.shape[-1]]
    for k, (w, b, g, s) in enumerate(hidden):
        if w.ndim != 2 or w.shape[0] != dims[-1] or not b.shape == g.shape == s.shape == (w.shape[1],):
            raise ValueError(
                f"hidden layer {k}: want W [{dims[-1]}, width] and b, scale, bias [width]; got "
                f"{w.shape}, {b.shape}, {g.shape}, {s.shape}"
            )
        if w.shape[1] % 16:
            raise ValueError(f"hidden layer {k}: width {w.shape[1]} is not a multiple of 16 (the kernel's chunks)")
        dims.append(w.shape[1])
    w_o, b_o = head
    if w_o.ndim != 2 or w_o.shape[0] != dims[-1] or b_o.shape != (w_o.shape[1],):
        raise ValueError(f"head: want W [{dims[-1]}, out] and b [out]; got {w_o.shape}, {b_o.shape}")
    rows = math.prod(x.shape[:-1])
    if rows == 0:
        raise ValueError(f"fused_mlp got no rows: input shape {x.shape}")
    interpret = jax.default_backend() != "gpu" if config.interpret is None else config.interpret
    meta = _Meta(rows, (*dims, w_o.shape[1]), _precision(), bool(interpret), config)
    out = _mlp(meta, x.reshape(rows, dims[0]), (tuple(tuple(layer) for layer in hidden), tuple(head)))
    return out.reshape(*x.shape[:-1], w_o.shape[1])
