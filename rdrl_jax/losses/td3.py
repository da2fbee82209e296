"""TD3 losses (Fujimoto et al. 2018) on h-step slices, as pure functions.

Defaults follow the reference code (``agents/td3.py``): the actor loss reads the min over all critics
(``actor_q="min"``; ``"q1"`` is the TD3 paper's first critic), and the target-policy and exploration noise are
in absolute action units (``noise_units="absolute"``: sigma and the clip are added to the action as they are;
``"half_width"`` scales both by the box half-width, which differs on the xArm6 gripper's [0, 0.81]).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import ensemble_min, flatten_positions
from rdrl_jax.losses.sac import h_step_critic_loss
from rdrl_jax.types import Slices

NOISE_UNITS = ("absolute", "half_width")
ACTOR_Q = ("min", "q1")


def noise_scale(low, high, units: str = "absolute"):
    """What sigma and the clip are multiplied by: 1 (``"absolute"``, the reference) or the box half-width."""
    if units == "absolute":
        return jnp.ones_like(jnp.asarray(high, jnp.float32))
    if units == "half_width":
        return 0.5 * (jnp.asarray(high, jnp.float32) - jnp.asarray(low, jnp.float32))
    raise ValueError(f"unknown noise units {units!r}; valid: {', '.join(NOISE_UNITS)}")


def smoothed_action(action, key, *, low, high, noise: float = 0.1, noise_clip: float = 0.5, units="absolute"):
    """Target policy smoothing of ``action``: clip(a + clip(eps, -c, c), low, high), eps ~ N(0, sigma^2), with
    sigma and c in ``units`` (:func:`noise_scale`) of the box [low, high]."""
    scale = noise_scale(low, high, units)
    eps = jnp.clip(noise * jax.random.normal(key, action.shape), -noise_clip, noise_clip) * scale
    return jnp.clip(action + eps, low, high)


def td3_target_action(
    target_actor_params,
    next_obs,
    key,
    *,
    nets,
    noise: float = 0.1,
    noise_clip: float = 0.5,
    noise_units: str = "absolute",
):
    """Target policy smoothing: a' = clip(mu_bar(s') + clip(eps, -c, c), low, high), eps ~ N(0, sigma^2).

    ``noise_units="absolute"`` (the reference's ``estimate_nstep_return``): sigma and c in action units;
    ``"half_width"``: fractions of the box half-width, so they mean the same on every robot.
    """
    mu = deterministic_action(nets, target_actor_params, next_obs)
    return smoothed_action(mu, key, low=nets.low, high=nets.high, noise=noise, noise_clip=noise_clip, units=noise_units)


def td3_bootstrap(
    target_critic_params,
    next_obs,
    key,
    *,
    nets,
    target_actor_params,
    noise=0.1,
    noise_clip=0.5,
    target_subset=None,
    noise_units: str = "absolute",
):
    """Clipped double-Q value of s_h: min_j Qbar_j(s_h, a') with a smoothed target action."""
    k_noise, k_sub = jax.random.split(key)
    next_action = td3_target_action(
        target_actor_params, next_obs, k_noise, nets=nets, noise=noise, noise_clip=noise_clip, noise_units=noise_units
    )
    return ensemble_min(nets.critic.apply(target_critic_params, next_obs, next_action), k_sub, target_subset)


def td3_critic_loss(
    critic_params,
    batch: Slices,
    key,
    *,
    nets,
    target_critic_params,
    target_actor_params,
    gamma: float,
    noise=0.1,
    noise_clip=0.5,
    target_subset=None,
    critic_mask=None,
    noise_units: str = "absolute",
):
    """R[h-1] = r_{h-1} + gamma min_j Qbar_j(s_h, a'),  R[t] = r_t + gamma R[t+1];  L = sum_j MSE."""
    bootstrap = td3_bootstrap(
        target_critic_params,
        batch.obs[:, -1],
        key,
        nets=nets,
        target_actor_params=target_actor_params,
        noise=noise,
        noise_clip=noise_clip,
        target_subset=target_subset,
        noise_units=noise_units,
    )
    return h_step_critic_loss(nets, critic_params, batch, bootstrap, gamma, critic_mask)


def deterministic_action(nets, actor_params, obs):
    """mu(s) scaled from [-1, 1] to the action box."""
    mu = nets.actor.apply(actor_params, obs)
    return nets.low + (mu + 1.0) * 0.5 * (nets.high - nets.low)


def reduce_q(q, actor_q: str = "min"):
    """The value an actor maximises from the critics' [N, ...] values: their min (the reference's
    ``update_actor``, ``self.Q(...)[1]``) or the first critic's (``"q1"``, the TD3 paper)."""
    if actor_q == "min":
        return ensemble_min(q)
    if actor_q == "q1":
        return q[0]
    raise ValueError(f"unknown actor_q {actor_q!r}; valid: {', '.join(ACTOR_Q)}")


def td3_actor_loss(actor_params, batch: Slices, key, *, nets, critic_params, actor_q: str = "min"):
    """L = -mean_s min_j Q_j(s, mu(s)) (the reference's ``TD3Agent.update_actor``); ``actor_q="q1"``:
    -mean_s Q_1(s, mu(s)), the deterministic policy gradient through the first critic (TD3 paper).

    ``key`` is unused; it keeps the loss signature uniform.
    """
    del key
    obs = flatten_positions(batch)
    q = nets.critic.apply(critic_params, obs, deterministic_action(nets, actor_params, obs))
    loss = -jnp.mean(reduce_q(q, actor_q))
    return loss, {"actor_loss": loss}


def exploration_action(action, key, *, low, high, noise: float = 0.1, units: str = "absolute"):
    """Gaussian exploration around the deterministic action, clipped to the box: sigma in action units
    (``"absolute"``, the reference's ``TD3Agent.sample_action``) or a fraction of the box half-width."""
    scale = noise_scale(low, high, units)
    return jnp.clip(action + noise * scale * jax.random.normal(key, action.shape), low, high)


__all__ = [
    "td3_target_action",
    "td3_bootstrap",
    "td3_critic_loss",
    "td3_actor_loss",
    "deterministic_action",
    "exploration_action",
    "ensemble_min",
    "noise_scale",
    "smoothed_action",
    "reduce_q",
    "NOISE_UNITS",
    "ACTOR_Q",
]
