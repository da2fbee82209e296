"""Auto-reset for the cube tasks (the plain envs never reset themselves; see ``envs.tasks.base``).

Two ways to get auto-resetting envs:
  * brax's trainers: ``brax.envs.wrappers.training.wrap(env, episode_length=50)`` (Vmap + Episode +
    AutoReset).  brax's ``AutoResetWrapper`` restores the *first* state of each env, which is fine for
    brax's trainers; the goal lives in ``pipeline_state`` so it is restored consistently.
  * ``AutoReset`` below: a fresh random reset (new cube/goal/robot noise) whenever an episode ends
    (``info["truncation"]`` or ``done``), like ManiSkill's vectorized envs.  Wrap the *single* env and
    vmap the result.  ``reward``/``done``/``info["truncation"]`` keep the finished step's values; ``obs`` and
    ``pipeline_state`` are the new episode's; the finished episode's last observation is in
    ``info["final_obs"]`` (for bootstrapping at truncation).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper


class AutoReset(Wrapper):
    """Fresh-reset auto-reset wrapper for one env (vmap it for a batch); pure and jittable."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        end = (state.done > 0) | (state.info["truncation"] > 0)
        with jax.named_scope("autoreset"):
            fresh = self.env.reset(jax.random.fold_in(state.info["rng"], 1))
        fresh.info["final_obs"] = fresh.obs
        pick = lambda new, old: jnp.where(end, new, old)  # noqa: E731
        info = dict(state.info)
        for k in ("steps", "rng", "nonfinite"):
            info[k] = pick(fresh.info[k], state.info[k])
        info["final_obs"] = state.obs
        return state.replace(
            pipeline_state=jax.tree.map(pick, fresh.pipeline_state, state.pipeline_state),
            obs=pick(fresh.obs, state.obs),
            info=info,
        )
