"""The TD3 agent (Fujimoto et al. 2018): deterministic actor, target actor, policy delay 2.

Defaults follow the reference code (``agents/td3.py``, ``actor_critic.py``; docs/reference-differences.md, item 6), each
with the earlier behaviour as a named option:

* actor loss on the min over all critics (``actor_q="min"``; ``"q1"``: the first critic, as the TD3 paper);
* both targets (critics and actor) Polyak-updated after every gradient step (``target_update="every_step"``,
  the reference's ``target_network_frequency = 1``; ``"with_actor"``: only with the delayed actor step);
* target-policy and exploration noise in absolute action units (``noise_units="absolute"``; ``"half_width"``:
  scaled by the box half-width);
* the delayed actor step on every ``policy_delay``-th update counted from 1 (the reference increments its
  update counter before ``global_update % policy_frequency == 0``), i.e. updates 2, 4, ... (0-based 1, 3, ...).

As SAC, the scalars in :data:`TD3.TRACED` (gamma, tau, the learning rates) are data in ``state.hparams``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rdrl_jax import losses
from rdrl_jax.agents.config import ActorCriticConfig
from rdrl_jax.agents.sac import every_k, make_nets, scaled_step, scan_updates
from rdrl_jax.losses.sac import ActorCriticNets
from rdrl_jax.losses.td3 import ACTOR_Q, NOISE_UNITS, deterministic_action, exploration_action
from rdrl_jax.networks import DeterministicActor

TARGET_UPDATES = ("every_step", "with_actor")


@dataclasses.dataclass(frozen=True)
class TD3Config(ActorCriticConfig):
    """TD3's static settings: the shared ones (``agents.config``) plus target smoothing, exploration noise and
    the policy delay, and the three points where the reference and the TD3 paper differ."""

    target_noise: float = 0.1
    noise_clip: float = 0.5
    exploration_noise: float = 0.1
    policy_delay: int = 2
    actor_q: str = "min"  # "min" over critics (reference) | "q1" (TD3 paper)
    target_update: str = "every_step"  # Polyak after every update (reference) | "with_actor" (delayed)
    noise_units: str = "absolute"  # noise sigma / clip in action units (reference) | "half_width" of the box

    def __post_init__(self):
        for name, value, valid in (
            ("actor_q", self.actor_q, ACTOR_Q),
            ("target_update", self.target_update, TARGET_UPDATES),
            ("noise_units", self.noise_units, NOISE_UNITS),
        ):
            if value not in valid:
                raise ValueError(f"unknown TD3 {name} {value!r}; valid: {', '.join(valid)}")


@struct.dataclass
class TD3State:
    actor_params: dict
    critic_params: dict
    target_actor_params: dict
    target_critic_params: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    steps: jax.Array
    hparams: dict = struct.field(default_factory=dict)  # traced hyperparameters (TD3.TRACED), f32 scalars


@dataclasses.dataclass(frozen=True)
class TD3:
    config: TD3Config
    nets: ActorCriticNets
    obs_size: int
    action_size: int
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation

    # Config fields read from ``state.hparams`` (data) rather than from the static config (as ``SAC.TRACED``).
    TRACED = ("gamma", "tau", "actor_lr", "critic_lr")

    @classmethod
    def build(cls, config: TD3Config, obs_size: int, action_size: int, low, high) -> TD3:
        nets = make_nets(config, action_size, low, high, actor=DeterministicActor)
        # Unit step sizes: the learning rates are applied from state.hparams (``sac.scaled_step``).
        return cls(config, nets, obs_size, action_size, optax.adam(1.0), optax.adam(1.0))

    def init_hparams(self) -> dict:
        return {k: jnp.asarray(getattr(self.config, k), jnp.float32) for k in self.TRACED}

    def init(self, key) -> TD3State:
        k_a, k_c = jax.random.split(key)
        obs, act = jnp.zeros((1, self.obs_size)), jnp.zeros((1, self.action_size))
        actor_params = self.nets.actor.init(k_a, obs)
        critic_params = self.nets.critic.init(k_c, obs, act)
        return TD3State(
            actor_params,
            critic_params,
            actor_params,
            critic_params,
            self.actor_tx.init(actor_params),
            self.critic_tx.init(critic_params),
            jnp.zeros((), jnp.int32),
            self.init_hparams(),
        )

    def eval_policy(self, actor_params, obs, key):
        del key
        return deterministic_action(self.nets, actor_params, obs)

    def explore_policy(self, actor_params, obs, key):
        return exploration_action(
            self.eval_policy(actor_params, obs, None),
            key,
            low=self.nets.low,
            high=self.nets.high,
            noise=self.config.exploration_noise,
            units=self.config.noise_units,
        )

    def critic_objective(self, critic_params, state: TD3State, batch, key):
        c = self.config
        return losses.td3_critic_loss(
            critic_params,
            batch,
            key,
            nets=self.nets,
            target_critic_params=state.target_critic_params,
            target_actor_params=state.target_actor_params,
            gamma=state.hparams["gamma"],
            noise=c.target_noise,
            noise_clip=c.noise_clip,
            target_subset=c.target_subset,
            noise_units=c.noise_units,
        )

    def actor_objective(self, actor_params, state: TD3State, batch, key):
        return losses.td3_actor_loss(
            actor_params, batch, key, nets=self.nets, critic_params=state.critic_params, actor_q=self.config.actor_q
        )

    def update_targets(self, state: TD3State) -> TD3State:
        """Polyak steps of both targets, the actor's and the critics'."""
        tau = state.hparams["tau"]
        return state.replace(
            target_actor_params=losses.polyak(state.target_actor_params, state.actor_params, tau),
            target_critic_params=losses.polyak(state.target_critic_params, state.critic_params, tau),
        )

    def critic_step(self, state: TD3State, batch, key):
        grads, aux = jax.grad(self.critic_objective, has_aux=True)(state.critic_params, state, batch, key)
        params, critic_opt = scaled_step(
            self.critic_tx, grads, state.critic_opt, state.critic_params, state.hparams["critic_lr"]
        )
        return state.replace(critic_params=params, critic_opt=critic_opt), aux

    def actor_step(self, state: TD3State, batch, key):
        """The actor step; with ``target_update="with_actor"`` the targets move here too (delayed with it)."""
        grads, aux = jax.grad(self.actor_objective, has_aux=True)(state.actor_params, state, batch, key)
        actor_params, actor_opt = scaled_step(
            self.actor_tx, grads, state.actor_opt, state.actor_params, state.hparams["actor_lr"]
        )
        state = state.replace(actor_params=actor_params, actor_opt=actor_opt)
        if self.config.target_update == "with_actor":
            state = self.update_targets(state)
        return state, aux

    def update(self, state: TD3State, batch, key):
        """Critic step, the delayed actor step (update counter from 1, as the reference), then the targets."""
        k_c, k_a = jax.random.split(key)
        state, c_aux = self.critic_step(state, batch, k_c)
        state, a_aux = every_k(
            state.steps + 1, self.config.policy_delay, lambda s: self.actor_step(s, batch, k_a), state
        )
        if self.config.target_update == "every_step":
            state = self.update_targets(state)
        return state.replace(steps=state.steps + 1), {**c_aux, **a_aux}

    def update_many(self, state: TD3State, sample_fn: Callable, key, num_steps: int):
        return scan_updates(self.update, state, sample_fn, key, num_steps)
