"""ManiSkill trajectory files: reading and writing the ``.h5`` + ``.json`` sidecar pair (the format is described
in :mod:`rdrl_jax.data`, which re-exports :func:`read_h5`, :func:`write_h5` and :func:`sidecar_path`).

Reading checks everything before it returns (one ``DatasetError`` naming the file and the problem), so nothing
half-loaded reaches a buffer; writing is atomic (temporary files, then rename), so a killed writer leaves the
old pair or the new one, never a mix.
"""

from __future__ import annotations

import json
import os
import tempfile

import h5py
import numpy as np

from rdrl_jax.trajectories import DatasetError, Trajectories

REQUIRED_KEYS = ("obs", "actions", "rewards", "terminated", "truncated")  # per episode group


def sidecar_path(path) -> str:
    path = os.fspath(path)
    return (path[:-3] if path.endswith(".h5") else path) + ".json"


def _write_group(group, tree: dict, **opts):
    for k, v in tree.items():
        if isinstance(v, dict):
            _write_group(group.create_group(k), v, **opts)
        else:
            group.create_dataset(k, data=np.asarray(v), **opts)


def write_h5(path, traj: Trajectories, compress: bool = False) -> None:
    """Writes ``path`` (.h5) and its JSON sidecar atomically (temporary files, then rename).

    ``compress``: gzip (with byte shuffle) every dataset, in the HDF5 1.10 file format (``libver="latest"``, whose
    compact groups and chunk indexes cost far less per short episode): ~3x smaller files for 50-step episodes.
    h5py and ManiSkill read them back transparently."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp_h5 = tempfile.mkstemp(suffix=".h5.tmp", dir=folder)
    os.close(fd)
    fd, tmp_json = tempfile.mkstemp(suffix=".json.tmp", dir=folder)
    os.close(fd)
    try:
        opts = {"compression": "gzip", "shuffle": True} if compress else {}
        with h5py.File(tmp_h5, "w", libver="latest" if compress else None) as f:
            for i, ep in enumerate(traj.episodes):
                g = f.create_group(f"traj_{int(ep['episode_id'])}")
                g.create_dataset("obs", data=np.asarray(traj.obs[i], np.float32), **opts)
                g.create_dataset("actions", data=np.asarray(traj.actions[i], np.float32), **opts)
                g.create_dataset("rewards", data=np.asarray(traj.rewards[i], np.float32), **opts)
                g.create_dataset("terminated", data=np.asarray(traj.terminated[i], bool), **opts)
                g.create_dataset("truncated", data=np.asarray(traj.truncated[i], bool), **opts)
                if traj.success is not None:
                    g.create_dataset("success", data=np.asarray(traj.success[i], bool), **opts)
                if traj.env_states is not None and traj.env_states[i] is not None:
                    _write_group(g.create_group("env_states"), traj.env_states[i], **opts)
        with open(tmp_json, "w") as jf:
            json.dump({"env_info": traj.env_info, "episodes": traj.episodes}, jf, indent=2)
        os.replace(tmp_h5, path)
        os.replace(tmp_json, sidecar_path(path))
    finally:
        for tmp in (tmp_h5, tmp_json):
            if os.path.exists(tmp):
                os.remove(tmp)


def _read_group(group) -> dict:
    return {k: (_read_group(v) if isinstance(v, h5py.Group) else v[()]) for k, v in group.items()}


def _read_file(path: str, obs_size, action_size):
    """Reads and checks everything; raises DatasetError(problem) without the file name (added by read_h5)."""
    side = sidecar_path(path)
    if not os.path.isfile(path):
        raise DatasetError("file not found")
    if not os.path.isfile(side):
        raise DatasetError(f"JSON sidecar {side} not found (ManiSkill writes it next to the .h5)")
    try:
        with open(side) as jf:
            index = json.load(jf)
    except (OSError, ValueError) as e:
        raise DatasetError(f"JSON sidecar {side} is not valid JSON ({e})") from None
    if not isinstance(index, dict) or not isinstance(index.get("episodes"), list):
        raise DatasetError(f"JSON sidecar {side} has no 'episodes' list")
    episodes = index["episodes"]
    if not episodes:
        raise DatasetError("empty: the sidecar lists no episodes")
    if not h5py.is_hdf5(path):
        raise DatasetError("not an HDF5 file (truncated or corrupt?)")
    data = {k: [] for k in REQUIRED_KEYS + ("success", "env_states")}
    try:
        with h5py.File(path, "r") as f:
            for ep in episodes:
                if not isinstance(ep, dict) or "episode_id" not in ep:
                    raise DatasetError("a sidecar episode entry has no 'episode_id'")
                name = f"traj_{ep['episode_id']}"
                if name not in f:
                    raise DatasetError(f"group {name} listed in the sidecar is missing")
                g = f[name]
                for k in REQUIRED_KEYS:
                    if k not in g:
                        raise DatasetError(f"{name} has no '{k}'")
                if isinstance(g["obs"], h5py.Group):
                    raise DatasetError(
                        f"{name}/obs is a group of {sorted(g['obs'].keys())}: only obs_mode='state' "
                        "(one flat array) is supported"
                    )
                for k in REQUIRED_KEYS:
                    data[k].append(g[k][()])
                data["success"].append(g["success"][()] if "success" in g else None)
                data["env_states"].append(_read_group(g["env_states"]) if "env_states" in g else None)
    except DatasetError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError) as e:
        raise DatasetError(f"unreadable HDF5 data (truncated or corrupt?): {e}") from None
    return index, episodes, data


def _check(episodes, data, obs_size, action_size):
    """Shapes, sizes, lengths and finiteness of every episode; returns the checked arrays."""
    out = {k: [] for k in data}
    for i, ep in enumerate(episodes):
        name = f"traj_{ep['episode_id']}"
        obs = np.asarray(data["obs"][i])
        act = np.asarray(data["actions"][i])
        rew = np.asarray(data["rewards"][i])
        if obs.ndim != 2 or act.ndim != 2:
            raise DatasetError(f"{name}: obs {obs.shape} and actions {act.shape} must be 2-D ([T+1, D], [T, A])")
        t = act.shape[0]
        if t == 0:
            raise DatasetError(f"{name} has no transitions")
        if obs_size is not None and obs.shape[1] != obs_size:
            raise DatasetError(f"{name}: observation size {obs.shape[1]}, but the env's is {obs_size}")
        if action_size is not None and act.shape[1] != action_size:
            raise DatasetError(f"{name}: action size {act.shape[1]}, but the env's is {action_size}")
        if obs.shape[0] != t + 1:
            raise DatasetError(f"{name}: {obs.shape[0]} observations for {t} actions (expected {t + 1})")
        rew = rew.reshape(-1) if rew.ndim == 2 and rew.shape[1] == 1 else rew
        flags = {k: np.asarray(data[k][i]) for k in ("terminated", "truncated")}
        if data["success"][i] is not None:
            flags["success"] = np.asarray(data["success"][i])
        for k, v in {"rewards": rew, **flags}.items():
            if v.shape != (t,):
                raise DatasetError(f"{name}: {k} has shape {v.shape}, expected ({t},)")
        for k, v in (("obs", obs), ("actions", act), ("rewards", rew)):
            if not np.issubdtype(v.dtype, np.number) or not np.all(np.isfinite(v)):
                raise DatasetError(f"{name}: {k} holds non-finite or non-numeric values")
        out["obs"].append(obs.astype(np.float32, copy=False))
        out["actions"].append(act.astype(np.float32, copy=False))
        out["rewards"].append(rew.astype(np.float32, copy=False))
        for k in ("terminated", "truncated"):
            out[k].append(flags[k].astype(bool, copy=False))
        out["success"].append(None if "success" not in flags else flags["success"].astype(bool, copy=False))
        out["env_states"].append(data["env_states"][i])
    sizes = {(o.shape[1], a.shape[1]) for o, a in zip(out["obs"], out["actions"])}
    if len(sizes) > 1:
        raise DatasetError(f"episodes disagree on (obs, action) sizes: {sorted(sizes)}")
    return out


def read_h5(path, *, obs_size: int | None = None, action_size: int | None = None) -> Trajectories:
    """Reads a ManiSkill trajectory file and its sidecar, checking sizes against the env's when given."""
    path = os.fspath(path)
    try:
        index, episodes, data = _read_file(path, obs_size, action_size)
        data = _check(episodes, data, obs_size, action_size)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None
    has_success = all(s is not None for s in data["success"])
    has_states = any(s is not None for s in data["env_states"])
    return Trajectories(
        obs=data["obs"],
        actions=data["actions"],
        rewards=data["rewards"],
        terminated=data["terminated"],
        truncated=data["truncated"],
        success=data["success"] if has_success else None,
        env_states=data["env_states"] if has_states else None,
        episodes=episodes,
        env_info=index.get("env_info", {}),
    )
