"""What the hybrid SAC and hybrid TD3 agents share: the strategy-A/C options of a variant and the agent-side pieces
that do not depend on the online algorithm.

* :class:`HybridOptions`: the mixer, aux-BC and prior fields of ``hybrid.sac.HybridSACConfig`` and
  ``hybrid.td3.HybridTD3Config`` (the same names and defaults on both, so a variant maps onto either).
* :class:`HybridParts`: a mixin for the agents: input sizes (CHEQ appends lambda; the residual actor also sees
  a_il), the frozen prior's action, the mixer's bootstrap at s_h (``mixers.Learning.bootstrap``), aux-BC's
  offline terms and the residual burn-in of the actor step. The algorithm-specific parts (policies, targets,
  the actor loss) stay in each agent.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from rdrl_jax import mixers
from rdrl_jax.losses import auxbc as auxbc_losses
from rdrl_jax.networks import DeterministicActor, body_of, scale_to_box

# The traced scalars the hybrids add to their algorithm's: bc_weight in [0, 1] blends the aux-BC actor loss with
# the plain one, so prefill variants with and without aux-BC can share one program (weight 1 and 0).
HYBRID_TRACED = ("bc_alpha", "bc_weight")


@dataclasses.dataclass(frozen=True)
class HybridOptions:
    mixer: str = "none"  # none | ibrl | cheq | resrl
    auxbc: bool = False  # the program computes the aux-BC term (its weight is the traced ``bc_weight``)
    bc_alpha: float = auxbc_losses.BC_ALPHA
    bc_weight: float = 1.0  # 1: the aux-BC loss; 0: the plain actor loss (only read when ``auxbc``)
    bc_lambda: str = "faithful"  # faithful | abs
    ibrl_subset: int = mixers.IBRL_SUBSET
    cheq_mask_p: float = mixers.CHEQ_MASK_P
    cheq_u_low: float = mixers.CHEQ_U_LOW
    cheq_u_high: float = mixers.CHEQ_U_HIGH
    cheq_lam_low: float = mixers.CHEQ_LAM_LOW
    cheq_lam_high: float = mixers.CHEQ_LAM_HIGH
    cheq_lam_start: float = mixers.CHEQ_LAM_START
    cheq_lam_offline: float = mixers.CHEQ_LAM_OFFLINE
    actor_burn_in_updates: int = 0  # gradient steps with the actor (and alpha) frozen: residual RL's burn-in
    prior_hidden: tuple | None = None  # the BC prior's hidden widths (default: ``hidden``)


def check_options(config: HybridOptions) -> None:
    """Raises ValueError on an unknown mixer or aux-BC lambda form (the configs' ``__post_init__``)."""
    if config.mixer not in mixers.MIXERS:
        raise ValueError(f"unknown mixer {config.mixer!r}; valid: {', '.join(mixers.MIXERS)}")
    if config.bc_lambda not in auxbc_losses.BC_LAMBDA_FORMS:
        raise ValueError(
            f"unknown aux-BC lambda form {config.bc_lambda!r}; valid: {', '.join(auxbc_losses.BC_LAMBDA_FORMS)}"
        )


def prior_network(config: HybridOptions, action_size: int) -> DeterministicActor:
    """The frozen control prior: a deterministic BC actor (the reference's ``BC_DET``) of ``prior_hidden``."""
    return DeterministicActor(action_size, tuple(config.prior_hidden or config.hidden), body=body_of(config))


@dataclasses.dataclass(frozen=True)
class HybridParts:
    """Mixin of ``HybridSAC`` / ``HybridTD3`` (listed before the algorithm's class, so ``actor_step`` wraps it).

    Holds ``prior_net`` (``prior_network``); needs the agent's ``config`` (a :class:`HybridOptions`), ``nets``,
    ``obs_size`` and ``action_size``.
    """

    prior_net: Any = None

    @property
    def mixer_name(self) -> str:
        return self.config.mixer

    @property
    def learning(self) -> mixers.Learning:
        """The mixer's learning side (``mixers.LEARNING``): its hooks replace any test of the mixer's name."""
        return mixers.learning(self.config.mixer)

    @property
    def critic_obs_size(self) -> int:
        return self.obs_size + self.learning.obs_extra

    @property
    def actor_obs_size(self) -> int:
        return self.critic_obs_size + (self.action_size if self.learning.residual else 0)

    def init_networks(self, key):
        """(actor, critic, prior) parameters at the hybrid input sizes; prior None without a mixer."""
        k_a, k_c, k_p = jax.random.split(key, 3)
        actor_params = self.nets.actor.init(k_a, jnp.zeros((1, self.actor_obs_size)))
        critic_params = self.nets.critic.init(
            k_c, jnp.zeros((1, self.critic_obs_size)), jnp.zeros((1, self.action_size))
        )
        prior_params = self.prior_net.init(k_p, jnp.zeros((1, self.obs_size))) if self.learning.mixes else None
        return actor_params, critic_params, prior_params

    def prior_action(self, prior_params, obs):
        """a_il = the frozen deterministic prior's action, scaled to the box (gradients stopped)."""
        mu = self.prior_net.apply(jax.lax.stop_gradient(prior_params), obs)
        return scale_to_box(mu, self.nets.low, self.nets.high)

    def q_values(self, critic_params, obs, action):
        return self.nets.critic.apply(critic_params, obs, action)

    def mixer_bootstrap(self, state, q_next, next_obs, keys):
        """(value at s_h [B], per-critic loss weights or None): the mixer's bootstrap of the target critics'
        values ``q_next`` [N, B] (IBRL also values the prior's action at s_h, computed only if it asks)."""

        def q_prior():
            return self.q_values(state.target_critic_params, next_obs, self.prior_action(state.prior_params, next_obs))

        return self.learning.bootstrap(q_next, q_prior, keys, self.config)

    def aux_bc_terms(self, actor_params, state, batch):
        """(lambda, weight, prediction, target) of aux-BC on the batch's offline slices (``losses.auxbc``)."""
        off = batch.offline
        h = off.action.shape[1]
        obs_off = off.obs[:, :h].reshape(-1, off.obs.shape[-1])
        act_off = off.action.reshape(-1, off.action.shape[-1])
        lam = auxbc_losses.bc_lambda(
            self.q_values(state.critic_params, obs_off, act_off), state.hparams["bc_alpha"], self.config.bc_lambda
        )
        w = state.hparams["bc_weight"]
        # Weight 0: lambda is zeroed first, so an inf/NaN lambda cannot reach the gradient as 0 * inf.
        lam = jnp.where(w > 0, lam, 0.0)
        pred, target = self.bc_prediction(actor_params, state.prior_params, obs_off, act_off)
        return lam, w, pred, target

    def actor_step(self, state, batch, key):
        """The algorithm's actor step, frozen for the first ``actor_burn_in_updates`` gradient steps."""
        new, aux = super().actor_step(state, batch, key)
        if self.config.actor_burn_in_updates <= 0:
            return new, aux
        active = state.steps >= self.config.actor_burn_in_updates
        return jax.tree.map(lambda n, o: jnp.where(active, n, o), new, state), aux
