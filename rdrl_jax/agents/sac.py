"""The SAC agent: an explicit train state and one pure gradient step built from ``rdrl_jax.losses``.

``update`` does one critic step, one actor step and one temperature step (on log pi re-sampled from the
updated actor, as the reference's ``SACAgent.update_actor``), then the Polyak update;
``update_many`` repeats it with ``lax.scan`` (the update-to-data ratio), sampling inside the scan so
a burst of updates is one XLA loop.

Hyperparameters as data: the scalars in :data:`SAC.TRACED` (gamma, tau, the three learning rates) are
read from ``state.hparams``, not from the static config, so lanes of one vmapped program may differ in
them (a learning-rate or discount sweep runs as one program). ``init`` fills ``hparams`` from the config;
:func:`with_hparams` sets other values on (stacked) states. The optimisers are Adam with a unit step size
whose direction is scaled by the state's learning rate: the same arithmetic as ``optax.adam(lr)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rdrl_jax import defaults, losses
from rdrl_jax.agents.config import ActorCriticConfig
from rdrl_jax.losses.common import flatten_positions
from rdrl_jax.losses.sac import ActorCriticNets, sample_action
from rdrl_jax.networks import CriticEnsemble, TanhGaussianActor, body_of, deterministic_tanh_gaussian


def every_k(step, k: int, fn: Callable, state):
    """``fn(state) -> (state, aux)`` on steps divisible by k; otherwise the state and zero aux.

    Used for delayed actor updates (TD3's policy delay 2); k == 1 compiles to a plain call.
    """
    if k == 1:
        return fn(state)
    aux_shape = jax.eval_shape(fn, state)[1]
    skip = lambda s: (s, jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), aux_shape))  # noqa: E731
    return jax.lax.cond(step % k == 0, fn, skip, state)


def with_hparams(state, **values):
    """``state`` with some of its traced hyperparameters replaced (broadcast to the state's lanes, if any)."""
    unknown = set(values) - set(state.hparams)
    if unknown:
        raise ValueError(f"unknown traced hyperparameters {sorted(unknown)}; this agent traces {sorted(state.hparams)}")
    new = {k: jnp.full(jnp.shape(v), values[k], jnp.float32) if k in values else v for k, v in state.hparams.items()}
    return state.replace(hparams=new)


def scaled_step(tx: optax.GradientTransformation, grads, opt_state, params, lr):
    """One optimiser step whose step size ``lr`` is data (``tx`` is a unit-step transformation, e.g. adam(1))."""
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, jax.tree.map(lambda u: lr * u, updates)), opt_state


def scan_updates(update: Callable, state, sample_fn: Callable, key, num_steps: int):
    """``num_steps`` calls of ``update(state, batch, key)`` as one ``lax.scan`` (the UTD burst), sampling
    each batch inside the loop; returns the final state and the metrics averaged over the burst."""

    def body(s, k):
        k_s, k_u = jax.random.split(k)
        return update(s, sample_fn(k_s), k_u)

    state, aux = jax.lax.scan(body, state, jax.random.split(key, num_steps))
    return state, jax.tree.map(jnp.mean, aux)


@dataclasses.dataclass(frozen=True)
class SACConfig(ActorCriticConfig):
    """SAC's static settings: the shared ones (``agents.config``) plus the temperature and the actor's delay."""

    alpha_lr: float = defaults.LR
    init_alpha: float = 1.0
    actor_delay: int = 1  # actor/alpha step every k critic steps


@struct.dataclass
class SACState:
    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    steps: jax.Array  # gradient steps taken
    hparams: dict = struct.field(default_factory=dict)  # traced hyperparameters (SAC.TRACED), f32 scalars


def make_nets(config, action_size: int, low, high, actor=TanhGaussianActor, **actor_kwargs) -> ActorCriticNets:
    """The actor (class ``actor``, a TanhGaussianActor unless told) and critic ensemble that ``config`` asks for.

    Every agent builder (SAC, TD3, BC, HybridSAC) goes through here, so a new body field reaches them all.
    """
    body = body_of(config)
    return ActorCriticNets(
        actor=actor(action_size, tuple(config.hidden), body=body, **actor_kwargs),
        critic=CriticEnsemble(tuple(config.hidden), config.num_critics, body=body),
        low=jnp.asarray(low, jnp.float32),
        high=jnp.asarray(high, jnp.float32),
    )


@dataclasses.dataclass(frozen=True)
class SAC:
    """Pure functions of one SAC agent for fixed shapes; build with ``SAC.build``."""

    config: SACConfig
    nets: ActorCriticNets
    obs_size: int
    action_size: int
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation
    alpha_tx: optax.GradientTransformation

    # Config fields read from ``state.hparams`` (data) rather than from the static config.
    TRACED = ("gamma", "tau", "actor_lr", "critic_lr", "alpha_lr")

    @classmethod
    def build(cls, config: SACConfig, obs_size: int, action_size: int, low, high) -> SAC:
        # Unit step sizes: the learning rates are applied from state.hparams (see ``scaled_step``).
        return cls(
            config,
            make_nets(config, action_size, low, high),
            obs_size,
            action_size,
            optax.adam(1.0),
            optax.adam(1.0),
            optax.adam(1.0),
        )

    def init_hparams(self) -> dict:
        """The traced hyperparameters of ``config``, as the f32 scalars ``init`` puts in the state."""
        return {k: jnp.asarray(getattr(self.config, k), jnp.float32) for k in self.TRACED}

    @property
    def target_entropy(self) -> float:
        return -float(self.action_size)

    def init(self, key) -> SACState:
        k_a, k_c = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size))
        act = jnp.zeros((1, self.action_size))
        actor_params = self.nets.actor.init(k_a, obs)
        critic_params = self.nets.critic.init(k_c, obs, act)
        log_alpha = jnp.asarray(jnp.log(self.config.init_alpha), jnp.float32)
        return SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt=self.actor_tx.init(actor_params),
            critic_opt=self.critic_tx.init(critic_params),
            alpha_opt=self.alpha_tx.init(log_alpha),
            steps=jnp.zeros((), jnp.int32),
            hparams=self.init_hparams(),
        )

    # --- policies: policy(params, obs, key) -> action --------------------------------------
    def explore_policy(self, actor_params, obs, key):
        return sample_action(self.nets, actor_params, obs, key)[0]

    def eval_policy(self, actor_params, obs, key):
        del key
        mean, _ = self.nets.actor.apply(actor_params, obs)
        return deterministic_tanh_gaussian(mean, self.nets.low, self.nets.high)

    # --- objectives: variants (CQL, IBRL, aux-BC, ...) subclass and override these ---------
    def critic_objective(self, critic_params, state: SACState, batch, key):
        return losses.sac_critic_loss(
            critic_params,
            batch,
            key,
            nets=self.nets,
            target_critic_params=state.target_critic_params,
            actor_params=state.actor_params,
            log_alpha=state.log_alpha,
            gamma=state.hparams["gamma"],
            target_subset=self.config.target_subset,
        )

    def actor_objective(self, actor_params, state: SACState, batch, key):
        return losses.sac_actor_loss(
            actor_params, batch, key, nets=self.nets, critic_params=state.critic_params, log_alpha=state.log_alpha
        )

    # --- one gradient step ---------------------------------------------------------------
    def critic_step(self, state: SACState, batch, key):
        grads, aux = jax.grad(self.critic_objective, has_aux=True)(state.critic_params, state, batch, key)
        params, critic_opt = scaled_step(
            self.critic_tx, grads, state.critic_opt, state.critic_params, state.hparams["critic_lr"]
        )
        return state.replace(critic_params=params, critic_opt=critic_opt), aux

    def alpha_log_prob(self, actor_params, state: SACState, batch, key):
        """log pi(a|s), a ~ pi(.|s) freshly sampled, at every position of the batch's slices: [B h].

        What the temperature step reads; variants whose policy is not the plain actor (residual RL) override it.
        """
        del state
        return sample_action(self.nets, actor_params, flatten_positions(batch), key)[1]

    def actor_step(self, state: SACState, batch, key):
        grads, aux = jax.grad(self.actor_objective, has_aux=True)(state.actor_params, state, batch, key)
        actor_params, actor_opt = scaled_step(
            self.actor_tx, grads, state.actor_opt, state.actor_params, state.hparams["actor_lr"]
        )
        # The reference (``SACAgent.update_actor``) re-samples log pi with the *updated* actor for the temperature
        # loss; the actor objective's key stays ``key``, the re-sample gets a folded one.
        logp = self.alpha_log_prob(actor_params, state, batch, jax.random.fold_in(key, 1))
        g_alpha, alpha_aux = jax.grad(losses.temperature_loss, has_aux=True)(
            state.log_alpha, logp, target_entropy=self.target_entropy
        )
        log_alpha, alpha_opt = scaled_step(
            self.alpha_tx, g_alpha, state.alpha_opt, state.log_alpha, state.hparams["alpha_lr"]
        )
        return state.replace(
            actor_params=actor_params, actor_opt=actor_opt, log_alpha=log_alpha, alpha_opt=alpha_opt
        ), {**aux, **alpha_aux}

    def update(self, state: SACState, batch, key):
        """One critic step, the (possibly delayed) actor + alpha step, then the target update."""
        k_c, k_a = jax.random.split(key)
        state, c_aux = self.critic_step(state, batch, k_c)
        state, a_aux = every_k(state.steps, self.config.actor_delay, lambda s: self.actor_step(s, batch, k_a), state)
        target = losses.polyak(state.target_critic_params, state.critic_params, state.hparams["tau"])
        state = state.replace(target_critic_params=target, steps=state.steps + 1)
        return state, {**c_aux, **a_aux}

    def update_many(self, state: SACState, sample_fn: Callable, key, num_steps: int):
        """``num_steps`` updates as one ``lax.scan``; ``sample_fn(key) -> Slices`` draws each batch."""
        return scan_updates(self.update, state, sample_fn, key, num_steps)
