"""Offline datasets: ManiSkill trajectory files, Monte-Carlo returns, filter by return, EpisodeBuffer conversion.

File format (ManiSkill 3's ``RecordEpisode``, so ManiSkill users' demos load directly): an HDF5 file with one
group ``traj_<n>`` per episode holding

  obs [T+1, D] float32 (``obs_mode="state"``), actions [T, A] float32, rewards [T] float32,
  terminated [T] bool, truncated [T] bool, success [T] bool (optional), env_states (optional group of
  ``actors/<name> [T+1, 13]`` and ``articulations/<name> [T+1, 13 + 2 dof]``),

plus a JSON sidecar with the same stem (``trajectory.h5`` -> ``trajectory.json``):
``{"env_info": {"env_id", "env_kwargs", "max_episode_steps"}, "episodes": [{"episode_id", "elapsed_steps",
"success", ...}, ...]}``; the sidecar's episode list says which groups to read, in which order.

Every problem with a file (missing, unreadable/truncated/corrupt HDF5 or JSON, no episodes, a listed group or a
required key missing, observations that are not a flat state or not the env's size, inconsistent lengths,
non-finite values) raises one ``DatasetError`` whose message names the file and the problem. Files are read
completely into host memory and checked before anything is converted, so nothing half-loaded reaches a buffer.

Monte-Carlo returns are G_t = sum_{k>=t} gamma^(k-t) r_k inside each episode (no bootstrap past its end;
terminations are ignored as everywhere in this project). ``filter_by_return(traj, 0.15)`` (named ``top15``)
keeps the episodes whose undiscounted return is at least (1 - 0.15) x the best return, the rule of the
reference's ``filter_dataset_by_return.py`` (threshold = fraction x max, with fraction = 0.85 for top15).
"""

from __future__ import annotations

import re
from typing import Any

import jax.numpy as jnp
import numpy as np

from rdrl_jax import defaults, replay

# The episode container and the file I/O live in their own modules; these stay the public names.
from rdrl_jax.h5_files import read_h5, sidecar_path, write_h5
from rdrl_jax.trajectories import DatasetError, Trajectories


def counts(traj: Trajectories) -> dict:
    """Episode and transition counts plus return and success statistics (for logs and reports)."""
    rets = traj.returns()
    out = {
        "episodes": traj.num_episodes,
        "transitions": traj.num_transitions,
        "min_length": int(traj.lengths.min()) if traj.num_episodes else 0,
        "max_length": int(traj.lengths.max()) if traj.num_episodes else 0,
        "return_min": float(rets.min()) if rets.size else float("nan"),
        "return_max": float(rets.max()) if rets.size else float("nan"),
        "return_mean": float(rets.mean()) if rets.size else float("nan"),
    }
    if traj.success is not None and traj.num_episodes:
        out["success_at_end"] = float(np.mean([bool(s[-1]) for s in traj.success]))
    return out


# --- Monte-Carlo returns and filtering -----------------------------------------------------------


def mc_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma G_{t+1}, G_T = 0, for one episode's rewards [T] (float64 accumulation)."""
    g, out = 0.0, np.zeros(len(rewards), np.float64)
    for t in range(len(rewards) - 1, -1, -1):
        g = float(rewards[t]) + gamma * g
        out[t] = g
    return out.astype(np.float32)


def parse_filter(name: str | None) -> float | None:
    """``"top15"`` -> 0.15, ``None``/``"all"``/``"none"`` -> None; anything else is a ValueError naming the form."""
    if name is None or name in ("all", "none"):
        return None
    m = re.fullmatch(r"top(\d{1,2}|100)", name)
    if not m:
        raise ValueError(f"unknown dataset filter {name!r}; valid: all, topX with X in 0..100 (e.g. top15)")
    return int(m.group(1)) / 100.0


def filter_by_return(traj: Trajectories, fraction: float | None) -> Trajectories:
    """Keeps episodes with return >= (1 - fraction) * best return (``fraction=0.15`` is ``top15``)."""
    if fraction is None or traj.num_episodes == 0:
        return traj
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"filter fraction must be in [0, 1], got {fraction}")
    rets = traj.returns()
    threshold = (1.0 - fraction) * rets.max()
    return traj.select(np.nonzero(rets >= threshold)[0])


# --- which data each method learns from (docs/reference-differences.md, item 2) ---------------------

OFFLINE_BUFFER_SIZE = defaults.OFFLINE_CAPACITY  # reference ``offline_buffer_size``: transitions of every dataset
# The reference's dataset per pretraining method (``utils/defaults.py``: BC_DET reads ``rlexpert-det``, the
# top-15 % file; BC_GAUSS ``rlexpert-gauss``, the top-10 % file; CQL, Cal-QL and MCQ ``rlbuffer``, unfiltered).
METHOD_FILTERS = {"bc": "top15", "bc_gauss": "top10", "cql_h": "all", "cql_rho": "all", "calql": "all", "mcq": "all"}
SELECTION = "newest"  # which episodes fill a capped dataset: the last ones of the file (see newest_episodes)


def return_measures_quality(traj: Trajectories) -> bool:
    """Whether ranking ``traj``'s episodes by return ranks them by quality (what the top-X filters assume).

    True for RL buffers (fixed-length episodes: a higher return is a better episode). False for motion-planned
    files (``rdrl demos --motion-planning``): every episode is a success cut at its last successful step, so
    a higher return only means a *longer, slower* episode, and top10 of such a file kept 3 of 200 episodes
    (120 transitions) in the first PickCube study. Their per-method default filter is therefore ``all``.
    """
    generation = (traj.env_info or {}).get("generation") or {}
    return generation.get("source") != "motion_planning"


