"""A jittable ring buffer of fixed-length episodes, sampled as within-episode h-step slices.

Why episodes rather than flat transitions: h-step targets need h consecutive transitions of one
episode, and the Monte-Carlo return-to-go (CalQL's floor, MCQ's target) needs the whole episode.
Episodes are stored as rows of ``T`` transitions plus the final observation, so a slice never crosses
an episode boundary and needs no done mask (terminations are ignored; the time limit ends episodes).

The online collector writes every env step into a per-env staging row (``Staging``); when all E envs
reach the time limit together (they run in lockstep) the E rows are committed to the ring at once.

Capacity is counted in transitions: ``capacity // T`` episode rows. Shorter episodes (offline demos)
are stored with their ``length``; slices start only where h transitions remain.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct

from rdrl_jax.types import Slices


@struct.dataclass
class EpisodeBuffer:
    obs: chex.Array  # [M, T + 1, D]
    action: chex.Array  # [M, T, A]
    reward: chex.Array  # [M, T]
    mc_return: chex.Array  # [M, T]
    length: chex.Array  # [M] int32: valid transitions per row
    insert: chex.Array  # () int32: next row to write
    count: chex.Array  # () int32: rows holding an episode

    @property
    def rows(self) -> int:
        return self.obs.shape[0]

    @property
    def episode_length(self) -> int:
        return self.action.shape[1]

    @property
    def num_transitions(self):
        return jnp.sum(jnp.where(jnp.arange(self.rows) < self.count, self.length, 0))


def init_buffer(capacity: int, episode_length: int, obs_size: int, action_size: int) -> EpisodeBuffer:
    """An empty buffer of ``capacity // episode_length`` rows (capacity in transitions)."""
    rows = capacity // episode_length
    if rows < 1:
        raise ValueError(f"capacity {capacity} holds no episode of {episode_length} steps")
    f32 = jnp.float32
    return EpisodeBuffer(
        obs=jnp.zeros((rows, episode_length + 1, obs_size), f32),
        action=jnp.zeros((rows, episode_length, action_size), f32),
        reward=jnp.zeros((rows, episode_length), f32),
        mc_return=jnp.zeros((rows, episode_length), f32),
        length=jnp.zeros((rows,), jnp.int32),
        insert=jnp.zeros((), jnp.int32),
        count=jnp.zeros((), jnp.int32),
    )


def discounted_returns(reward: chex.Array, gamma: float, length: chex.Array | None = None) -> chex.Array:
    """Return-to-go G_t = sum_{k>=t} gamma^(k-t) r_k inside each episode (no bootstrap past its end).

    Args:
      reward: [..., T]; steps at or beyond ``length`` are ignored (treated as zero reward).
      length: optional [...] int valid lengths.
    """
    t = reward.shape[-1]
    if length is not None:
        reward = jnp.where(jnp.arange(t) < length[..., None], reward, 0.0)

    def back(g, r):
        g = r + gamma * g
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros(reward.shape[:-1], reward.dtype), jnp.moveaxis(reward, -1, 0), reverse=True)
    return jnp.moveaxis(g, 0, -1)


def add_episodes(buf: EpisodeBuffer, obs, action, reward, gamma: float, length=None) -> EpisodeBuffer:
    """Commits E whole episodes (obs [E, T+1, D], action [E, T, A], reward [E, T]) to the ring."""
    e = obs.shape[0]
    chex.assert_shape(obs, (e, buf.episode_length + 1, buf.obs.shape[-1]))
    chex.assert_shape(action, (e, buf.episode_length, buf.action.shape[-1]))
    chex.assert_shape(reward, (e, buf.episode_length))
    if e > buf.rows:
        raise ValueError(f"{e} episodes do not fit a buffer of {buf.rows} rows")
    if length is None:
        length = jnp.full((e,), buf.episode_length, jnp.int32)
    rows = (buf.insert + jnp.arange(e)) % buf.rows
    g = discounted_returns(reward, gamma, length)
    return buf.replace(
        obs=buf.obs.at[rows].set(obs),
        action=buf.action.at[rows].set(action),
        reward=buf.reward.at[rows].set(reward),
        mc_return=buf.mc_return.at[rows].set(g),
        length=buf.length.at[rows].set(length.astype(jnp.int32)),
        insert=(buf.insert + e) % buf.rows,
        count=jnp.minimum(buf.count + e, buf.rows),
    )


