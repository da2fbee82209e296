"""Offline (pretraining) agents: BC, Gaussian BC, CQL-H, CQL-rho, Cal-QL and MCQ as SAC subclasses.

Each agent keeps SAC's state (``SACState``: actor, critics, target critics, log alpha, optimisers, steps),
so every pretrained state has one layout and loads into an online agent the same way (``pretrain.finetune_state``).
Only the objectives change (the reference code's agents differ the same way):

| method   | critic objective                         | actor objective                          | actor lr |
|----------|------------------------------------------|------------------------------------------|----------|
| bc       | none (critics untouched)                 | MSE of the deterministic actor           | 3e-4     |
| bc_gauss | none                                     | ``config.bc_loss``: tanh-mean MSE (paper) or NLL | 3e-4 |
| cql_h    | TD (no entropy) + 5 x CQL-H penalty      | SAC with entropy (alpha autotuned)       | 3e-5     |
| cql_rho  | TD (no entropy) + 5 x CQL-rho penalty    | SAC with entropy                         | 3e-5     |
| calql    | TD (no entropy) + 5 x Cal-QL penalty     | SAC with entropy                         | 3e-5     |
| mcq      | MC-return regression, TD w.p. 0.1        | -min Q, no entropy                       | 3e-4     |

Offline training uses horizon-1 targets (the reference's ``offline_horizon = 1``) and 50,000 gradient steps
(``offline_learning_grad_steps``) by default. BC agents use a ``DeterministicActor`` (bc) or a
``TanhGaussianActor`` (bc_gauss); their update is the actor step alone.
"""

from __future__ import annotations

import dataclasses

import jax
import optax

from rdrl_jax import defaults, losses
from rdrl_jax.agents.sac import SAC, SACConfig, SACState, make_nets, scaled_step
from rdrl_jax.networks import DeterministicActor, scale_to_box

METHODS = ("bc", "bc_gauss", "cql_h", "cql_rho", "calql", "mcq")
OFFLINE_STEPS = defaults.PRETRAIN_STEPS
CQL_ACTOR_LR = 3e-5


@dataclasses.dataclass(frozen=True)
class OfflineConfig(SACConfig):
    """SAC's settings plus the offline ones; ``offline_config(method)`` fills the per-method defaults."""

    horizon: int = 1
    steps: int = OFFLINE_STEPS  # gradient steps of pretraining
    cql_weight: float = losses.cql.CQL_WEIGHT
    cql_num_actions: int = losses.cql.CQL_NUM_ACTIONS
    mcq_bootstrap_prob: float = losses.mcq.MCQ_BOOTSTRAP_PROB
    bc_loss: str = "tanh_mean"  # bc_gauss only: "tanh_mean" (reference / paper) or "nll"

    def __post_init__(self):
        if self.bc_loss not in ("tanh_mean", "nll"):
            raise ValueError(f"unknown bc_loss {self.bc_loss!r}; valid: tanh_mean, nll")


def offline_config(method: str, **overrides) -> OfflineConfig:
    """The defaults of ``method`` (CQL-family actors learn at 3e-5), then ``overrides``."""
    if method not in METHODS:
        raise ValueError(f"unknown offline method {method!r}; valid: {', '.join(METHODS)}")
    base = {"actor_lr": CQL_ACTOR_LR} if method in ("cql_h", "cql_rho", "calql") else {}
    return OfflineConfig(**{**base, **overrides})


# --- critic-learning agents -------------------------------------------------------------------------


def _loss_inputs(agent, state: SACState) -> dict:
    """What every offline critic loss reads besides its batch and key: the nets, the target critics, the actor
    (for its sampled actions) and the state's traced discount."""
    return dict(
        nets=agent.nets,
        target_critic_params=state.target_critic_params,
        actor_params=state.actor_params,
        gamma=state.hparams["gamma"],
    )


@dataclasses.dataclass(frozen=True)
class CQLH(SAC):
    """CQL with the importance-sampled log-sum-exp penalty (CQL-H)."""

    variant = "h"

    def critic_objective(self, critic_params, state: SACState, batch, key):
        c = self.config
        return losses.cql_critic_loss(
            critic_params,
            batch,
            key,
            **_loss_inputs(self, state),
            variant=self.variant,
            weight=c.cql_weight,
            num_actions=c.cql_num_actions,
        )