def newest_episodes(traj: Trajectories, max_transitions: int | None) -> Trajectories:
    """The last whole episodes of ``traj`` (file order) whose transitions add up to at most ``max_transitions``.

    Why the last: the reference streams a file into a ring of ``offline_buffer_size``
    (``TrajReplayBuffer.fill_from_demos``), which keeps the newest episodes, and an expert's replay-buffer file
    (``rdrl expert``'s ``buffer.h5``) lists them oldest first, so these are the expert's latest ones. (The
    reference reads at most the file's first 10,000 *episodes* before that ring, ``load_count`` being an
    episode count there; for files of up to 10,000 episodes both rules pick the same episodes.) ``None``: all.
    """
    if max_transitions is None:
        return traj
    if max_transitions < 1:
        raise ValueError(f"max_transitions must be positive, got {max_transitions}")
    total = np.cumsum(traj.lengths[::-1])  # transitions of the last 1, 2, ... episodes
    keep = int(np.searchsorted(total, max_transitions, side="right"))
    if keep == 0 and traj.num_episodes:
        raise ValueError(
            f"the newest episode has {int(traj.lengths[-1])} transitions, more than max_transitions={max_transitions}"
        )
    return traj.select(range(traj.num_episodes - keep, traj.num_episodes))


def select_dataset(
    traj: Trajectories, filter: str | None = None, max_transitions: int | None = OFFLINE_BUFFER_SIZE
) -> tuple[Trajectories, dict]:
    """``filter_by_return`` over the whole file, then :func:`newest_episodes`; returns (episodes, what was used).

    The filter sees every episode of the file (as the reference's ``filter_dataset_by_return.py`` writes its
    top-X file from the whole buffer), and the cap applies to what it kept.
    """
    kept = filter_by_return(traj, parse_filter(filter))
    used = newest_episodes(kept, max_transitions)
    info = {
        "filter": filter or "all",
        "episodes": used.num_episodes,
        "transitions": used.num_transitions,
        "file_episodes": traj.num_episodes,
        "filtered_episodes": kept.num_episodes,
        "max_transitions": max_transitions,
        "selection": SELECTION,
    }
    return used, info


# --- EpisodeBuffer conversion --------------------------------------------------------------------


def to_buffer(traj: Trajectories, gamma: float, episode_length: int | None = None) -> replay.EpisodeBuffer:
    """Pads every episode to T = ``episode_length`` (default: the longest) and fills a buffer of exactly E rows.

    Padding repeats the final observation and uses zero actions and rewards; ``length`` marks the valid part,
    so slices never read padding. ``mc_return`` is computed with ``gamma`` inside each episode.
    """
    if traj.num_episodes == 0:
        raise ValueError("cannot build a buffer from zero episodes")
    lengths = traj.lengths
    t = int(lengths.max()) if episode_length is None else int(episode_length)
    if lengths.max() > t:
        raise ValueError(f"an episode has {int(lengths.max())} steps, more than episode_length={t}")
    e, d, a = traj.num_episodes, traj.obs_size, traj.action_size
    obs = np.zeros((e, t + 1, d), np.float32)
    act = np.zeros((e, t, a), np.float32)
    rew = np.zeros((e, t), np.float32)
    for i, n in enumerate(lengths):
        obs[i, : n + 1] = traj.obs[i]
        obs[i, n + 1 :] = traj.obs[i][-1]
        act[i, :n] = traj.actions[i]
        rew[i, :n] = traj.rewards[i]
    buf = replay.init_buffer(e * t, t, d, a)
    return replay.add_episodes(
        buf, jnp.asarray(obs), jnp.asarray(act), jnp.asarray(rew), gamma, length=jnp.asarray(lengths, jnp.int32)
    )


def from_buffer(buf: replay.EpisodeBuffer, env_info: dict | None = None) -> Trajectories:
    """The filled rows of an (unbatched) buffer as Trajectories, oldest first (truncated at the last step)."""
    rows, count, insert = buf.rows, int(buf.count), int(buf.insert)
    order = list(range(count)) if count < rows else [(insert + i) % rows for i in range(rows)]
    obs, act, rew, length = (np.asarray(x) for x in (buf.obs, buf.action, buf.reward, buf.length))
    return Trajectories.from_padded(obs[order], act[order], rew[order], length[order], env_info=env_info)


def load_dataset(
    path, *, obs_size: int, action_size: int, gamma: float, filter: str | None = None, episode_length: int | None = None
) -> tuple[replay.EpisodeBuffer, dict]:
    """read_h5 -> filter_by_return (``filter`` like ``"top15"``) -> to_buffer; returns (buffer, counts).

    ``counts`` has the kept episodes and transitions, plus ``file_episodes`` before filtering.
    """
    fraction = parse_filter(filter)
    traj = read_h5(path, obs_size=obs_size, action_size=action_size)
    kept = filter_by_return(traj, fraction)
    info: dict[str, Any] = {**counts(kept), "file_episodes": traj.num_episodes, "filter": filter or "all"}
    return to_buffer(kept, gamma, episode_length), info


__all__ = [
    "DatasetError",
    "Trajectories",
    "counts",
    "mc_returns",
    "parse_filter",
    "filter_by_return",
    "to_buffer",
    "OFFLINE_BUFFER_SIZE",
    "METHOD_FILTERS",
    "newest_episodes",
    "select_dataset",
    "from_buffer",
    "sidecar_path",
    "write_h5",
    "read_h5",
    "load_dataset",
]
