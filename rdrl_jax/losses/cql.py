"""Conservative Q-learning (Kumar et al. 2020, arXiv:2006.04779) on h-step slices, as pure functions.

The critic loss of every critic j is its TD regression plus ``weight`` times a conservative penalty,

  L_j = mean_{b,t} (Q_j(s_t, a_t) - R_t)^2 + w * P_j,   L = sum_j L_j,

with targets WITHOUT the entropy term, R[h-1] = r_{h-1} + gamma min_j Qbar_j(s_h, a'), a' ~ pi(.|s_h)
(the reference sets ``critic_entropy = False`` for CQL), and one of two penalties, averaged over the M = B*h
positions (s, a) of the batch:

- CQL-H (eq. 30 of the paper's appendix; importance-sampled log-sum-exp), n uniform actions u_k in the box
  (density 1 / vol) and n policy actions a_k ~ pi(.|s):
    P_j = mean_s [ log( 1/(2n) [ sum_k exp(Q_j(s,u_k) + log vol) + sum_k exp(Q_j(s,a_k) - log pi(a_k|s)) ] )
                   - Q_j(s, a) ].
- CQL-rho (the reference code's version of CQL(rho) with rho = pi): n policy samples a_k ~ pi(.|s),
    P_j = mean_s [ (1/n) sum_k softmax_k(Q_j(s, a_.)) Q_j(s, a_k) - Q_j(s, a) ].
  This matches the reference exactly: its ``(q * softmax(q, dim=actions)).mean(dim=actions)`` is the
  softmax-weighted expectation of Q *divided by n* (so with n = 10 the push-down term is a tenth of the
  expectation), and gradients flow through both the Q values and the softmax weights (no stop-gradient).

In both, the sampled actions and log pi are constants for the critic (the actor is not trained by the
critic loss: the reference zeroes the actor's gradients before its own step). The reference averages the
per-critic losses over critics, we sum them (as ``critic_regression_loss`` does); critics are independent and
Adam is invariant to a constant loss scale, so the updates are the same up to Adam's epsilon.
Defaults follow the reference: w = 5 (no Lagrange autotuning), n = 10.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import critic_regression_loss, ensemble_min, h_step_targets
from rdrl_jax.losses.sac import sample_action, slice_q
from rdrl_jax.types import Slices

CQL_WEIGHT = 5.0
CQL_NUM_ACTIONS = 10


# --- pieces ---------------------------------------------------------------------------------------


def flat_positions(batch: Slices):
    """(s_t, a_t, s_{t+1}, G_t) of all h positions, flattened to M = B*h rows (row = b*h + t)."""
    chex.assert_rank([batch.obs, batch.action], 3)
    b, h = batch.action.shape[:2]
    obs = batch.obs[:, :h].reshape(b * h, -1)
    next_obs = batch.obs[:, 1:].reshape(b * h, -1)
    return obs, batch.action.reshape(b * h, -1), next_obs, batch.mc_return.reshape(b * h)


def log_box_volume(low, high) -> chex.Array:
    """log prod_i (high_i - low_i): minus the log-density of the uniform distribution on the box."""
    return jnp.sum(jnp.log(high - low))


def uniform_actions(key, num: int, rows: int, low, high) -> chex.Array:
    """[num, rows, A] actions uniform in the box."""
    return jax.random.uniform(key, (num, rows) + low.shape, minval=low, maxval=high)


def policy_actions(nets, actor_params, obs, key, num: int):
    """``num`` samples a ~ pi(.|s) per row of obs [M, D]: actions [num, M, A] and log pi [num, M].

    Gradients are stopped: in the critic loss the actor is a fixed sampler.
    """
    keys = jax.random.split(key, num)
    acts, logp = jax.vmap(lambda k: sample_action(nets, actor_params, obs, k))(keys)
    return jax.lax.stop_gradient(acts), jax.lax.stop_gradient(logp)


def q_at(nets, critic_params, obs, actions):
    """Q_j(s, a_k) for actions [n, M, A] at obs [M, D]: [N, n, M]."""
    obs = jnp.broadcast_to(obs[None], actions.shape[:2] + obs.shape[-1:])
    return nets.critic.apply(critic_params, obs, actions)


def no_entropy_bootstrap(target_critic_params, next_obs, key, *, nets, actor_params):
    """min_j Qbar_j(s', a'), a' ~ pi(.|s'): the bootstrap of CQL / CalQL / MCQ (no -alpha log pi term)."""
    next_action, _ = sample_action(nets, actor_params, next_obs, key)
    return ensemble_min(nets.critic.apply(target_critic_params, next_obs, next_action))


def no_entropy_targets(batch: Slices, key, *, nets, target_critic_params, actor_params, gamma: float):
    """[B, h] targets R[t] = r_t + gamma R[t+1], R[h-1] = r_{h-1} + gamma min_j Qbar_j(s_h, a'); gradient stopped."""
    bootstrap = no_entropy_bootstrap(target_critic_params, batch.obs[:, -1], key, nets=nets, actor_params=actor_params)
    return jax.lax.stop_gradient(h_step_targets(batch.reward, bootstrap, gamma))


def cql_h_penalty(q_rand, q_pi, logp_pi, q_data, log_volume):
    """Per-critic CQL-H penalty [N] (see the module docstring).

    Args:
      q_rand: [N, n, M] Q of uniform actions; q_pi: [N, n, M] Q of policy actions; logp_pi: [n, M];
      q_data: [N, M] Q of the dataset actions; log_volume: log of the box volume.
    Returns:
      (penalty [N], pushed-up value [N, M], the logsumexp term).
    """
    chex.assert_rank([q_rand, q_pi, logp_pi, q_data], [3, 3, 2, 2])
    chex.assert_equal_shape([q_rand, q_pi])
    n = q_rand.shape[1] + q_pi.shape[1]
    cat = jnp.concatenate([q_rand + log_volume, q_pi - logp_pi[None]], axis=1)  # [N, 2n, M]
    lse = jax.nn.logsumexp(cat, axis=1) - jnp.log(float(n))  # [N, M]
    return jnp.mean(lse - q_data, axis=-1), lse


def cql_rho_penalty(q_pi, q_data):
    """Per-critic CQL-rho penalty [N]: mean_s [(1/n) sum_k softmax_k(Q) Q_k - Q(s, a)] (reference scaling)."""
    chex.assert_rank([q_pi, q_data], [3, 2])
    weighted = jnp.mean(jax.nn.softmax(q_pi, axis=1) * q_pi, axis=1)  # [N, M]
    return jnp.mean(weighted - q_data, axis=-1), weighted


# --- the critic loss ------------------------------------------------------------------------------


def cql_critic_loss(
    critic_params,
    batch: Slices,
    key,
    *,
    nets,
    target_critic_params,
    actor_params,
    gamma: float,
    variant: str = "h",
    weight: float = CQL_WEIGHT,
    num_actions: int = CQL_NUM_ACTIONS,
):
    """L = sum_j [ mean_{b,t} (Q_j(s_t,a_t) - R_t)^2 + w P_j ]; ``variant`` is ``"h"`` or ``"rho"``."""
    if variant not in ("h", "rho"):
        raise ValueError(f"unknown CQL variant {variant!r}; valid: 'h', 'rho'")
    k_td, k_unif, k_pi = jax.random.split(key, 3)
    targets = no_entropy_targets(
        batch, k_td, nets=nets, target_critic_params=target_critic_params, actor_params=actor_params, gamma=gamma
    )
    q = slice_q(nets, critic_params, batch)  # [N, B, h]
    td = critic_regression_loss(q, targets)
    obs, _, _, _ = flat_positions(batch)
    q_data = q.reshape(q.shape[0], -1)  # [N, M], row b*h + t as in flat_positions
    a_pi, logp_pi = policy_actions(nets, actor_params, obs, k_pi, num_actions)
    q_pi = q_at(nets, critic_params, obs, a_pi)
    if variant == "h":
        a_rand = uniform_actions(k_unif, num_actions, obs.shape[0], nets.low, nets.high)
        q_rand = q_at(nets, critic_params, obs, a_rand)
        penalty, pushed = cql_h_penalty(q_rand, q_pi, logp_pi, q_data, log_box_volume(nets.low, nets.high))
    else:
        penalty, pushed = cql_rho_penalty(q_pi, q_data)
    loss = td + weight * jnp.sum(penalty)
    return loss, {
        "critic_loss": loss,
        "td_loss": td,
        "cql_penalty": penalty.mean(),
        "cql_pushed_q": pushed.mean(),
        "q_mean": q.mean(),
        "target_mean": targets.mean(),
    }


__all__ = [
    "CQL_WEIGHT",
    "CQL_NUM_ACTIONS",
    "flat_positions",
    "log_box_volume",
    "uniform_actions",
    "policy_actions",
    "q_at",
    "no_entropy_bootstrap",
    "no_entropy_targets",
    "cql_h_penalty",
    "cql_rho_penalty",
    "cql_critic_loss",
]
