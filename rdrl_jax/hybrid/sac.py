"""Strategy A (prefill, aux-BC, the offline data source) and the hybrid SAC agent/trainer that runs every variant.

* **prefill** (RLPD, Ball et al. 2023): each update batch is ``batch_size`` online slices followed by
  ``offline_batch`` offline slices (1024 + 1024 in the paper), with 5 critics and UTD 5 (set by
  ``rdrl_jax.variants``). Reference: ``ActorCriticAgent.update`` with ``use_offline_data_for_rl``.
* **auxbc**: the actor loss gains a BC term on a batch of offline slices (reference ``SACAgent.update_actor``)::

      L = lambda * mean_s(-min_j Q_j(s, a)) + MSE(pi_det(s_off), a_off) + alpha * mean_s log pi(a|s),
      lambda = bc_alpha / mean_{j, off} Q_j(s_off, a_off)                  ("faithful", the default)
      lambda = bc_alpha / mean_{j, off} |Q_j(s_off, a_off)|                ("abs", TD3+BC's form)

  bc_alpha = 2.5 (Fujimoto & Gu 2021). The reference has no absolute value, so lambda flips sign (the RL term
  then *minimises* Q) and blows up when the offline Q values are negative or near zero; "abs" keeps the sign.
  (TD3+BC itself normalises by |Q(s, pi(s))| on the RL batch; here both forms use the offline pairs as the
  reference does.) With residual RL the BC target is the residual a_off - a_il (in [-1, 1] units). The pure
  pieces (``bc_lambda``, ``aux_bc_actor_loss``) are in ``rdrl_jax.losses.auxbc``.
* **data source** (``rdrl_jax.offline_data``): ``demos`` (the dataset, in an offline ring of ``offline_capacity``
  = 10,000 transitions) or ``rollout`` (``rollout_steps`` = 50,000 env steps of the pretrained stochastic policy,
  collected before training and not counted as online steps, into the same kind of ring: the most recent 10,000
  transitions stay). Reference: ``OnlineTrainer.__init__`` and
  ``rollout_and_fill_traj_buffer(fill_offline_buffer=True)``.

The hybrid agent (:class:`HybridSAC`) adds to SAC the mixer-specific targets and actor inputs of
``rdrl_jax.mixers`` (IBRL's max target, CHEQ's Bernoulli mask and random-k targets, residual RL's
[s, a_il] actor, zero-initialised output and actor/alpha burn-in) and aux-BC, through each mixer's learning hooks
(``mixers.LEARNING``); the frozen control prior (a deterministic BC actor, the reference's ``BC_DET``) lives in its
state. :class:`HybridTrainer` adds the mixed acting (``Trainer.act``), the mixer's per-env state
(``SeedState.extras``: CHEQ's lambda) and the prefill/aux-BC batches, for HybridSAC and ``hybrid.td3.HybridTD3``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rdrl_jax import defaults, mixers, replay
from rdrl_jax.agents.sac import SAC, SACConfig, SACState, make_nets
from rdrl_jax.driver import updates_between
from rdrl_jax.hybrid.parts import HYBRID_TRACED, HybridOptions, HybridParts, check_options, prior_network
from rdrl_jax.loop import SeedState, Trainer
from rdrl_jax.losses import auxbc as auxbc_losses
from rdrl_jax.losses.common import ensemble_min, flatten_positions
from rdrl_jax.losses.sac import h_step_critic_loss, sample_action
from rdrl_jax.networks import box_to_unit, deterministic_tanh_gaussian, sample_tanh_gaussian
from rdrl_jax.types import HybridBatch, Slices

PREFILL_BATCH = defaults.PREFILL_BATCH
# aux-BC's pure functions live in rdrl_jax.losses.auxbc; the names stay importable from here.
BC_ALPHA, BC_LAMBDA_FORMS = auxbc_losses.BC_ALPHA, auxbc_losses.BC_LAMBDA_FORMS
bc_lambda, aux_bc_actor_loss = auxbc_losses.bc_lambda, auxbc_losses.aux_bc_actor_loss


# --- the hybrid SAC agent ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class HybridSACConfig(SACConfig, HybridOptions):
    """SAC plus the strategy-A/C options of one variant (``hybrid.parts.HybridOptions``; static, hashable)."""

    def __post_init__(self):
        check_options(self)


@struct.dataclass
class HybridSACState(SACState):
    prior_params: Any = None  # the frozen control prior (deterministic BC actor); None without a mixer


@dataclasses.dataclass(frozen=True)
class HybridSAC(HybridParts, SAC):
    """SAC with one variant's mixer losses and aux-BC; build with ``HybridSAC.build``."""

    TRACED = SAC.TRACED + HYBRID_TRACED

    @classmethod
    def build(cls, config: HybridSACConfig, obs_size: int, action_size: int, low, high) -> HybridSAC:
        nets = make_nets(config, action_size, low, high, zero_init_output=mixers.learning(config.mixer).residual)
        prior = prior_network(config, action_size)
        # Unit step sizes: the learning rates are data in state.hparams (``SAC.TRACED``).
        return cls(
            config, nets, obs_size, action_size, optax.adam(1.0), optax.adam(1.0), optax.adam(1.0), prior_net=prior
        )

    def init(self, key) -> HybridSACState:
        actor_params, critic_params, prior_params = self.init_networks(key)
        log_alpha = jnp.asarray(jnp.log(self.config.init_alpha), jnp.float32)
        return HybridSACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt=self.actor_tx.init(actor_params),
            critic_opt=self.critic_tx.init(critic_params),
            alpha_opt=self.alpha_tx.init(log_alpha),
            steps=jnp.zeros((), jnp.int32),
            hparams=self.init_hparams(),
            prior_params=prior_params,
        )

    # --- policies ------------------------------------------------------------------------------
    def _residual_dist(self, actor_params, prior_params, obs):
        a_il = self.prior_action(prior_params, obs)
        mean, log_std = self.nets.actor.apply(
            actor_params, mixers.residual_input(obs, a_il, self.nets.low, self.nets.high)
        )
        return a_il, mean, log_std

    def policy_action(self, actor_params, prior_params, obs, key):
        """(the action the critic sees, log pi) for a batch of (critic) observations; residual: a_il + r."""
        if self.learning.residual:
            a_il, mean, log_std = self._residual_dist(actor_params, prior_params, obs)
            r, logp = sample_tanh_gaussian(mean, log_std, key, -1.0, 1.0)
            return mixers.residual_compose(a_il, r, self.nets.low, self.nets.high), logp
        return sample_action(self.nets, actor_params, obs, key)

    def make_mixer(self) -> mixers.Mixer:
        """The mixer of this variant, from this agent's policy functions (single observations)."""

        def res_explore(p, o, k):
            mean, log_std = self.nets.actor.apply(p, o)
            return sample_tanh_gaussian(mean, log_std, k, -1.0, 1.0)[0]

        def res_eval(p, o, k):
            return jnp.tanh(self.nets.actor.apply(p, o)[0])

        policies = mixers.Policies(self.explore_policy, self.eval_policy, res_explore, res_eval)
        return self.learning.make(
            policies, self.prior_action, self.q_values, self.nets.low, self.nets.high, self.config
        )

    # --- objectives ------------------------------------------------------------------------------
    def critic_objective(self, critic_params, state: HybridSACState, batch: HybridBatch, key):
        """h-step soft Bellman regression with the mixer's bootstrap at s_h.

        none/cheq: min_j Qbar_j(s', a') - alpha log pi(a'|s') (CHEQ: min over a random k-subset, k in [2, N],
        and a Bernoulli(p) weight per critic); ibrl: max(min_sub Qbar(s', a_il'), min_sub Qbar(s', a_rl'))
        - alpha log pi(a_rl'|s'); resrl: a' = a_il' + r', log pi of the residual.
        """
        rl = batch.rl
        k_act, k_sub, k_mask, k_k = jax.random.split(key, 4)
        next_obs = rl.obs[:, -1]
        a_next, logp_next = self.policy_action(state.actor_params, state.prior_params, next_obs, k_act)
        q_next = self.q_values(state.target_critic_params, next_obs, a_next)  # [N, B]
        v, mask = self.mixer_bootstrap(state, q_next, next_obs, (k_sub, k_mask, k_k))
        bootstrap = v - jnp.exp(state.log_alpha) * logp_next
        return h_step_critic_loss(self.nets, critic_params, rl, bootstrap, state.hparams["gamma"], mask)

    def bc_prediction(self, actor_params, prior_params, obs, action):
        """(prediction, target) of aux-BC: (pi_det(s), a) or, for residual RL, (r_det([s, a_il]), a_raw - a_il_raw)."""
        if self.learning.residual:
            a_il, mean, _ = self._residual_dist(actor_params, prior_params, obs)
            target = box_to_unit(action, self.nets.low, self.nets.high) - box_to_unit(
                a_il, self.nets.low, self.nets.high
            )
            return jnp.tanh(mean), target
        mean, _ = self.nets.actor.apply(actor_params, obs)
        return deterministic_tanh_gaussian(mean, self.nets.low, self.nets.high), action

    def actor_objective(self, actor_params, state: HybridSACState, batch: HybridBatch, key):
        obs = flatten_positions(batch.rl)
        action, logp = self.policy_action(actor_params, state.prior_params, obs, key)
        q_pi = ensemble_min(self.q_values(state.critic_params, obs, action))
        alpha = jax.lax.stop_gradient(jnp.exp(state.log_alpha))
        if self.config.auxbc:
            lam, w, pred, target = self.aux_bc_terms(actor_params, state, batch)
            loss, extra = aux_bc_actor_loss(q_pi, logp, alpha, pred, target, lam)
            # w = 1: the aux-BC loss, w = 0: SAC's loss, exactly (x + 0 * y == x for finite y).
            loss = w * loss + (1.0 - w) * jnp.mean(alpha * logp - q_pi)
        else:
            loss, extra = jnp.mean(alpha * logp - q_pi), {}
        return loss, {"actor_loss": loss, "log_prob": logp.mean(), "entropy": -logp.mean(), **extra}

    def alpha_log_prob(self, actor_params, state: HybridSACState, batch: HybridBatch, key):
        """log pi at the RL batch's positions under this variant's policy (residual RL: of r given [s, a_il])."""
        return self.policy_action(actor_params, state.prior_params, flatten_positions(batch.rl), key)[1]


