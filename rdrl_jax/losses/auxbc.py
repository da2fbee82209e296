"""The auxiliary BC actor term of strategy A (reference ``SACAgent.update_actor`` / ``TD3Agent.update_actor`` with
``use_auxiliary_bc_loss``), as pure functions::

    L = lambda * mean_s(-Q_pi(s)) + MSE(pi_det(s_off), a_off) [+ alpha * mean_s log pi(a|s), SAC only],
    lambda = bc_alpha / mean_{j, off} Q_j(s_off, a_off)                  ("faithful", the default)
    lambda = bc_alpha / mean_{j, off} |Q_j(s_off, a_off)|                ("abs", TD3+BC's form)

bc_alpha = 2.5 (Fujimoto & Gu 2021). The reference has no absolute value, so lambda flips sign (the RL term then
*minimises* Q) and blows up when the offline Q values are negative or near zero; "abs" keeps the sign. (TD3+BC
itself normalises by |Q(s, pi(s))| on the RL batch; here both forms use the offline pairs as the reference does.)
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

BC_ALPHA = 2.5  # reference bc_loss_alpha
BC_LAMBDA_FORMS = ("faithful", "abs")


def bc_lambda(q_off: chex.Array, bc_alpha: float = BC_ALPHA, form: str = "faithful") -> chex.Array:
    """The RL-term weight of aux-BC: bc_alpha / mean Q(s_off, a_off) ("faithful") or / mean |Q| ("abs").

    ``q_off``: [N, B] critic values of the offline pairs; the mean is over critics and pairs (reference
    ``self.Q(obs, actions)[0].mean()``). Gradients are stopped (the reference computes it under no_grad).
    """
    if form not in BC_LAMBDA_FORMS:
        raise ValueError(f"unknown aux-BC lambda form {form!r}; valid: {', '.join(BC_LAMBDA_FORMS)}")
    q = jnp.abs(q_off) if form == "abs" else q_off
    return jax.lax.stop_gradient(bc_alpha / jnp.mean(q))


def aux_bc_actor_loss(
    q_pi: chex.Array, log_prob: chex.Array, alpha, bc_pred: chex.Array, bc_target: chex.Array, lam
) -> tuple[chex.Array, dict]:
    """L = lam * mean(-q_pi) + mean((bc_pred - bc_target)^2) + alpha * mean(log_prob).

    q_pi: [B] min-over-critics Q of the policy's actions on the RL batch; bc_pred/bc_target: [B_off, A].
    A deterministic actor (TD3) passes alpha = 0 (its log_prob is then ignored).
    """
    chex.assert_equal_shape([bc_pred, bc_target])
    bc = jnp.mean((bc_pred - jax.lax.stop_gradient(bc_target)) ** 2)
    rl = -jnp.mean(q_pi)
    loss = lam * rl + bc + alpha * jnp.mean(log_prob)
    return loss, {"bc_loss": bc, "bc_lambda": lam, "rl_loss": rl}


__all__ = ["BC_ALPHA", "BC_LAMBDA_FORMS", "bc_lambda", "aux_bc_actor_loss"]
