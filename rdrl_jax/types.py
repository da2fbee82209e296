"""Data shapes shared by replay, losses and agents."""

from __future__ import annotations

from typing import Any, NamedTuple

import chex


class Slices(NamedTuple):
    """B within-episode slices of h transitions (h + 1 observations).

    obs[:, t] is s_t for t in 0..h; action, reward and mc_return are indexed by t in 0..h-1.
    mc_return[:, t] is the discounted Monte-Carlo return-to-go from s_t to the episode's end.
    Terminations are ignored (time limit only), so no done mask is needed inside a slice.
    """

    obs: chex.Array  # [B, h + 1, obs_dim]
    action: chex.Array  # [B, h, act_dim]
    reward: chex.Array  # [B, h]
    mc_return: chex.Array  # [B, h]

    @property
    def horizon(self) -> int:
        return self.action.shape[1]


class HybridBatch(NamedTuple):
    """One update's data for the hybrid agents (``hybrid.sac.HybridSAC``, ``hybrid.td3.HybridTD3``)."""

    rl: Slices  # what the critic and the RL actor term train on (online, or online + offline with prefill)
    offline: Any = None  # offline slices for aux-BC, or None
