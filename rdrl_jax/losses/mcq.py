"""Monte-Carlo Q regression (the paper's MCQ value pretraining), as a pure critic loss.

Each critic regresses Q_j(s_t, a_t) on the discounted Monte-Carlo return-to-go of the dataset episode,
G_t = sum_{k>=t} gamma^(k-t) r_k; with probability eps_b (0.1 in the reference, ``mcq_bootstrap_epsilon``)
per gradient step the whole batch uses the h-step TD target without entropy instead,
R[h-1] = r_{h-1} + gamma min_j Qbar_j(s_h, a'), a' ~ pi(.|s_h):

  y = R if xi < eps_b else G,  xi ~ U[0, 1) once per call;   L = sum_j mean_{b,t} (Q_j(s_t, a_t) - y_t)^2.

The actor of MCQ is SAC's without entropy, L_pi = -mean min_j Q_j(s, a), a ~ pi(.|s)
(``sac_actor_loss(..., use_entropy=False)``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import critic_regression_loss
from rdrl_jax.losses.cql import no_entropy_targets
from rdrl_jax.losses.sac import slice_q
from rdrl_jax.types import Slices

MCQ_BOOTSTRAP_PROB = 0.1


def mcq_critic_loss(
    critic_params,
    batch: Slices,
    key,
    *,
    nets,
    target_critic_params,
    actor_params,
    gamma: float,
    bootstrap_prob: float = MCQ_BOOTSTRAP_PROB,
):
    """Regression on G_t, or (with probability ``bootstrap_prob``) on the no-entropy TD target."""
    k_coin, k_td = jax.random.split(key)
    td_targets = no_entropy_targets(
        batch, k_td, nets=nets, target_critic_params=target_critic_params, actor_params=actor_params, gamma=gamma
    )
    use_td = jax.random.uniform(k_coin) < bootstrap_prob
    targets = jax.lax.stop_gradient(jnp.where(use_td, td_targets, batch.mc_return))
    q = slice_q(nets, critic_params, batch)
    loss = critic_regression_loss(q, targets)
    return loss, {
        "critic_loss": loss,
        "q_mean": q.mean(),
        "target_mean": targets.mean(),
        "mcq_bootstrapped": use_td.astype(jnp.float32),
    }


__all__ = ["MCQ_BOOTSTRAP_PROB", "mcq_critic_loss"]
