"""The episode ring buffer: slices stay inside one episode, MC returns, wrap-around, mixed batches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import replay

T, D, A = 10, 2, 1


def episodes(first_id, n, length=T):
    """obs[..., 0] = 100 * episode id + t so a slice shows where it came from."""
    ids = jnp.arange(first_id, first_id + n, dtype=jnp.float32)[:, None]
    t = jnp.arange(length + 1, dtype=jnp.float32)[None]
    obs = jnp.stack([100 * ids + t, jnp.zeros_like(ids + t)], -1)
    action = (100 * ids + t[:, :-1])[..., None]
    reward = jnp.ones((n, length))
    return obs, action, reward


def test_slices_are_contiguous_and_inside_one_episode():
    buf = replay.init_buffer(capacity=5 * T, episode_length=T, obs_size=D, action_size=A)
    buf = replay.add_episodes(buf, *episodes(0, 3), gamma=0.5)
    s = jax.jit(replay.sample_slices, static_argnums=(2, 3))(buf, jax.random.key(0), 512, 3)
    code = np.asarray(s.obs[..., 0])
    ep, t0 = code[:, 0] // 100, code[:, 0] % 100
    assert set(ep.astype(int)) == {0, 1, 2}
    np.testing.assert_array_equal(code - code[:, :1], np.tile(np.arange(4), (512, 1)))  # consecutive steps
    assert t0.max() <= T - 3 and t0.min() == 0
    np.testing.assert_array_equal(np.asarray(s.action[..., 0]), code[:, :3])  # a_t pairs with s_t


def test_mc_return_to_go():
    buf = replay.init_buffer(4 * T, T, D, A)
    buf = replay.add_episodes(buf, *episodes(0, 1), gamma=0.5)
    expect = np.array([sum(0.5**k for k in range(T - t)) for t in range(T)])
    np.testing.assert_allclose(buf.mc_return[0], expect, rtol=1e-6)


def test_ring_wraps_and_counts_capacity_in_transitions():
    buf = replay.init_buffer(capacity=3 * T + 5, episode_length=T, obs_size=D, action_size=A)
    assert buf.rows == 3
    buf = replay.add_episodes(buf, *episodes(0, 2), gamma=0.9)
    buf = replay.add_episodes(buf, *episodes(2, 2), gamma=0.9)  # overwrites the oldest row
    assert int(buf.count) == 3 and int(buf.insert) == 1 and int(buf.num_transitions) == 3 * T
    assert sorted(np.asarray(buf.obs[:, 0, 0]) // 100) == [1, 2, 3]


def test_variable_length_episodes_never_sample_padding():
    buf = replay.init_buffer(4 * T, T, D, A)
    obs, act, rew = episodes(0, 2)
    buf = replay.add_episodes(buf, obs, act, rew, gamma=1.0, length=jnp.array([4, T]))
    s = replay.sample_slices(buf, jax.random.key(1), 2000, 3)
    code = np.asarray(s.obs[:, 0, 0])
    short = code[code < 100]
    assert short.max() <= 1  # starts 0 or 1 only: 4 transitions hold two 3-step slices
    # every valid (episode, start) pair equally likely: 2 starts in ep 0 of 10 in all
    assert 0.12 < (code < 100).mean() < 0.28
    assert float(buf.mc_return[0, 3]) == 1.0 and float(buf.mc_return[0, 4]) == 0.0


def test_sample_mixed_halves_and_vmap_over_seeds():
    on = replay.add_episodes(replay.init_buffer(4 * T, T, D, A), *episodes(0, 2), gamma=0.9)
    off = replay.add_episodes(replay.init_buffer(4 * T, T, D, A), *episodes(50, 2), gamma=0.9)
    stack = lambda b: jax.tree.map(lambda x: jnp.stack([x, x]), b)  # noqa: E731
    fn = jax.jit(jax.vmap(replay.sample_mixed, (0, 0, 0, None, None, None)), static_argnums=(3, 4, 5))
    s = fn(stack(on), stack(off), jax.random.split(jax.random.key(0), 2), 16, 16, 3)
    assert s.obs.shape == (2, 32, 4, D)
    ep = np.asarray(s.obs[..., 0, 0]) // 100
    assert np.all(ep[:, :16] < 50) and np.all(ep[:, 16:] >= 50)
    assert not np.array_equal(s.obs[0], s.obs[1])  # seeds draw independently


def test_bad_inputs():
    with pytest.raises(ValueError, match="holds no episode"):
        replay.init_buffer(5, 10, D, A)
    buf = replay.init_buffer(2 * T, T, D, A)
    with pytest.raises(ValueError, match="horizon"):
        replay.sample_slices(buf, jax.random.key(0), 4, T + 1)


def test_every_valid_pair_equally_likely_in_a_partly_filled_ring():
    """Lengths 3, 7, 10 in a 6-row ring holding 3 episodes: with h = 3 the valid (episode, start) pairs are
    1 + 5 + 8 = 14, each drawn with probability 1/14; empty rows and padding are never drawn."""
    buf = replay.init_buffer(6 * T, T, D, A)
    buf = replay.add_episodes(buf, *episodes(0, 3), gamma=1.0, length=jnp.array([3, 7, T]))
    n = 28_000
    s = jax.jit(replay.sample_slices, static_argnums=(2, 3))(buf, jax.random.key(3), n, 3)
    code = np.asarray(s.obs[:, 0, 0]).astype(int)
    pairs, counts = np.unique(code, return_counts=True)
    expect = [0] + [100 + t for t in range(5)] + [200 + t for t in range(8)]
    np.testing.assert_array_equal(pairs, expect)
    # each count is Binomial(n, 1/14): mean 2,000, std ~43; 5 std is a bound that fails on a row-uniform sampler
    assert np.all(np.abs(counts - n / 14) < 5 * np.sqrt(n / 14 * 13 / 14)), counts


def test_sampling_an_empty_buffer_gives_zeros_and_vmaps():
    buf = replay.init_buffer(3 * T, T, D, A)
    s = replay.sample_slices(buf, jax.random.key(0), 8, 3)
    assert s.obs.shape == (8, 4, D) and not np.any(np.asarray(s.obs))
    stacked = jax.tree.map(lambda x: jnp.stack([x, x, x]), replay.add_episodes(buf, *episodes(0, 1), gamma=1.0))
    fn = jax.jit(jax.vmap(replay.sample_slices, (0, 0, None, None)), static_argnums=(2, 3))
    keys = jax.random.split(jax.random.key(1), 3)
    out = fn(stacked, keys, 8, 3)
    assert out.obs.shape == (3, 8, 4, D)
    np.testing.assert_array_equal(fn(stacked, keys, 8, 3).obs, out.obs)  # deterministic per key
    assert fn._cache_size() == 1