def sample_slices(buf: EpisodeBuffer, key, batch_size: int, horizon: int) -> Slices:
    """B slices of h transitions, uniform over every valid (episode, start) pair of the filled rows.

    Drawn by inverse CDF: one uniform integer k in [0, total valid starts), then the row whose cumulative
    start count first exceeds k (a binary search) and the start k - (starts of earlier rows). Why not
    ``jax.random.categorical`` over rows: it draws a Gumbel number per (slice, row), 1024 x 20,000 for
    the 1M-transition ring, which cost a large part of the training loop on a GPU; this costs one pass over
    the rows' lengths plus B log(rows).
    Sampling from an empty buffer returns zeros (callers start learning only once data exists).
    """
    if horizon > buf.episode_length:
        raise ValueError(f"horizon {horizon} exceeds the episode length {buf.episode_length}")
    starts_per_row = jnp.where(jnp.arange(buf.rows) < buf.count, jnp.maximum(buf.length - horizon + 1, 0), 0)
    ends = jnp.cumsum(starts_per_row)  # ends[r] = valid starts in rows 0..r
    total = ends[-1]
    k = jax.random.randint(key, (batch_size,), 0, jnp.maximum(total, 1))
    row = jnp.minimum(jnp.searchsorted(ends, k, side="right"), buf.rows - 1).astype(jnp.int32)
    start = jnp.where(total > 0, k - (ends[row] - starts_per_row[row]), 0).astype(jnp.int32)

    def take(r, s):
        return Slices(
            obs=jax.lax.dynamic_slice_in_dim(buf.obs[r], s, horizon + 1, axis=0),
            action=jax.lax.dynamic_slice_in_dim(buf.action[r], s, horizon, axis=0),
            reward=jax.lax.dynamic_slice_in_dim(buf.reward[r], s, horizon, axis=0),
            mc_return=jax.lax.dynamic_slice_in_dim(buf.mc_return[r], s, horizon, axis=0),
        )

    return jax.vmap(take)(row, start)


def concat_slices(a: Slices, b: Slices) -> Slices:
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y], axis=0), a, b)


def sample_mixed(
    online: EpisodeBuffer, offline: EpisodeBuffer, key, online_size: int, offline_size: int, horizon: int
) -> Slices:
    """A symmetric batch, online slices first then offline ones (RLPD, Ball et al. 2023).

    The prefill strategy calls this with 1024 + 1024. Both buffers must share obs/action sizes.
    """
    k_on, k_off = jax.random.split(key)
    return concat_slices(
        sample_slices(online, k_on, online_size, horizon), sample_slices(offline, k_off, offline_size, horizon)
    )


# --- staging of the episodes being collected --------------------------------------------------


@struct.dataclass
class Staging:
    """The E episodes being collected; row t is written at env step t of the episode."""

    obs: chex.Array  # [E, T + 1, D]
    action: chex.Array  # [E, T, A]
    reward: chex.Array  # [E, T]


def init_staging(num_envs: int, episode_length: int, obs_size: int, action_size: int) -> Staging:
    return Staging(
        obs=jnp.zeros((num_envs, episode_length + 1, obs_size), jnp.float32),
        action=jnp.zeros((num_envs, episode_length, action_size), jnp.float32),
        reward=jnp.zeros((num_envs, episode_length), jnp.float32),
    )


def stage_step(staging: Staging, t, obs, action, reward) -> Staging:
    """Records (s_t, a_t, r_t) of every env at position t."""
    return staging.replace(
        obs=staging.obs.at[:, t].set(obs),
        action=staging.action.at[:, t].set(action),
        reward=staging.reward.at[:, t].set(reward),
    )


def commit(buf: EpisodeBuffer, staging: Staging, final_obs, gamma: float) -> EpisodeBuffer:
    """Adds the staged episodes, with s_T = ``final_obs``, to the ring."""
    obs = staging.obs.at[:, -1].set(final_obs)
    return add_episodes(buf, obs, staging.action, staging.reward, gamma)
