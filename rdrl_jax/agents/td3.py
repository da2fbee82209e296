"""The TD3 agent (Fujimoto et al. 2018): deterministic actor, target actor, policy delay 2."""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rdrl_jax import losses
from rdrl_jax.agents.sac import every_k, make_nets, scan_updates
from rdrl_jax.losses.sac import ActorCriticNets
from rdrl_jax.losses.td3 import deterministic_action, exploration_action
from rdrl_jax.networks import DeterministicActor


@dataclasses.dataclass(frozen=True)
class TD3Config:
    hidden: Sequence[int] = (256, 256, 256)
    num_critics: int = 2
    gamma: float = 0.8
    tau: float = 0.01
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    target_noise: float = 0.1
    noise_clip: float = 0.5
    exploration_noise: float = 0.1
    policy_delay: int = 2
    target_subset: int | None = None
    batch_size: int = 1024
    horizon: int = 3
    activation: str = "mish"  # hidden layers, as SACConfig
    layer_norm: bool = True
    compute_dtype: str = "float32"
    fused_layer_norm: bool = False


@struct.dataclass
class TD3State:
    actor_params: dict
    critic_params: dict
    target_actor_params: dict
    target_critic_params: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    steps: jax.Array


@dataclasses.dataclass(frozen=True)
class TD3:
    config: TD3Config
    nets: ActorCriticNets
    obs_size: int
    action_size: int
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation

    @classmethod
    def build(cls, config: TD3Config, obs_size: int, action_size: int, low, high) -> "TD3":
        nets = make_nets(config, action_size, low, high, actor=DeterministicActor)
        return cls(config, nets, obs_size, action_size, optax.adam(config.actor_lr), optax.adam(config.critic_lr))

    def init(self, key) -> TD3State:
        k_a, k_c = jax.random.split(key)
        obs, act = jnp.zeros((1, self.obs_size)), jnp.zeros((1, self.action_size))
        actor_params = self.nets.actor.init(k_a, obs)
        critic_params = self.nets.critic.init(k_c, obs, act)
        return TD3State(actor_params, critic_params, actor_params, critic_params,
                        self.actor_tx.init(actor_params), self.critic_tx.init(critic_params),
                        jnp.zeros((), jnp.int32))

    def eval_policy(self, actor_params, obs, key):
        del key
        return deterministic_action(self.nets, actor_params, obs)

    def explore_policy(self, actor_params, obs, key):
        return exploration_action(self.eval_policy(actor_params, obs, None), key, low=self.nets.low,
                                  high=self.nets.high, noise=self.config.exploration_noise)

    def critic_objective(self, critic_params, state: TD3State, batch, key):
        c = self.config
        return losses.td3_critic_loss(
            critic_params, batch, key, nets=self.nets, target_critic_params=state.target_critic_params,
            target_actor_params=state.target_actor_params, gamma=c.gamma, noise=c.target_noise,
            noise_clip=c.noise_clip, target_subset=c.target_subset)

    def actor_objective(self, actor_params, state: TD3State, batch, key):
        return losses.td3_actor_loss(actor_params, batch, key, nets=self.nets, critic_params=state.critic_params)

    def actor_step(self, state: TD3State, batch, key):
        """Actor step plus both target updates: TD3 delays the targets with the actor."""
        grads, aux = jax.grad(self.actor_objective, has_aux=True)(state.actor_params, state, batch, key)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor_params)
        actor_params = optax.apply_updates(state.actor_params, updates)
        tau = self.config.tau
        return state.replace(
            actor_params=actor_params, actor_opt=actor_opt,
            target_actor_params=losses.polyak(state.target_actor_params, actor_params, tau),
            target_critic_params=losses.polyak(state.target_critic_params, state.critic_params, tau),
        ), aux

    def update(self, state: TD3State, batch, key):
        k_c, k_a = jax.random.split(key)
        grads, c_aux = jax.grad(self.critic_objective, has_aux=True)(state.critic_params, state, batch, k_c)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic_params)
        state = state.replace(critic_params=optax.apply_updates(state.critic_params, updates), critic_opt=critic_opt)
        state, a_aux = every_k(state.steps, self.config.policy_delay, lambda s: self.actor_step(s, batch, k_a), state)
        return state.replace(steps=state.steps + 1), {**c_aux, **a_aux}

    def update_many(self, state: TD3State, sample_fn: Callable, key, num_steps: int):
        return scan_updates(self.update, state, sample_fn, key, num_steps)
