"""The validation report's metrics on synthetic inputs (no physics): what they count, and where; and the package's
recorded sets (``envs/validation/fixtures``, ``holdout``): what a held-out set must hold to be one."""

import numpy as np
import pytest

from envs.validation.parity import cube_track, held_cube_slip, per_joint_tracking
from envs.validation.set_names import HELD_OUT


def _demo(T, success_from):
    E = len(T)
    fx = {"T": np.asarray(T), "success": np.zeros((E, max(T)), bool)}
    for e, s in enumerate(success_from):
        if s is not None:
            fx["success"][e, s : T[e]] = True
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


def test_the_validation_sets_share_no_reset_seed():
    # a held-out set is only held out if none of its episodes is one the port was tuned on
    from envs.validation import parity

    roots = parity.DEMO_SETS
    compared = 0
    for task, robot in ((t, r) for t in ("PickCube", "PushCube", "StackCube") for r in ("panda", "xarm6")):
        seeds = {}
        for name, root in roots.items():
            for path in sorted(root.glob(f"{task}_{robot}_*.npz")):
                with np.load(path) as f:
                    if "seed" in f.files:
                        seeds.setdefault(name, set()).update(int(x) for x in np.ravel(f["seed"]))
        names = sorted(seeds)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                assert not seeds[a] & seeds[b], (task, robot, a, b, sorted(seeds[a] & seeds[b])[:5])
                compared += 1
    assert compared >= 3  # the xArm6's fixtures against its held-out set, per task


@pytest.mark.parametrize("held_out", HELD_OUT)
def test_holdout_demo_tracks_start_at_the_recorded_state_and_end_with_the_episode(held_out):
    from envs.validation import parity

    for task, cubes in (("PickCube", ["cube"]), ("PushCube", ["cube"]), ("StackCube", ["cubeA", "cubeB"])):
        fx = parity.load(task, "xarm6", "demo", parity.HELD_OUT_SETS[held_out])
        for c in cubes:
            track = fx[f"track__{c}"]
            assert track.shape[:2] == fx["qpos"].shape[:2]
            np.testing.assert_allclose(track[:, 0], fx[f"actor__{c}"][:, 0, :7], atol=1e-6)
            for e, T in enumerate(fx["T"]):  # finite through the episode's last state, NaN after it
                assert np.isfinite(track[e, : T + 1]).all() and np.isnan(track[e, T + 1 :]).all()


def _held_demo(T=6, dt=0.05):
    fx = {"T": np.array([T]), "qpos": np.zeros((1, T + 1, 3)), "is_grasped": np.zeros((1, T), bool)}
    v_cmd = np.zeros((1, T, 3))
    v_cmd[0, :, 1] = 0.2  # joint 1 commanded at 0.2 rad/s throughout
    fx["qpos"][0, :, 1] = 0.2 * dt * np.arange(T + 1)  # ... and ManiSkill follows it exactly
    return fx, v_cmd


def test_command_drift_is_zero_where_maniskill_follows_its_command():
    from envs.validation.parity import command_drift

    fx, v_cmd = _held_demo()
    fx["is_grasped"][:] = True
    out = command_drift(fx, v_cmd, arm_dofs=2, control_dt=0.05)
    assert out["episodes_drifting"] == [] and np.isclose(out["episodes"][0]["drift_rad"], 0.0, atol=1e-9)


def test_command_drift_integrates_only_the_held_steps_and_only_arm_joints():
    from envs.validation.parity import command_drift

    fx, v_cmd = _held_demo()
    q = fx["qpos"][0]
    q[4:, 0] += 0.03  # joint 0 jumps by 0.03 rad during step 3 (states 3 -> 4)
    q[2:, 2] += 1.0  # joint 2 is not an arm joint here: ignored
    out = command_drift(fx, v_cmd, arm_dofs=2, control_dt=0.05, tol=0.01)
    assert out["episodes_drifting"] == []  # the jump happened while the cube was not held
    fx["is_grasped"][0, 3] = True
    out = command_drift(fx, v_cmd, arm_dofs=2, control_dt=0.05, tol=0.01)
    assert out["episodes_drifting"] == [0] and np.isclose(out["episodes"][0]["drift_rad"], 0.03)
    v_cmd[0, 3, 0] = 0.5  # ... unless the command changed at that step: a drive's transient, not counted
    out = command_drift(fx, v_cmd, arm_dofs=2, control_dt=0.05, tol=0.01)
    assert out["episodes_drifting"] == [] and out["episodes"][0]["drift_rad"] < 1e-9


def test_command_drift_on_the_held_out_recordings_separates_two_kinds_of_episode():
    # ManiSkill's arm either follows its command while holding the cube (<= 2 mrad over a whole episode) or, in
    # some StackCube episodes, leaves it by tens of mrad (lab/notes/xarm6_gripper.md, *ManiSkill's own arm leaves
    # its command*); nothing in between
    from envs.robots import get_robot
    from envs.validation import parity

    robot = get_robot("xarm6")
    for task, some_drift in (("PickCube", False), ("StackCube", True)):
        fx = parity.load(task, "xarm6", "demo", parity.HOLDOUT)
        v_cmd = parity.velocity_targets(robot, fx["actions"])
        drift = np.array([r["drift_rad"] for r in parity.command_drift(fx, v_cmd, robot.arm_dofs, 0.05)["episodes"]])
        assert np.all((drift < 0.002) | (drift > 0.02)), (task, drift)
        assert bool(np.any(drift > 0.02)) == some_drift and np.any(drift < 0.002), (task, drift)


