"""ManiSkill-format datasets: exact round trip, buffer conversion, MC returns, filtering, every bad-file message."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest

from rdrl_jax import data

D, A = 5, 2


def make_traj(lengths=(4, 7, 3), seed=0) -> data.Trajectories:
    rng = np.random.default_rng(seed)
    obs, act, rew, term, trunc, succ, states, eps = [], [], [], [], [], [], [], []
    for i, t in enumerate(lengths):
        obs.append(rng.normal(size=(t + 1, D)).astype(np.float32))
        act.append(rng.uniform(-1, 1, size=(t, A)).astype(np.float32))
        rew.append(rng.uniform(0, 1, size=(t,)).astype(np.float32))
        term.append(np.zeros(t, bool))
        trunc.append(np.arange(t) == t - 1)
        succ.append(rng.uniform(size=t) > 0.5)
        states.append(
            {
                "actors": {"cube": rng.normal(size=(t + 1, 13)).astype(np.float32)},
                "articulations": {"panda": rng.normal(size=(t + 1, 31)).astype(np.float32)},
            }
        )
        eps.append(
            {
                "episode_id": 10 + i,
                "episode_seed": 100 + i,
                "control_mode": "pd_joint_vel",
                "elapsed_steps": t,
                "success": bool(succ[-1][-1]),
                "reset_kwargs": {"seed": 100 + i},
            }
        )
    return data.Trajectories(
        obs,
        act,
        rew,
        term,
        trunc,
        succ,
        states,
        eps,
        env_info={
            "env_id": "PickCube-v1",
            "max_episode_steps": 50,
            "env_kwargs": {"obs_mode": "state", "control_mode": "pd_joint_vel"},
        },
    )


def assert_same(a: data.Trajectories, b: data.Trajectories):
    assert a.episodes == b.episodes and a.env_info == b.env_info
    for name in ("obs", "actions", "rewards", "terminated", "truncated", "success"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
    if a.env_states is not None:
        for x, y in zip(a.env_states, b.env_states, strict=True):
            for group in x:
                for k in x[group]:
                    np.testing.assert_array_equal(x[group][k], y[group][k])


def test_h5_round_trip_is_exact(tmp_path):
    traj = make_traj()
    path = tmp_path / "trajectory.state.pd_joint_vel.h5"
    data.write_h5(path, traj)
    assert (tmp_path / "trajectory.state.pd_joint_vel.json").is_file()
    assert sorted(os.listdir(tmp_path)) == ["trajectory.state.pd_joint_vel.h5", "trajectory.state.pd_joint_vel.json"]
    back = data.read_h5(path, obs_size=D, action_size=A)
    assert_same(traj, back)
    with h5py.File(path) as f:  # ManiSkill's layout
        assert sorted(f.keys()) == ["traj_10", "traj_11", "traj_12"]
        assert sorted(f["traj_11"].keys()) == [
            "actions",
            "env_states",
            "obs",
            "rewards",
            "success",
            "terminated",
            "truncated",
        ]
        assert f["traj_11/obs"].shape == (8, D) and f["traj_11/env_states/actors/cube"].shape == (8, 13)


def test_buffer_conversion_pads_and_computes_mc_returns():
    traj = make_traj()
    buf = data.to_buffer(traj, gamma=0.8)
    assert buf.rows == 3 and buf.episode_length == 7 and int(buf.count) == 3
    np.testing.assert_array_equal(np.asarray(buf.length), [4, 7, 3])
    assert int(buf.num_transitions) == traj.num_transitions == 14
    for i, t in enumerate(traj.lengths):
        np.testing.assert_allclose(np.asarray(buf.mc_return[i, :t]), data.mc_returns(traj.rewards[i], 0.8), rtol=1e-5)
        g = 0.0
        for k in range(t - 1, -1, -1):  # the definition, by hand
            g = traj.rewards[i][k] + 0.8 * g
        np.testing.assert_allclose(float(buf.mc_return[i, 0]), g, rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(buf.obs[i, t + 1 :]), np.broadcast_to(traj.obs[i][-1], (7 - t, D)))
    back = data.from_buffer(buf)
    for name in ("obs", "actions", "rewards"):
        for x, y in zip(getattr(traj, name), getattr(back, name), strict=True):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="more than episode_length"):
        data.to_buffer(traj, 0.8, episode_length=5)


def test_filter_by_return_and_counts():
    traj = make_traj(lengths=(5, 5, 5, 5))
    rets = np.asarray([10.0, 9.0, 8.4, 8.6])
    traj.rewards = [np.full(5, r / 5, np.float32) for r in rets]
    kept = data.filter_by_return(traj, data.parse_filter("top15"))  # keep >= 0.85 * 10 = 8.5
    assert [e["episode_id"] for e in kept.episodes] == [10, 11, 13]
    assert data.filter_by_return(traj, data.parse_filter("all")).num_episodes == 4
    c = data.counts(kept)
    assert c["episodes"] == 3 and c["transitions"] == 15 and c["return_max"] == pytest.approx(10.0, rel=1e-5)
    for bad in ("top", "best15", "top150"):
        with pytest.raises(ValueError, match="valid: all, topX"):
            data.parse_filter(bad)


def test_load_dataset_end_to_end(tmp_path):
    path = tmp_path / "demos.h5"
    data.write_h5(path, make_traj())
    buf, info = data.load_dataset(path, obs_size=D, action_size=A, gamma=0.8, filter="top100")
    assert info["episodes"] == 3 and info["file_episodes"] == 3 and info["transitions"] == 14
    assert buf.obs.shape == (3, 8, D)


def test_newest_episodes_keep_the_last_whole_episodes_within_the_cap():
    """Reference difference 2: a dataset reads at most ``offline_buffer_size`` transitions, the file's newest episodes
    (what the reference's ring keeps when the file streams into it)."""
    traj = make_traj(lengths=(4, 7, 3, 5))
    assert data.newest_episodes(traj, 8).lengths.tolist() == [3, 5]  # 5 + 3 = 8; + 7 would be 15
    assert data.newest_episodes(traj, 14).lengths.tolist() == [3, 5]
    assert data.newest_episodes(traj, 15).lengths.tolist() == [7, 3, 5]
    assert data.newest_episodes(traj, 10_000).lengths.tolist() == [4, 7, 3, 5]
    assert [e["episode_id"] for e in data.newest_episodes(traj, 8).episodes] == [12, 13]  # file order kept
    assert data.newest_episodes(traj, None) is traj
    with pytest.raises(ValueError, match="more than max_transitions=4"):
        data.newest_episodes(traj, 4)


def test_select_dataset_filters_the_whole_file_then_caps():
    traj = make_traj(lengths=(6,) * 10)
    traj.rewards = [np.full(6, r, np.float32) for r in (1.0, 0.2, 0.95, 0.3, 0.99, 0.1, 0.5, 0.92, 0.4, 0.2)]
    used, info = data.select_dataset(traj, "top10", 12)  # returns >= 0.9 x best: episodes 0, 2, 4, 7; the last two
    assert [e["episode_id"] for e in used.episodes] == [14, 17]
    assert info == {
        "filter": "top10",
        "episodes": 2,
        "transitions": 12,
        "file_episodes": 10,
        "filtered_episodes": 4,
        "max_transitions": 12,
        "selection": "newest",
    }
    assert data.select_dataset(traj, None, None)[1]["episodes"] == 10
    assert data.METHOD_FILTERS == {
        "bc": "top15",
        "bc_gauss": "top10",
        "cql_h": "all",
        "cql_rho": "all",
        "calql": "all",
        "mcq": "all",
    }
    assert data.OFFLINE_BUFFER_SIZE == 10_000


# --- every bad-file case: one DatasetError line naming the file and the problem ----------------------


def _write(tmp_path, traj=None, name="bad.h5"):
    path = tmp_path / name
    data.write_h5(path, traj or make_traj())
    return path


def _edit_h5(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f)


def _case_missing_file(tmp_path):
    return tmp_path / "nope.h5", "file not found"


def _case_missing_sidecar(tmp_path):
    p = _write(tmp_path)
    os.remove(data.sidecar_path(p))
    return p, "JSON sidecar"


def _case_corrupt_sidecar(tmp_path):
    p = _write(tmp_path)
    with open(data.sidecar_path(p), "w") as f:
        f.write('{"episodes": [')
    return p, "not valid JSON"


def _case_empty(tmp_path):
    p = _write(tmp_path)
    with open(data.sidecar_path(p), "w") as f:
        json.dump({"env_info": {}, "episodes": []}, f)
    return p, "empty"


def _case_not_hdf5(tmp_path):
    p = _write(tmp_path)
    p.write_bytes(b"this is not an hdf5 file at all" * 10)
    return p, "not an HDF5 file"


def _case_truncated(tmp_path):
    p = _write(tmp_path, make_traj(lengths=(400, 300)))
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    return p, "truncated or corrupt"


def _case_missing_group(tmp_path):
    p = _write(tmp_path)
    _edit_h5(p, lambda f: f.__delitem__("traj_11"))
    return p, "traj_11 listed in the sidecar is missing"


def _case_missing_key(tmp_path):
    p = _write(tmp_path)
    _edit_h5(p, lambda f: f.__delitem__("traj_12/rewards"))
    return p, "traj_12 has no 'rewards'"


def _case_wrong_obs_size(tmp_path):
    traj = make_traj()
    traj.obs = [np.concatenate([o, o[:, :1]], 1) for o in traj.obs]
    return _write(tmp_path, traj), f"observation size {D + 1}, but the env's is {D}"


def _case_wrong_action_size(tmp_path):
    traj = make_traj()
    traj.actions = [a[:, :1] for a in traj.actions]
    return _write(tmp_path, traj), f"action size 1, but the env's is {A}"


def _case_dict_obs(tmp_path):
    p = _write(tmp_path)

    def fn(f):
        del f["traj_10/obs"]
        f.create_group("traj_10/obs").create_dataset("agent", data=np.zeros((5, 3)))

    _edit_h5(p, fn)
    return p, "obs_mode='state'"


def _case_length_mismatch(tmp_path):
    p = _write(tmp_path)

    def fn(f):
        del f["traj_10/obs"]
        f.create_dataset("traj_10/obs", data=np.zeros((3, D), np.float32))

    _edit_h5(p, fn)
    return p, "3 observations for 4 actions"


def _case_reward_shape(tmp_path):
    p = _write(tmp_path)

    def fn(f):
        del f["traj_10/rewards"]
        f.create_dataset("traj_10/rewards", data=np.zeros((2,), np.float32))

    _edit_h5(p, fn)
    return p, "rewards has shape (2,), expected (4,)"


def _case_nan(tmp_path):
    traj = make_traj()
    traj.actions[1][2, 0] = np.nan
    return _write(tmp_path, traj), "actions holds non-finite"


def _case_zero_length(tmp_path):
    traj = make_traj()
    traj.obs[0], traj.actions[0], traj.rewards[0] = traj.obs[0][:1], traj.actions[0][:0], traj.rewards[0][:0]
    traj.terminated[0], traj.truncated[0], traj.success[0] = (
        x[:0] for x in (traj.terminated[0], traj.truncated[0], traj.success[0])
    )
    traj.env_states[0] = None
    return _write(tmp_path, traj), "traj_10 has no transitions"


BAD = {name[len("_case_") :]: fn for name, fn in globals().items() if name.startswith("_case_")}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_gives_one_clear_error(tmp_path, case):
    path, problem = BAD[case](tmp_path)
    with pytest.raises(data.DatasetError) as err:
        data.load_dataset(path, obs_size=D, action_size=A, gamma=0.8)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)), msg
    assert problem in msg, msg
    assert isinstance(err.value, ValueError)
