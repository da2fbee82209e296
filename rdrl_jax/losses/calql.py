"""Calibrated Q-learning, Cal-QL (Nakamoto et al. 2023, arXiv:2303.05479), as a pure critic loss.

The CQL-H penalty (see ``losses.cql``) over 3n sampled actions per state: n uniform actions u_k, n actions
a_k ~ pi(.|s) and n actions a'_k ~ pi(.|s'), where the policy-action Q values are floored by the Monte-Carlo
return-to-go G of the dataset transition (the "calibration", eq. 5 of the Cal-QL paper):

  Qf_j(s, a) = max(Q_j(s, a), G),
  P_j = mean_s [ log( 1/(3n) [ sum_k e^{Q_j(s,u_k) + log vol} + sum_k e^{Qf_j(s,a_k) - log pi(a_k|s)}
                               + sum_k e^{Qf_j(s,a'_k) - log pi(a'_k|s')} ] ) - Q_j(s, a) ],
  L = sum_j [ mean (Q_j(s_t, a_t) - R_t)^2 + w P_j ],   R without the entropy term.

As in the official Cal-QL code (JaxCQL ``conservative_sac.py``) and the paper's reference code, the next-state
actions a'_k are evaluated at the *current* state s, Q_j(s, a'_k), with log pi(a'_k | s'); the uniform actions
are not floored. The floor is applied before the importance weights, so the gradient of a floored entry with
respect to the critic is zero. Defaults: w = 5, n = 10 (30 samples per state).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import critic_regression_loss
from rdrl_jax.losses.cql import (
    CQL_NUM_ACTIONS,
    CQL_WEIGHT,
    flat_positions,
    log_box_volume,
    no_entropy_targets,
    policy_actions,
    q_at,
    uniform_actions,
)
from rdrl_jax.losses.sac import slice_q
from rdrl_jax.types import Slices


def calibrate(q, lower_bound):
    """max(Q, G): q [N, n, M] floored by the Monte-Carlo returns [M] (Cal-QL eq. 5)."""
    chex.assert_rank([q, lower_bound], [3, 1])
    return jnp.maximum(q, lower_bound[None, None])


def calql_penalty(q_rand, q_pi, logp_pi, q_next_pi, logp_next_pi, q_data, mc_return, log_volume):
    """Per-critic Cal-QL penalty [N]; also returns the pushed-up value [N, M] and the fraction floored.

    Args:
      q_rand, q_pi, q_next_pi: [N, n, M]; logp_pi, logp_next_pi: [n, M]; q_data: [N, M]; mc_return: [M].
    """
    chex.assert_equal_shape([q_rand, q_pi, q_next_pi])
    chex.assert_equal_shape([logp_pi, logp_next_pi])
    below = 0.5 * (jnp.mean(q_pi < mc_return[None, None]) + jnp.mean(q_next_pi < mc_return[None, None]))
    cat = jnp.concatenate(
        [
            q_rand + log_volume,
            calibrate(q_pi, mc_return) - logp_pi[None],
            calibrate(q_next_pi, mc_return) - logp_next_pi[None],
        ],
        axis=1,
    )  # [N, 3n, M]
    lse = jax.nn.logsumexp(cat, axis=1) - jnp.log(float(cat.shape[1]))
    return jnp.mean(lse - q_data, axis=-1), lse, below


def calql_critic_loss(
    critic_params,
    batch: Slices,
    key,
    *,
    nets,
    target_critic_params,
    actor_params,
    gamma: float,
    weight: float = CQL_WEIGHT,
    num_actions: int = CQL_NUM_ACTIONS,
):
    """TD regression (no entropy term) plus w times the Cal-QL penalty, summed over critics."""
    k_td, k_unif, k_pi, k_next = jax.random.split(key, 4)
    targets = no_entropy_targets(
        batch, k_td, nets=nets, target_critic_params=target_critic_params, actor_params=actor_params, gamma=gamma
    )
    q = slice_q(nets, critic_params, batch)
    td = critic_regression_loss(q, targets)
    obs, _, next_obs, mc = flat_positions(batch)
    q_data = q.reshape(q.shape[0], -1)
    a_rand = uniform_actions(k_unif, num_actions, obs.shape[0], nets.low, nets.high)
    a_pi, logp_pi = policy_actions(nets, actor_params, obs, k_pi, num_actions)
    a_next, logp_next = policy_actions(nets, actor_params, next_obs, k_next, num_actions)
    penalty, pushed, below = calql_penalty(
        q_at(nets, critic_params, obs, a_rand),
        q_at(nets, critic_params, obs, a_pi),
        logp_pi,
        q_at(nets, critic_params, obs, a_next),
        logp_next,
        q_data,
        jax.lax.stop_gradient(mc),
        log_box_volume(nets.low, nets.high),
    )
    loss = td + weight * jnp.sum(penalty)
    return loss, {
        "critic_loss": loss,
        "td_loss": td,
        "cql_penalty": penalty.mean(),
        "cql_pushed_q": pushed.mean(),
        "calql_bound_rate": below,
        "q_mean": q.mean(),
        "target_mean": targets.mean(),
    }


__all__ = ["calibrate", "calql_penalty", "calql_critic_loss"]
