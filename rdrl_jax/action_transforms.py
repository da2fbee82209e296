"""Action transforms: pure, key-driven maps of actions (noise, clipping, shifts) and the two ways they compose
with a mixer of :mod:`rdrl_jax.mixers`, *before* mixing (``transform_policy``: the RL proposal is transformed)
and *after* mixing (``transform_output``: the executed action is). The laws they obey are listed in the mixers'
docstring and checked by tests/test_mixers.py."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rdrl_jax.mixers import Mixer, MixOut, Policy


class ActionTransform(NamedTuple):
    """``apply(action, key) -> action``: a pure, key-driven map of actions (noise, clipping, shifts)."""

    apply: Callable


def identity_transform() -> ActionTransform:
    return ActionTransform(lambda a, key: a)


def gaussian_noise(sigma: float, low, high) -> ActionTransform:
    """a + sigma * (high - low) / 2 * eps, eps ~ N(0, I): TD3's exploration noise (no clipping: chain ``clip``)."""
    half = 0.5 * (jnp.asarray(high) - jnp.asarray(low))
    return ActionTransform(lambda a, key: a + sigma * half * jax.random.normal(key, a.shape, a.dtype))


def clip(low, high) -> ActionTransform:
    return ActionTransform(lambda a, key: jnp.clip(a, low, high))


def shift(offset) -> ActionTransform:
    """a + offset: a deterministic translation (used by the commutation law of the residual mixer)."""
    return ActionTransform(lambda a, key: a + offset)


def chain(*transforms: ActionTransform) -> ActionTransform:
    """Applies the transforms left to right, each with its own key (``fold_in`` of its index)."""

    def apply(a, key):
        for i, t in enumerate(transforms):
            a = t.apply(a, jax.random.fold_in(key, i))
        return a

    return ActionTransform(apply)


_TRANSFORM_SALT = 0x5EED  # the transform's key is fold_in(key, salt): the wrapped policy keeps its own key


def transform_policy(policy: Policy, t: ActionTransform) -> Policy:
    """The policy followed by ``t`` (use it on the RL policy to transform *before* mixing)."""

    def transformed(params, obs, key):
        return t.apply(policy(params, obs, key), jax.random.fold_in(key, _TRANSFORM_SALT))

    return transformed


def transform_output(mixer: Mixer, t: ActionTransform) -> Mixer:
    """The mixer with ``t`` applied to its executed action (*after* mixing); evaluation is left alone."""

    def act(params, obs, key, state):
        out, state = mixer.act(params, obs, key, state)
        executed = t.apply(out.executed, jax.random.fold_in(key, _TRANSFORM_SALT))
        stored = executed if mixer.stores_executed else out.stored
        return MixOut(executed, stored, out.obs), state

    return mixer._replace(act=act)
