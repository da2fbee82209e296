"""The validation report's metrics on synthetic inputs (no physics): what they count, and where."""

import numpy as np

from envs.validation.parity import cube_track, per_joint_tracking


def _demo(T, success_from):
    E = len(T)
    fx = {"T": np.asarray(T), "success": np.zeros((E, max(T)), bool)}
    for e, s in enumerate(success_from):
        if s is not None:
            fx["success"][e, s:T[e]] = True
    return fx


def test_cube_track_window_ends_at_maniskills_first_success():
    # two episodes of 10 steps; ManiSkill succeeds at step 4 in the first, never in the second
    fx = _demo([10, 10], [4, None])
    ref = np.zeros((2, 11, 3), np.float32)
    fx["track__cube"] = np.concatenate([ref, np.ones((2, 11, 4), np.float32)], -1)  # poses: xyz + quat
    mjx = np.zeros((2, 11, 1, 3))
    mjx[0, 8:, 0, 0] = 0.5  # far off, but after the first episode's success (states 0..5 count)
    mjx[1, 3:, 0, 1] = 0.02  # leaves at state 3 and never comes back
    out = cube_track(fx, mjx, ["cube"], tol=0.01)
    assert out["episodes"][0] == {"max_err_m": 0.0, "left_at_step": None}
    assert out["episodes"][1]["left_at_step"] == 3
    assert np.isclose(out["episodes"][1]["max_err_m"], 0.02)
    assert out["within_tol"] == 0.5 and np.isclose(out["worst_max_err_m"], 0.02)


def test_cube_track_takes_the_worst_cube():
    fx = _demo([5], [None])
    fx["track__cubeA"] = np.zeros((1, 6, 7), np.float32)
    fx["track__cubeB"] = np.zeros((1, 6, 7), np.float32)
    mjx = np.zeros((1, 6, 2, 3))
    mjx[0, 2, 1] = (0.003, 0.004, 0.0)  # cubeB is 5 mm off at state 2
    out = cube_track(fx, mjx, ["cubeA", "cubeB"], tol=0.004)
    assert np.isclose(out["worst_max_err_m"], 0.005) and out["episodes"][0]["left_at_step"] == 2


def test_per_joint_tracking_is_relative_to_each_joints_motion():
    ref = np.zeros((1, 4, 2))
    ref[0, :, 0] = [0.0, 1.0, 2.0, 1.0]  # joint a moves 2 rad, joint b not at all (floor 0.05)
    q = ref.copy()
    q[0, 2, 0] += 0.2
    q[0, 1, 1] += 0.01
    rows = per_joint_tracking(q, ref, ["a", "b"])
    assert np.isclose(rows["a"]["max_rel"], 0.1) and np.isclose(rows["b"]["max_rel"], 0.2)


def test_holdout_demo_tracks_start_at_the_recorded_state_and_end_with_the_episode():
    from envs.validation import parity

    for task, cubes in (("PickCube", ["cube"]), ("PushCube", ["cube"]), ("StackCube", ["cubeA", "cubeB"])):
        fx = parity.load(task, "xarm6", "demo", parity.HOLDOUT)
        for c in cubes:
            track = fx[f"track__{c}"]
            assert track.shape[:2] == fx["qpos"].shape[:2]
            np.testing.assert_allclose(track[:, 0], fx[f"actor__{c}"][:, 0, :7], atol=1e-6)
            for e, T in enumerate(fx["T"]):  # finite through the episode's last state, NaN after it
                assert np.isfinite(track[e, : T + 1]).all() and np.isnan(track[e, T + 1:]).all()