@dataclasses.dataclass(frozen=True)
class CQLRho(CQLH):
    """CQL with the softmax-weighted policy-sample penalty (CQL-rho)."""

    variant = "rho"


@dataclasses.dataclass(frozen=True)
class CalQL(SAC):
    """Cal-QL: CQL-H over uniform, pi(s) and pi(s') actions with policy Q floored by the MC return."""

    def critic_objective(self, critic_params, state: SACState, batch, key):
        c = self.config
        return losses.calql_critic_loss(
            critic_params, batch, key, **_loss_inputs(self, state), weight=c.cql_weight, num_actions=c.cql_num_actions
        )


@dataclasses.dataclass(frozen=True)
class MCQ(SAC):
    """Monte-Carlo Q regression (TD with probability eps_b) and an entropy-free actor."""

    def critic_objective(self, critic_params, state: SACState, batch, key):
        return losses.mcq_critic_loss(
            critic_params, batch, key, **_loss_inputs(self, state), bootstrap_prob=self.config.mcq_bootstrap_prob
        )

    def actor_objective(self, actor_params, state: SACState, batch, key):
        return losses.sac_actor_loss(
            actor_params,
            batch,
            key,
            nets=self.nets,
            critic_params=state.critic_params,
            log_alpha=state.log_alpha,
            use_entropy=False,
        )


# --- behaviour cloning ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BCGauss(SAC):
    """Gaussian BC: a tanh-Gaussian actor trained by ``config.bc_loss``; critics and alpha untouched."""

    def actor_objective(self, actor_params, state: SACState, batch, key):
        fn = losses.BC_LOSSES[self.config.bc_loss]
        return fn(actor_params, batch, key, nets=self.nets)

    def update(self, state: SACState, batch, key):
        grads, aux = jax.grad(self.actor_objective, has_aux=True)(state.actor_params, state, batch, key)
        params, actor_opt = scaled_step(
            self.actor_tx, grads, state.actor_opt, state.actor_params, state.hparams["actor_lr"]
        )
        return state.replace(actor_params=params, actor_opt=actor_opt, steps=state.steps + 1), aux


@dataclasses.dataclass(frozen=True)
class BC(BCGauss):
    """Deterministic BC (the reference's BC_DET): a = scale(tanh(MLP(s))), MSE on the dataset actions."""

    @classmethod
    def build(cls, config, obs_size: int, action_size: int, low, high):
        nets = make_nets(config, action_size, low, high, actor=DeterministicActor)
        # Unit step sizes, as SAC.build: the learning rates come from state.hparams.
        return cls(config, nets, obs_size, action_size, optax.adam(1.0), optax.adam(1.0), optax.adam(1.0))

    def actor_objective(self, actor_params, state: SACState, batch, key):
        return losses.bc_mse_loss(actor_params, batch, key, nets=self.nets)

    def eval_policy(self, actor_params, obs, key):
        del key
        return scale_to_box(self.nets.actor.apply(actor_params, obs), self.nets.low, self.nets.high)

    def explore_policy(self, actor_params, obs, key):
        return self.eval_policy(actor_params, obs, key)


OFFLINE_AGENTS = {"bc": BC, "bc_gauss": BCGauss, "cql_h": CQLH, "cql_rho": CQLRho, "calql": CalQL, "mcq": MCQ}


def make_offline_agent(
    method: str, obs_size: int, action_size: int, low, high, config: OfflineConfig | None = None, **overrides
):
    """The agent of ``method`` for the given shapes; ``config`` defaults to ``offline_config(method, **overrides)``."""
    if method not in OFFLINE_AGENTS:
        raise ValueError(f"unknown offline method {method!r}; valid: {', '.join(METHODS)}")
    if config is None:
        config = offline_config(method, **overrides)
    elif overrides:
        config = dataclasses.replace(config, **overrides)
    return OFFLINE_AGENTS[method].build(config, obs_size, action_size, low, high)


__all__ = [
    "METHODS",
    "OFFLINE_STEPS",
    "CQL_ACTOR_LR",
    "OfflineConfig",
    "offline_config",
    "CQLH",
    "CQLRho",
    "CalQL",
    "MCQ",
    "BC",
    "BCGauss",
    "OFFLINE_AGENTS",
    "make_offline_agent",
]
