"""Behaviour-cloning losses on h-step slices, as pure functions.

Three variants, all averaged over the batch, the h positions and the action dimensions:

- ``bc_mse_loss``: a deterministic actor mu(s) = scale(tanh(MLP(s))) regressed on the dataset actions,
  L = mean (mu(s_t) - a_t)^2. This is the reference code's ``BCDeterministicAgent`` (the paper's ``BC_DET``,
  the control prior of IBRL, CHEQ and residual RL).
- ``bc_tanh_mean_loss``: a tanh-Gaussian actor whose *squashed mean* is regressed on the actions,
  L = mean (scale(tanh(m(s_t))) - a_t)^2; the log-std head gets no gradient. This is what the reference
  code's ``BCGaussianAgent.update_actor`` does (the log-likelihood lines there are commented out), so it is
  the variant behind the paper's ``BC_GAUSS`` runs.
- ``bc_gaussian_nll_loss``: the textbook Gaussian BC, L = -mean log pi(a_t | s_t) under the squashed,
  scaled Gaussian (change of variables as in SAC, Haarnoja et al. 2018, appendix C). Actions on the box
  boundary are pulled inside by ``eps`` before the atanh.

Signature: ``loss(actor_params, batch, key, *, nets) -> (loss, aux)``; ``nets`` is an ``ActorCriticNets``
whose ``actor`` is a ``DeterministicActor`` (MSE) or a ``TanhGaussianActor`` (the other two).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from rdrl_jax.networks import box_to_unit, deterministic_tanh_gaussian, scale_to_box
from rdrl_jax.types import Slices


def _positions(batch: Slices):
    """(s_t, a_t) of every position of the slices, flattened to [B*h, D] and [B*h, A]."""
    chex.assert_rank([batch.obs, batch.action], 3)
    b, h = batch.action.shape[:2]
    return batch.obs[:, :h].reshape(b * h, -1), batch.action.reshape(b * h, -1)


def bc_mse_loss(actor_params, batch: Slices, key, *, nets):
    """L = mean_{b,t,i} (mu(s_t)_i - a_t,i)^2 for a deterministic tanh actor scaled to the box."""
    del key
    obs, action = _positions(batch)
    pred = scale_to_box(nets.actor.apply(actor_params, obs), nets.low, nets.high)
    chex.assert_equal_shape([pred, action])
    loss = jnp.mean((pred - action) ** 2)
    return loss, {"actor_loss": loss, "bc_mse": loss}


def bc_tanh_mean_loss(actor_params, batch: Slices, key, *, nets):
    """L = mean (scale(tanh(m(s_t))) - a_t)^2: the reference's (and the paper's) Gaussian BC."""
    del key
    obs, action = _positions(batch)
    mean, _ = nets.actor.apply(actor_params, obs)
    pred = deterministic_tanh_gaussian(mean, nets.low, nets.high)
    chex.assert_equal_shape([pred, action])
    loss = jnp.mean((pred - action) ** 2)
    return loss, {"actor_loss": loss, "bc_mse": loss}


def tanh_gaussian_log_prob(mean, log_std, action, low, high, eps: float = 1e-6):
    """log pi(a|s) of a dataset action under a = scale(tanh(u)), u ~ N(mean, std^2).

    u = atanh(unit(a)) with unit(a) clipped to [-1 + eps, 1 - eps];
    log pi = sum_i [log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2) - log((high_i - low_i) / 2)].
    """
    chex.assert_equal_shape([mean, log_std, action])
    y = jnp.clip(box_to_unit(action, low, high), -1.0 + eps, 1.0 - eps)
    u = jnp.arctanh(y)
    std = jnp.exp(log_std)
    gauss = -0.5 * (((u - mean) / std) ** 2 + 2.0 * log_std + jnp.log(2.0 * jnp.pi))
    log_det = jnp.log1p(-(y**2))
    return jnp.sum(gauss - log_det - jnp.log(0.5 * (high - low)), axis=-1)


def bc_gaussian_nll_loss(actor_params, batch: Slices, key, *, nets, eps: float = 1e-6):
    """L = -mean_{b,t} log pi(a_t | s_t) under the tanh-squashed Gaussian actor."""
    del key
    obs, action = _positions(batch)
    mean, log_std = nets.actor.apply(actor_params, obs)
    logp = tanh_gaussian_log_prob(mean, log_std, action, nets.low, nets.high, eps)
    loss = -jnp.mean(logp)
    pred = deterministic_tanh_gaussian(mean, nets.low, nets.high)
    mse = jax.lax.stop_gradient(jnp.mean((pred - action) ** 2))
    return loss, {"actor_loss": loss, "bc_mse": mse, "log_std": jnp.mean(log_std)}


BC_LOSSES = {"mse": bc_mse_loss, "tanh_mean": bc_tanh_mean_loss, "nll": bc_gaussian_nll_loss}
