"""The TD3 versions of strategies A and C: the hybrid TD3 agent behind ``--algo td3`` with any variant name.

The reference's ``IBRL_TD3``, ``CHEQ_TD3`` and ``RESRL_TD3`` (``agents/ibrl.py``, ``agents/cheq.py``,
``agents/residual_rl.py``) and TD3 with prefill / aux-BC (``ActorCriticAgent.update``, ``TD3Agent.update_actor``)
as one agent, :class:`HybridTD3`, that :class:`rdrl_jax.hybrid.sac.HybridTrainer` runs exactly as it runs
:class:`rdrl_jax.hybrid.sac.HybridSAC` (same config fields for the mixers and aux-BC, same state fields
``actor_params`` / ``critic_params`` / ``prior_params`` / ``hparams``, same ``make_mixer``). Per mixer:

* **none**: TD3 (``agents.td3``): targets min_j Qbar_j(s', clip(mu_bar(s') + clipped noise)).
* **ibrl**: acts with a_il if min_pair Q(s, a_il) > min_pair Q(s, a_rl + noise) (``mixers.ibrl``); the target is
  max(min_pair Qbar(s', a_il'), min_pair Qbar(s', a_rl')) with a_rl' the smoothed target action (no entropy).
* **cheq**: a = lambda (mu([s, lambda]) + noise) + (1 - lambda) a_il; the target is the min over a random
  k-subset (k in [2, N]) of Qbar([s', lambda'], a_rl'), and each critic's loss carries a Bernoulli(0.8) weight.
* **resrl**: a = scale(a_il_raw + r), r = tanh(MLP([s, a_il_raw])) with a zero-initialised output layer (the
  reference zeroes the last layer of the actor and its target), explored as clip(r + noise, -1, 1); the target
  uses r' = clip(r_bar' + clipped noise, -1, 1). The actor is frozen for the burn-in, as for SAC. (The reference
  clips the raw residual to the env's action box, which is [-1, 1] on the joint dimensions; here the residual's
  own unit box is used on every dimension, so a [0, 0.81] gripper keeps negative residuals.)

The actor loss is -mean reduce_j Q_j(s, a_pi(s)) (min over the critics by default, TD3Config.actor_q), with
aux-BC: lambda * that + MSE(mu(s_off), a_off) (residual RL: MSE(r([s_off, a_il_raw]), a_off_raw - a_il_raw)),
lambda = bc_alpha / mean Q(s_off, a_off) (``losses.auxbc``); ``bc_weight`` blends it with the plain loss so that
prefill variants with and without aux-BC share one program, as for SAC.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rdrl_jax import mixers
from rdrl_jax.agents.sac import make_nets
from rdrl_jax.agents.td3 import TD3, TD3Config, TD3State
from rdrl_jax.hybrid.parts import HYBRID_TRACED, HybridOptions, HybridParts, check_options, prior_network
from rdrl_jax.losses import auxbc as auxbc_losses
from rdrl_jax.losses.common import flatten_positions
from rdrl_jax.losses.sac import h_step_critic_loss
from rdrl_jax.losses.td3 import deterministic_action, exploration_action, reduce_q, smoothed_action
from rdrl_jax.networks import DeterministicActor, box_to_unit
from rdrl_jax.types import HybridBatch


@struct.dataclass
class HybridTD3State(TD3State):
    prior_params: Any = None  # the frozen control prior (deterministic BC actor); None without a mixer


@dataclasses.dataclass(frozen=True)
class HybridTD3Config(TD3Config, HybridOptions):
    """TD3 plus the strategy-A/C options of one variant; the same fields as ``hybrid.sac.HybridSACConfig``."""

    def __post_init__(self):
        super().__post_init__()
        check_options(self)


@dataclasses.dataclass(frozen=True)
class HybridTD3(HybridParts, TD3):
    """TD3 with one variant's mixer targets, actor inputs and aux-BC; build with ``HybridTD3.build``."""

    TRACED = TD3.TRACED + HYBRID_TRACED

    @classmethod
    def build(cls, config: HybridTD3Config, obs_size: int, action_size: int, low, high) -> HybridTD3:
        nets = make_nets(
            config,
            action_size,
            low,
            high,
            actor=DeterministicActor,
            zero_init_output=mixers.learning(config.mixer).residual,
        )
        prior = prior_network(config, action_size)
        return cls(config, nets, obs_size, action_size, optax.adam(1.0), optax.adam(1.0), prior_net=prior)

    def init(self, key) -> HybridTD3State:
        actor_params, critic_params, prior_params = self.init_networks(key)
        return HybridTD3State(
            actor_params,
            critic_params,
            actor_params,
            critic_params,
            self.actor_tx.init(actor_params),
            self.critic_tx.init(critic_params),
            jnp.zeros((), jnp.int32),
            self.init_hparams(),
            prior_params=prior_params,
        )

    # --- policies ------------------------------------------------------------------------------
    def _residual(self, actor_params, prior_params, obs):
        """(a_il, r): the prior's action and the residual actor's raw output in [-1, 1] at [s, a_il_raw]."""
        a_il = self.prior_action(prior_params, obs)
        return a_il, self.nets.actor.apply(
            actor_params, mixers.residual_input(obs, a_il, self.nets.low, self.nets.high)
        )

    def policy_action(self, actor_params, prior_params, obs):
        """The deterministic action the critic sees for a batch of (critic) observations; residual: a_il + r."""
        if self.learning.residual:
            a_il, r = self._residual(actor_params, prior_params, obs)
            return mixers.residual_compose(a_il, r, self.nets.low, self.nets.high)
        return deterministic_action(self.nets, actor_params, obs)

    def target_action(self, target_actor_params, prior_params, next_obs, key):
        """Target policy smoothing of the (mixed) target action: noise on mu_bar (or on the raw residual)."""
        c = self.config
        if self.learning.residual:
            a_il, r = self._residual(target_actor_params, prior_params, next_obs)
            r = smoothed_action(
                r, key, low=-1.0, high=1.0, noise=c.target_noise, noise_clip=c.noise_clip, units=c.noise_units
            )
            return mixers.residual_compose(a_il, r, self.nets.low, self.nets.high)
        mu = deterministic_action(self.nets, target_actor_params, next_obs)
        return smoothed_action(
            mu,
            key,
            low=self.nets.low,
            high=self.nets.high,
            noise=c.target_noise,
            noise_clip=c.noise_clip,
            units=c.noise_units,
        )

    def make_mixer(self) -> mixers.Mixer:
        """The mixer of this variant, from this agent's policy functions (single observations)."""
        c = self.config

        def res_explore(p, o, k):
            return exploration_action(
                self.nets.actor.apply(p, o), k, low=-1.0, high=1.0, noise=c.exploration_noise, units=c.noise_units
            )

        def res_eval(p, o, k):
            return self.nets.actor.apply(p, o)

        policies = mixers.Policies(self.explore_policy, self.eval_policy, res_explore, res_eval)
        return self.learning.make(policies, self.prior_action, self.q_values, self.nets.low, self.nets.high, c)

    # --- objectives ------------------------------------------------------------------------------
    def critic_objective(self, critic_params, state: HybridTD3State, batch: HybridBatch, key):
        """h-step Bellman regression with the mixer's bootstrap at s_h (no entropy term: TD3)."""
        rl = batch.rl
        k_act, k_sub, k_mask, k_k = jax.random.split(key, 4)
        next_obs = rl.obs[:, -1]
        a_next = self.target_action(state.target_actor_params, state.prior_params, next_obs, k_act)
        q_next = self.q_values(state.target_critic_params, next_obs, a_next)  # [N, B]
        v, mask = self.mixer_bootstrap(state, q_next, next_obs, (k_sub, k_mask, k_k))
        return h_step_critic_loss(self.nets, critic_params, rl, v, state.hparams["gamma"], mask)

    def bc_prediction(self, actor_params, prior_params, obs, action):
        """(prediction, target) of aux-BC: (mu(s), a) or, for residual RL, (r([s, a_il_raw]), a_raw - a_il_raw)."""
        if self.learning.residual:
            a_il, r = self._residual(actor_params, prior_params, obs)
            low, high = self.nets.low, self.nets.high
            return r, box_to_unit(action, low, high) - box_to_unit(a_il, low, high)
        return deterministic_action(self.nets, actor_params, obs), action

    def actor_objective(self, actor_params, state: HybridTD3State, batch: HybridBatch, key):
        del key
        obs = flatten_positions(batch.rl)
        q_pi = reduce_q(
            self.q_values(state.critic_params, obs, self.policy_action(actor_params, state.prior_params, obs)),
            self.config.actor_q,
        )
        plain = -jnp.mean(q_pi)
        if not self.config.auxbc:
            return plain, {"actor_loss": plain}
        lam, w, pred, target = self.aux_bc_terms(actor_params, state, batch)
        loss, extra = auxbc_losses.aux_bc_actor_loss(q_pi, jnp.zeros_like(q_pi), 0.0, pred, target, lam)
        loss = w * loss + (1.0 - w) * plain  # w = 1: aux-BC; w = 0: TD3's loss exactly
        return loss, {"actor_loss": loss, **extra}


__all__ = ["HybridTD3", "HybridTD3Config", "HybridTD3State"]