def burn_in_updates(
    burn_in_env_steps: int, learning_starts: int, steps_per_iteration: int, updates_per_iteration: int
) -> int:
    """Gradient steps taken while the env-step counter is below ``burn_in_env_steps``.

    The reference gates the actor on ``global_step < resrl_critic_burn_in_steps`` (env steps); update bursts
    happen after every ``steps_per_iteration`` env steps from ``learning_starts`` on, so the same gate in
    gradient steps is (bursts at env steps E, learning_starts <= E < burn_in) x updates per burst.
    """
    return updates_between(
        steps_per_iteration, burn_in_env_steps - 1, learning_starts, steps_per_iteration, updates_per_iteration
    )


# --- the hybrid trainer ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class HybridTrainer(Trainer):
    """The online loop of one variant: mixed acting, CHEQ's lambda, prefill / aux-BC batches."""

    prefill: bool = False
    offline_batch: int = PREFILL_BATCH

    @property
    def mixer_name(self) -> str:
        return self.agent.config.mixer

    @property
    def learning(self) -> mixers.Learning:
        return mixers.learning(self.agent.config.mixer)

    @property
    def uses_offline(self) -> bool:
        return self.prefill or self.agent.config.auxbc

    @property
    def obs_size(self) -> int:
        return self.env.observation_size + self.learning.obs_extra

    def init_extras(self, env_state):
        return self.learning.init_extras(self.agent.config, self.config.num_envs)

    def mix_params(self, seed: SeedState, learning=True) -> mixers.MixParams:
        a = seed.agent
        return mixers.MixParams(a.actor_params, a.critic_params, a.prior_params, learning)

    def act(self, seed: SeedState, obs, key, learning):
        if not self.learning.mixes:
            return super().act(seed, obs, key, learning)
        mixer = self.agent.make_mixer()
        stateful = seed.extras is not None  # the mixer's per-env state (CHEQ's lambda) lives in seed.extras
        state = seed.extras if stateful else ()
        keys = jax.random.split(key, obs.shape[0])
        out, state = jax.vmap(mixer.act, (None, 0, 0, 0))(self.mix_params(seed, learning), obs, keys, state)
        if stateful:
            seed = seed.replace(extras=state)
        return out.executed, out.stored, out.obs, seed

    def end_episode_hook(self, seed: SeedState, final_obs, learning):
        if seed.extras is None:
            return final_obs, seed
        final, extras = self.learning.end_episode(final_obs, seed.extras, learning, self.agent.config)
        return final, seed.replace(extras=extras)

    def sample_offline(self, seed: SeedState, key) -> Slices:
        off = replay.sample_slices(seed.offline, key, self.offline_batch, self.agent.config.horizon)
        return self.learning.offline_obs(off, self.agent.config)  # CHEQ: offline lambda = lam_buffer (0)

    def sample_batch(self, seed: SeedState, key):
        c = self.agent.config
        k_on, k_off = jax.random.split(key)
        online = replay.sample_slices(seed.buffer, k_on, c.batch_size, c.horizon)
        if not self.uses_offline:
            return HybridBatch(online, None)
        off = self.sample_offline(seed, k_off)
        rl = replay.concat_slices(online, off) if self.prefill else online
        return HybridBatch(rl, off if c.auxbc else None)

    def eval_action(self, seed: SeedState, obs, key):
        if not self.learning.mixes:
            return super().eval_action(seed, obs, key)
        state = self.learning.eval_state(seed.extras)
        return self.agent.make_mixer().evaluate(self.mix_params(seed), obs, key, state)
