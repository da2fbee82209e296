"""The deterministic policy of an exported actor (``rdrl_jax.actor_export``) in plain numpy.

Why numpy: the sim-to-sim check runs the policy inside ManiSkill's interpreter (``.venv-ms``), which has no jax.
This module imports nothing but numpy and json, so that interpreter can load it from this folder by path.

The file pair is ``ACTOR.npz`` (flax parameter leaves under '/'-joined paths, e.g. ``MLP_0/Dense_0/kernel``; a
leading ``params/`` is accepted) and ``ACTOR.json`` (``obs_size``, ``action_size``, ``actor``: tanh_gaussian |
deterministic, hidden widths and the network's settings). The layer layout is read off the parameter names, which
is what ``rdrl_jax.networks`` writes: ``MLP_0`` holds ``Dense_0 .. Dense_n`` with ``LayerNorm_i`` after every
hidden ``Dense_i`` (when the body uses LayerNorm) and a plain last ``Dense_n``; a tanh-Gaussian actor adds
``mean`` and ``log_std`` heads on it and acts with tanh(mean), a deterministic actor acts with tanh of the MLP's
output. Actions are then scaled from [-1, 1] to the action box (``action_low`` / ``action_high`` of the sidecar;
[-1, 1] when it gives none).
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

LN_EPSILON = 1e-6  # flax.linen.LayerNorm's default, what rdrl_jax.networks uses


def _softplus(x):
    return np.logaddexp(0.0, x)


ACTIVATIONS = {
    "mish": lambda x: x * np.tanh(_softplus(x)),
    "relu": lambda x: np.maximum(x, 0.0),
    "silu": lambda x: x / (1.0 + np.exp(-x)),
}


def sidecar_path(path) -> pathlib.Path:
    return pathlib.Path(path).with_suffix(".json")


def read_actor(path):
    """``(params, meta)``: the npz leaves by '/'-path (``params/`` prefix dropped) and the sidecar's dict."""
    path = pathlib.Path(path)
    with np.load(path, allow_pickle=False) as f:
        params = {k[len("params/") :] if k.startswith("params/") else k: np.asarray(f[k]) for k in f.files}
    side = sidecar_path(path)
    meta = json.loads(side.read_text()) if side.exists() else {}
    return params, meta


def _setting(meta, key, default):
    """A network setting from the sidecar: top level or under ``network`` (either layout is accepted)."""
    net = meta.get("network") if isinstance(meta.get("network"), dict) else {}
    return meta.get(key, net.get(key, default))


class NumpyActor:
    """``actor(obs) -> action`` for one observation [obs_size] or a batch [B, obs_size], float32 like XLA."""

    def __init__(self, params: dict, meta: dict):
        self.meta = meta
        dtype = _setting(meta, "compute_dtype", _setting(meta, "dtype", "float32"))
        if dtype != "float32":  # a bfloat16 body would differ from this float32 pass by ~1e-2
            raise ValueError(f"the numpy policy computes in float32; this actor's hidden layers use {dtype}")
        act = _setting(meta, "activation", "mish")
        if act not in ACTIVATIONS:
            raise ValueError(f"unknown activation {act!r} in the actor's sidecar; known: {', '.join(ACTIVATIONS)}")
        self.act = ACTIVATIONS[act]
        p = {k: v.astype(np.float32) for k, v in params.items()}
        n = 0
        while f"MLP_0/Dense_{n}/kernel" in p:
            n += 1
        if n == 0:
            raise ValueError(f"no MLP_0/Dense_0/kernel among the actor's parameters ({', '.join(sorted(p)[:6])})")
        self.layers = []  # (kernel, bias, ln_scale or None, ln_bias or None); the last is the plain output layer
        for i in range(n):
            ln = f"MLP_0/LayerNorm_{i}"
            has_ln = i < n - 1 and f"{ln}/scale" in p
            self.layers.append(
                (
                    p[f"MLP_0/Dense_{i}/kernel"],
                    p[f"MLP_0/Dense_{i}/bias"],
                    p[f"{ln}/scale"] if has_ln else None,
                    p[f"{ln}/bias"] if has_ln else None,
                )
            )
        self.mean = (p["mean/kernel"], p["mean/bias"]) if "mean/kernel" in p else None
        kind = "tanh_gaussian" if self.mean is not None else "deterministic"
        if meta.get("actor", kind) != kind:
            raise ValueError(f"the sidecar names a {meta['actor']} actor but the parameters are a {kind} one's")
        self.obs_size = int(self.layers[0][0].shape[0])
        self.action_size = int((self.mean or self.layers[-1])[0].shape[1])
        for key, have in (("obs_size", self.obs_size), ("action_size", self.action_size)):
            if key in meta and int(meta[key]) != have:
                raise ValueError(f"the actor's sidecar says {key}={meta[key]} but its parameters give {have}")
        low, high = _setting(meta, "action_low", None), _setting(meta, "action_high", None)
        self.low = np.full(self.action_size, -1.0, np.float32) if low is None else np.asarray(low, np.float32)
        self.high = np.full(self.action_size, 1.0, np.float32) if high is None else np.asarray(high, np.float32)

    def __call__(self, obs):
        x = np.asarray(obs, np.float32)
        last = len(self.layers) - 1
        for i, (w, b, s, c) in enumerate(self.layers):
            x = x @ w + b
            if i == last:
                break
            if s is not None:
                mu = x.mean(-1, keepdims=True)
                var = np.maximum((x * x).mean(-1, keepdims=True) - mu * mu, 0.0)  # flax's fast variance
                x = (x - mu) / np.sqrt(var + np.float32(LN_EPSILON)) * s + c
            x = self.act(x)
        if self.mean is not None:  # tanh-Gaussian actor: the backbone's plain last layer, then the mean head
            x = x @ self.mean[0] + self.mean[1]
        u = np.tanh(x)
        return (self.low + 0.5 * (u + 1.0) * (self.high - self.low)).astype(np.float32)


def load(path) -> NumpyActor:
    return NumpyActor(*read_actor(path))
