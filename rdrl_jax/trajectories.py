"""Episodes on the host: :class:`Trajectories` (variable-length episodes as numpy arrays, in file order) and
:class:`DatasetError`. Shared by the file I/O (:mod:`rdrl_jax.h5_files`) and the dataset transforms
(:mod:`rdrl_jax.data`, which re-exports both names)."""

from __future__ import annotations

import dataclasses

import numpy as np


class DatasetError(ValueError):
    """A dataset file that cannot be used; the message names the file and the problem."""


@dataclasses.dataclass
class Trajectories:
    """Variable-length episodes on the host (numpy), in file order.

    Per episode i with T_i transitions: obs [T_i+1, D], actions [T_i, A], rewards/terminated/truncated/success
    [T_i], env_states a nested dict of [T_i+1, ...] arrays (or None). ``episodes`` are the sidecar's entries.
    """

    obs: list
    actions: list
    rewards: list
    terminated: list
    truncated: list
    success: list | None = None
    env_states: list | None = None
    episodes: list | None = None
    env_info: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        n = len(self.obs)
        if self.episodes is None:
            self.episodes = [{"episode_id": i, "elapsed_steps": int(len(a))} for i, a in enumerate(self.actions)]
        for name in ("actions", "rewards", "terminated", "truncated", "episodes"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Trajectories: {name} has {len(getattr(self, name))} episodes, obs has {n}")

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_padded(cls, obs, actions, rewards, length=None, success=None, env_info=None) -> Trajectories:
        """From padded arrays obs [E, T+1, D], actions [E, T, A], rewards [E, T] and lengths [E] (default T).

        Episodes end by the time limit: truncated is True at the last step, terminated is all False.
        """
        obs, actions, rewards = (np.asarray(x, np.float32) for x in (obs, actions, rewards))
        e, t = actions.shape[:2]
        length = np.full((e,), t, np.int64) if length is None else np.asarray(length, np.int64)
        out = {k: [] for k in ("obs", "actions", "rewards", "terminated", "truncated", "success")}
        for i, n in enumerate(length):
            n = int(n)
            out["obs"].append(obs[i, : n + 1])
            out["actions"].append(actions[i, :n])
            out["rewards"].append(rewards[i, :n])
            out["terminated"].append(np.zeros((n,), bool))
            out["truncated"].append(np.arange(n) == n - 1)
            if success is not None:
                out["success"].append(np.asarray(success[i, :n], bool))
        return cls(
            obs=out["obs"],
            actions=out["actions"],
            rewards=out["rewards"],
            terminated=out["terminated"],
            truncated=out["truncated"],
            success=out["success"] if success is not None else None,
            episodes=[
                {
                    "episode_id": i,
                    "elapsed_steps": int(n),
                    **({"success": bool(success[i, int(n) - 1])} if success is not None else {}),
                }
                for i, n in enumerate(length)
            ],
            env_info=dict(env_info or {}),
        )

    # --- summaries ----------------------------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        return len(self.obs)

    @property
    def lengths(self) -> np.ndarray:
        return np.asarray([len(a) for a in self.actions], np.int64)

    @property
    def num_transitions(self) -> int:
        return int(self.lengths.sum())

    @property
    def obs_size(self) -> int:
        return int(self.obs[0].shape[-1])

    @property
    def action_size(self) -> int:
        return int(self.actions[0].shape[-1])

    def returns(self) -> np.ndarray:
        """Undiscounted return of every episode (float64)."""
        return np.asarray([float(np.sum(r, dtype=np.float64)) for r in self.rewards])

    def select(self, keep) -> Trajectories:
        """The episodes at indices ``keep`` (in that order)."""
        keep = [int(i) for i in keep]
        pick = lambda xs: None if xs is None else [xs[i] for i in keep]  # noqa: E731
        return Trajectories(
            obs=pick(self.obs),
            actions=pick(self.actions),
            rewards=pick(self.rewards),
            terminated=pick(self.terminated),
            truncated=pick(self.truncated),
            success=pick(self.success),
            env_states=pick(self.env_states),
            episodes=pick(self.episodes),
            env_info=dict(self.env_info),
        )
