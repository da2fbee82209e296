"""Losses as small pure functions (rlax style); importable by other JAX code.

Each family has its own module: ``sac``, ``td3`` (and the offline ones, ``bc``, ``cql``, ``calql``, ``mcq``).
"""

from rdrl_jax.losses.common import critic_regression_loss, ensemble_min, h_step_targets, polyak
from rdrl_jax.losses.sac import ActorCriticNets, sac_actor_loss, sac_bootstrap, sac_critic_loss, temperature_loss
from rdrl_jax.losses.td3 import td3_actor_loss, td3_bootstrap, td3_critic_loss, td3_target_action

__all__ = [
    "ActorCriticNets",
    "critic_regression_loss",
    "ensemble_min",
    "h_step_targets",
    "polyak",
    "sac_actor_loss",
    "sac_bootstrap",
    "sac_critic_loss",
    "temperature_loss",
    "td3_actor_loss",
    "td3_bootstrap",
    "td3_critic_loss",
    "td3_target_action",
]

# Offline losses: behaviour cloning, CQL-H / CQL-rho, Cal-QL, MCQ.
from rdrl_jax.losses.bc import BC_LOSSES, bc_gaussian_nll_loss, bc_mse_loss, bc_tanh_mean_loss, tanh_gaussian_log_prob
from rdrl_jax.losses.calql import calibrate, calql_critic_loss, calql_penalty
from rdrl_jax.losses.cql import cql_critic_loss, cql_h_penalty, cql_rho_penalty, no_entropy_targets
from rdrl_jax.losses.mcq import mcq_critic_loss

__all__ += [
    "BC_LOSSES",
    "bc_gaussian_nll_loss",
    "bc_mse_loss",
    "bc_tanh_mean_loss",
    "tanh_gaussian_log_prob",
    "calibrate",
    "calql_critic_loss",
    "calql_penalty",
    "cql_critic_loss",
    "cql_h_penalty",
    "cql_rho_penalty",
    "no_entropy_targets",
    "mcq_critic_loss",
]
