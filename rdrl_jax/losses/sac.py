"""SAC losses (Haarnoja et al. 2018) on h-step slices, as pure functions.

Signature convention (docs/architecture.md): ``loss(params, batch, key, **hyper) -> (loss, aux)`` where ``params``
are the parameters being differentiated and everything else (target parameters, the other network,
the temperature, the networks themselves) comes in as keyword arguments.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import critic_regression_loss, ensemble_min, flatten_positions, h_step_targets
from rdrl_jax.networks import sample_tanh_gaussian
from rdrl_jax.types import Slices


class ActorCriticNets(NamedTuple):
    """The modules and the action box a loss needs; static (closed over, never traced)."""

    actor: nn.Module
    critic: nn.Module
    low: chex.Array
    high: chex.Array


def sample_action(nets: ActorCriticNets, actor_params, obs, key):
    """a ~ pi(.|s) and log pi(a|s) for a tanh-Gaussian actor."""
    mean, log_std = nets.actor.apply(actor_params, obs)
    return sample_tanh_gaussian(mean, log_std, key, nets.low, nets.high)


def sac_bootstrap(target_critic_params, next_obs, key, *, nets, actor_params, log_alpha, target_subset=None):
    """Soft value of s_h: min_j Qbar_j(s_h, a') - alpha log pi(a'|s_h), a' ~ pi(.|s_h).

    ``target_subset=k`` takes the min over a random k-subset of the target critics (REDQ / CHEQ).
    Returns [B]; the caller stops its gradient.
    """
    k_act, k_sub = jax.random.split(key)
    next_action, next_logp = sample_action(nets, actor_params, next_obs, k_act)
    q_next = nets.critic.apply(target_critic_params, next_obs, next_action)  # [N, B]
    min_q = ensemble_min(q_next, k_sub, target_subset)
    return min_q - jnp.exp(log_alpha) * next_logp


def slice_q(nets: ActorCriticNets, critic_params, slices: Slices):
    """Q_j(s_t, a_t) for every critic j and position t: [N, B, h]."""
    return nets.critic.apply(critic_params, slices.obs[:, :-1], slices.action)


def h_step_critic_loss(nets: ActorCriticNets, critic_params, batch: Slices, bootstrap, gamma, critic_mask=None):
    """(loss, metrics) of the critics' h-step regression onto a given value of s_h (every critic loss but the
    offline ones ends here: SAC, TD3 and the hybrid agents' mixer bootstraps).

    R[h-1] = r_{h-1} + gamma bootstrap,  R[t] = r_t + gamma R[t+1] (gradients stopped),
    L = sum_j w_j mean_{b,t} (Q_j(s_t, a_t) - R[t])^2 with w = ``critic_mask`` (None: all 1).
    """
    chex.assert_rank(batch.reward, 2)
    chex.assert_shape(bootstrap, batch.reward.shape[:1])
    targets = jax.lax.stop_gradient(h_step_targets(batch.reward, bootstrap, gamma))
    q = slice_q(nets, critic_params, batch)
    loss = critic_regression_loss(q, targets, critic_mask)
    return loss, {"critic_loss": loss, "q_mean": q.mean(), "target_mean": targets.mean()}


def sac_critic_loss(
    critic_params,
    batch: Slices,
    key,
    *,
    nets,
    target_critic_params,
    actor_params,
    log_alpha,
    gamma: float,
    target_subset=None,
    critic_mask=None,
):
    """Soft Bellman regression over all h positions and critics.

    R[h-1] = r_{h-1} + gamma (min_j Qbar_j(s_h, a') - alpha log pi(a'|s_h)),  R[t] = r_t + gamma R[t+1],
    L = sum_j mean_{b,t} (Q_j(s_t, a_t) - R[t])^2.
    """
    chex.assert_rank(batch.obs, 3)
    bootstrap = sac_bootstrap(
        target_critic_params,
        batch.obs[:, -1],
        key,
        nets=nets,
        actor_params=actor_params,
        log_alpha=log_alpha,
        target_subset=target_subset,
    )
    return h_step_critic_loss(nets, critic_params, batch, bootstrap, gamma, critic_mask)


def sac_actor_loss(actor_params, batch: Slices, key, *, nets, critic_params, log_alpha, use_entropy=True):
    """L = mean_s [alpha log pi(a|s) - min_j Q_j(s, a)],  a ~ pi(.|s) reparameterised, s over all h positions.

    ``use_entropy=False`` drops the alpha term (MCQ's and CQL's offline actor).
    """
    obs = flatten_positions(batch)
    action, logp = sample_action(nets, actor_params, obs, key)
    q = ensemble_min(nets.critic.apply(critic_params, obs, action))
    alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
    entropy_term = alpha * logp if use_entropy else 0.0
    loss = jnp.mean(entropy_term - q)
    return loss, {"actor_loss": loss, "log_prob": logp.mean(), "entropy": -logp.mean()}


def temperature_loss(log_alpha, log_prob: chex.Array, *, target_entropy: float):
    """L(alpha) = -alpha * mean(log pi + target_entropy); pushes the entropy toward -|A| (SAC v2, eq. 18)."""
    chex.assert_rank(log_alpha, 0)
    loss = -jnp.exp(log_alpha) * jnp.mean(jax.lax.stop_gradient(log_prob) + target_entropy)
    return loss, {"alpha_loss": loss, "alpha": jnp.exp(log_alpha)}