def _turning_tcp(q):
    """A TCP at (q0, 0, 0.5) turned by q1 about z: enough to tell the gripper's frame from the world's."""
    c, s = np.cos(q[1]), np.sin(q[1])
    return np.array([q[0], 0.0, 0.5]), np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_held_cube_slip_is_zero_for_a_cube_that_moves_with_the_gripper_and_measures_one_that_slides():
    T, E = 12, 2
    q = np.zeros((E, T + 1, 2))
    q[:, :, 0] = np.linspace(0.0, 0.3, T + 1)  # the gripper moves +x and turns while it holds the cube
    q[:, :, 1] = np.linspace(0.0, 1.0, T + 1)
    held = np.zeros((E, T), bool)
    held[:, 2:10] = True
    cube = np.zeros((E, T + 1, 2, 3))
    for e in range(E):
        for t in range(T + 1):
            pos, rot = _turning_tcp(q[e, t])
            cube[e, t, 0] = pos + rot @ np.array([0.0, 0.0, -0.03])  # 3 cm below the TCP, in its frame
    slid = cube.copy()
    slid[1, 10:, 0] += np.array([0.0, 0.0, -0.004])  # the second episode's cube slips 4 mm down
    fx = {
        "T": np.array([T, T]),
        "is_grasped": held,
        "qpos": q,
        "track__cubeA": np.concatenate([cube[:, :, 0], np.ones((E, T + 1, 4))], -1),
    }
    out = held_cube_slip(fx, q, slid, _turning_tcp, "cubeA", settle=1)
    first, second = out["episodes"]
    assert first["held_steps"] == 6 and first["replay_norm_m"] < 1e-12  # states 4 .. 10: rigid with the gripper
    assert np.allclose(second["replay_m"], [0.0, 0.0, -0.004]) and out["maniskill_worst_m"] < 1e-12
    assert np.isclose(out["replay_worst_m"], 0.004) and np.isclose(out["replay_median_m"], 0.002)


def test_held_cube_slip_skips_episodes_without_a_settled_grasp():
    q = np.zeros((2, 6, 2))
    fx = {
        "T": np.array([5, 5]),
        "is_grasped": np.array([[0, 0, 0, 0, 0], [0, 1, 1, 0, 0]], bool),
        "qpos": q,
        "track__cube": np.zeros((2, 6, 7)),
    }
    out = held_cube_slip(fx, q, np.zeros((2, 6, 1, 3)), _turning_tcp, "cube", settle=5)
    assert out == {"episodes": [None, None]}


def test_arm_commands_replace_only_the_arm_part():
    """The one-step comparison's three arm commands (shared by its ManiSkill and MJX sides)."""
    from envs.validation.arm_commands import arm_command

    acts = np.array([[0.5, -0.2, 0.1, 0.0, 0.3, -0.4, 0.8], [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, -1.0]])
    qvel = np.array([[2.0, -0.5, 0.0, 0.1, -3.0, 0.2, 9.0, 9.0], [0.0] * 8])
    hold = arm_command("hold", acts, qvel)
    np.testing.assert_allclose(hold[0], [1.0, -0.5, 0.0, 0.1, -1.0, 0.2, 0.8])  # clipped to the action box
    np.testing.assert_allclose(arm_command("zero", acts, qvel)[:, :6], 0.0)
    np.testing.assert_allclose(arm_command("zero", acts, qvel)[:, 6], acts[:, 6])  # the gripper keeps its command
    np.testing.assert_array_equal(arm_command("orig", acts, qvel), acts.astype(np.float32))
    np.testing.assert_allclose(arm_command("hold", acts[0], qvel[0]), hold[0])  # one action as a batch of one
    with pytest.raises(ValueError, match="unknown arm command"):
        arm_command("freeze", acts, qvel)


def test_host_info_names_the_cpu_and_its_widest_vector_set(tmp_path, monkeypatch):
    from envs.validation.host import host_info, widest_isa

    assert widest_isa(["fpu", "sse4_2", "avx", "avx2", "avx512f"]) == "avx512f"
    assert widest_isa(["fpu", "sse4_2", "avx", "avx2"]) == "avx2"
    assert widest_isa(["fpu"]) == "unknown"
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu sse4_2 avx avx2\n\n"
        "processor\t: 1\nmodel name\t: Other\nflags\t\t: fpu avx512f\n"
    )
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    assert host_info(info) == {"cpu": "Test CPU 9000", "isa": "avx2", "xla_flags": "--xla_cpu_max_isa=SSE4_2"}
    monkeypatch.delenv("XLA_FLAGS")
    missing = host_info(tmp_path / "absent")
    assert missing["isa"] == "unknown" and missing["xla_flags"] == "" and missing["cpu"]
