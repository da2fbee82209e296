"""The validation report's metrics on synthetic inputs (no physics): what they count, and where; one slow test
poses the model at ManiSkill's recorded states (the diagnostic ``trace_contacts --at-maniskill-states``)."""

import numpy as np
import pytest

from envs.validation.parity import cube_track, held_cube_slip, per_joint_tracking
from envs.validation.set_names import HELD_OUT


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


def test_the_validation_sets_share_no_reset_seed():
    # a held-out set is only held out if none of its episodes is one the port was tuned on
    from envs.validation import parity

    roots = {"fixtures": parity.FIXTURES, **parity.HELD_OUT_SETS}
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
            for b in names[i + 1:]:
                assert not seeds[a] & seeds[b], (task, robot, a, b, sorted(seeds[a] & seeds[b])[:5])
                compared += 1
    assert compared >= 3 * 6 + 3 * 3  # xarm6: fixtures and three held-out sets per task; panda: fixtures, holdout2, 3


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
                assert np.isfinite(track[e, : T + 1]).all() and np.isnan(track[e, T + 1:]).all()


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
    # some StackCube episodes, leaves it by tens of mrad (NOTES_xarm6_gripper.md, *ManiSkill's own arm leaves its
    # command*); nothing in between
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
    fx = {"T": np.array([T, T]), "is_grasped": held, "qpos": q, "track__cubeA": np.concatenate(
        [cube[:, :, 0], np.ones((E, T + 1, 4))], -1)}
    out = held_cube_slip(fx, q, slid, _turning_tcp, "cubeA", settle=1)
    first, second = out["episodes"]
    assert first["held_steps"] == 6 and first["replay_norm_m"] < 1e-12  # states 4 .. 10: rigid with the gripper
    assert np.allclose(second["replay_m"], [0.0, 0.0, -0.004]) and out["maniskill_worst_m"] < 1e-12
    assert np.isclose(out["replay_worst_m"], 0.004) and np.isclose(out["replay_median_m"], 0.002)


def test_held_cube_slip_skips_episodes_without_a_settled_grasp():
    q = np.zeros((2, 6, 2))
    fx = {"T": np.array([5, 5]), "is_grasped": np.array([[0, 0, 0, 0, 0], [0, 1, 1, 0, 0]], bool), "qpos": q,
          "track__cube": np.zeros((2, 6, 7))}
    out = held_cube_slip(fx, q, np.zeros((2, 6, 1, 3)), _turning_tcp, "cube", settle=5)
    assert out == {"episodes": [None, None]}


def test_maniskill_arm_actions_command_maniskills_own_arm_velocity_only_on_held_steady_steps():
    from envs.robots import get_robot
    from envs.validation import parity
    from envs.validation.what_if import maniskill_arm_actions

    robot = get_robot("xarm6")
    T, n, dt = 8, robot.arm_dofs, 0.05
    acts = np.zeros((1, T, robot.action_size), np.float32)
    acts[0, :, :n] = 0.2  # a steady command ...
    v_cmd = parity.velocity_targets(robot, acts)[0, 0, :n]
    v_ms = v_cmd + 0.01  # ... that ManiSkill's arm leaves by 0.01 rad/s
    qpos = np.zeros((1, T + 1, robot.nq))
    qpos[0, :, :n] = np.arange(T + 1)[:, None] * dt * v_ms
    held = np.zeros((1, T), bool)
    held[0, 3:6] = True
    fx = {"T": np.array([T]), "actions": acts, "qpos": qpos, "is_grasped": held}
    out = maniskill_arm_actions(fx, robot, dt)
    v_new = parity.velocity_targets(robot, out)[0, :, :n]
    assert np.allclose(v_new[3:6], v_ms, atol=1e-5)  # held and steady: ManiSkill's realised velocity
    assert np.allclose(v_new[:3], v_cmd) and np.allclose(v_new[6:], v_cmd)  # elsewhere: the recorded command
    assert np.array_equal(out[..., n:], acts[..., n:])  # the gripper's action is untouched


def test_perturbed_moves_only_the_initial_joint_angles_and_repeats_per_seed():
    from envs.validation.what_if import perturbed

    art = np.zeros((3, 4, 13 + 2 * 12), np.float32)
    fx = {"articulation__xarm6_robotiq": art, "actions": np.ones((3, 3, 7), np.float32)}
    a = perturbed(fx, "xarm6_robotiq", 12, 1e-3, seed=0)
    d = a["articulation__xarm6_robotiq"] - art
    assert np.abs(d[:, 0, 13:25]).max() > 1e-4 and np.abs(d[:, 0, 13:25]).max() < 1e-2  # ~N(0, 1e-3)
    d[:, 0, 13:25] = 0
    assert not d.any()  # nothing else: later steps, root pose and velocities
    assert a["actions"] is fx["actions"] and not fx["articulation__xarm6_robotiq"].any()  # the input is not changed
    b, c = (perturbed(fx, "xarm6_robotiq", 12, 1e-3, seed=s)["articulation__xarm6_robotiq"] for s in (0, 1))
    assert np.array_equal(b, a["articulation__xarm6_robotiq"]) and not np.array_equal(b, c)


def test_cube_heights_reads_the_first_cube_over_the_window_of_control_steps():
    from envs.validation.what_if import cube_heights

    xyz = np.full((2, 7, 2, 3), 0.02)  # 2 demos, 6 control steps (+ the initial state), 2 cubes
    xyz[0, 3, 0, 2] = 0.008  # pressed into the table after step 2 (state 3)
    xyz[0, 6, 0, 2] = 0.09  # thrown after step 5: outside the window 1:4
    xyz[1, 2, 1, 2] = 0.001  # the second cube does not count
    xyz[1, 5:, 0, 2] = np.nan  # a shorter episode's padding
    h = cube_heights(xyz, 1, 4)
    assert h["steps"] == [1, 4]
    assert np.allclose(h["min_m"], [0.008, 0.02]) and np.allclose(h["max_m"], [0.02, 0.02])


def test_contact_rows_list_only_forceful_contacts_on_the_geom_deepest_first():
    from envs.validation.trace_contacts import contact_rows

    names = ["table", "pad", "cube", "other"]
    g1, g2 = np.array([0, 1, 1, 3, 0]), np.array([2, 2, 2, 0, 2])
    dist = np.array([-0.001, -0.004, -0.002, -0.05, -0.03])
    force = np.array([5.0, 12.0, 0.0, 99.0, 2.4])  # the third is inactive; the fourth does not touch the cube
    normal = np.tile([0.0, 0.0, 1.0], (5, 1))
    rows = contact_rows(names, g1, g2, dist, force, normal, geom=2)
    assert rows == ["table-cube d=-30.0mm F=2N n=(0.00,0.00,1.00)", "pad-cube d=-4.0mm F=12N n=(0.00,0.00,1.00)",
                    "table-cube d=-1.0mm F=5N n=(0.00,0.00,1.00)"]
    assert contact_rows(names, g1, g2, dist, force, normal, geom=2, min_force=10.0) == [rows[1]]


@pytest.mark.slow
def test_maniskill_overlaps_poses_the_model_at_maniskills_recorded_states():
    # held-out PushCube demo 22: the closed pads come down onto the cube's top face at step 22 (ManiSkill's own
    # states overlap our pad boxes by < 1 mm there, vertically), and nothing of the robot is near the cube at first
    from envs.validation.trace_contacts import maniskill_overlaps

    first = list(maniskill_overlaps("PushCube", 22, 0, 1))
    assert first == ["t=0 (state after it) "]
    (line,) = maniskill_overlaps("PushCube", 22, 22, 23)
    rows = line.split(") ", 1)[1].split("; ")
    pads = [r for r in rows if "_inner_finger_pad " in r]
    assert len(pads) == 2
    for r in pads:
        depth_mm = float(r.split()[1].removesuffix("mm"))
        assert -1.0 < depth_mm < 0.0 and "0.00,1.00)" in r  # overlapping, along the vertical


def test_touch_kind_tells_pads_on_top_from_pushes_behind_and_finger_sides():
    from envs.validation.trace_contacts import touch_kind

    up, along_x, diagonal = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.8, 0.6])
    assert touch_kind([]) == "none"
    assert touch_kind([("left_inner_finger_pad", -0.0006, up), ("right_inner_finger_pad", 0.0, along_x)]) == "top"
    assert touch_kind([("left_inner_finger_pad", 0.0, along_x), ("right_inner_finger_pad", 0.0, -along_x)]) \
        == "pads behind"
    assert touch_kind([("right_inner_finger_col", -0.0003, diagonal)]) == "finger side"
    assert touch_kind([("right_inner_finger_col", 0.001, along_x), ("left_inner_finger_pad", 0.0, along_x)]) \
        == "finger side"


@pytest.mark.slow
def test_first_touch_finds_the_pads_on_top_of_demo_22_and_behind_the_cube_in_demo_3():
    # NOTES_xarm6_gripper.md, *PhysX loses its own PushCube demos*: demo 22's pads come down onto the cube's top, demo
    # 3's push it from behind
    from envs.validation.trace_contacts import first_touch

    lines = list(first_touch("PushCube"))
    assert len(lines) == 24
    assert lines[22].startswith("demo 22 T=95 cube moves at 24: top |")
    assert lines[3].startswith("demo 3 T=218 cube moves at 171: pads behind |")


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


def test_loop_offsets_measure_how_far_each_four_bar_leaves_its_manifold():
    from envs.validation.linkage_offsets import loop_offsets

    names = ["j1", "left_outer_knuckle_joint", "right_outer_knuckle_joint", "left_inner_finger_joint",
             "right_inner_finger_joint"]
    q = np.zeros((2, 4, 5))
    q[:, :, 1:3] = 0.5
    q[:, :, 3:5] = -0.5  # on the manifold: inner finger = -outer knuckle
    q[0, 2, 4] = -0.2  # episode 0's right loop opens by 0.3 rad at step 2
    q[1, 3, 3] = 9.0  # episode 1's only offset lies in its padding (T = 2)
    np.testing.assert_allclose(loop_offsets(q, names, [3, 2]), [0.3, 0.0])
    with pytest.raises(ValueError, match="no Robotiq four-bar joints"):
        loop_offsets(q[..., :3], names[:3], [3, 2])
    with pytest.raises(ValueError, match="want"):
        loop_offsets(q[0], names, [3])


def test_maniskills_own_push_demos_open_the_robotiq_loop_and_its_grasps_do_not():
    # NOTES_xarm6_gripper.md, *Pads jammed on the table*: PhysX's D6 loop closure opens once the closed pads press on
    # the table
    from envs.validation import parity
    from envs.validation.linkage_offsets import loop_offsets

    push = parity.load("PushCube", "xarm6", "demo", parity.HOLDOUT2)
    pick = parity.load("PickCube", "xarm6", "demo", parity.HOLDOUT2)
    assert loop_offsets(push["qpos"], push["joint_names"], push["T"]).min() > 0.2
    assert loop_offsets(pick["qpos"], pick["joint_names"], pick["T"]).max() < 0.1


@pytest.mark.slow
def test_trace_lists_the_contacts_on_a_named_geom():
    # holdout2 PushCube demo 2, step 54: the closed pads are pressed into the table (*Pads jammed on the table* in the
    # notes)
    from envs.validation import parity
    from envs.validation.trace_contacts import trace

    lines = list(trace("PushCube", 2, 54, 55, root=parity.HOLDOUT2, geom="table"))
    assert len(lines) == 5  # one per substep
    assert all("table-left_inner_finger_pad" in line and "table-right_inner_finger_pad" in line for line in lines)
    with pytest.raises(ValueError, match="no such geom"):
        list(trace("PushCube", 2, 54, 55, root=parity.HOLDOUT2, geom="tabel"))


def test_host_info_names_the_cpu_and_its_widest_vector_set(tmp_path, monkeypatch):
    from envs.validation.host import host_info, widest_isa

    assert widest_isa(["fpu", "sse4_2", "avx", "avx2", "avx512f"]) == "avx512f"
    assert widest_isa(["fpu", "sse4_2", "avx", "avx2"]) == "avx2"
    assert widest_isa(["fpu"]) == "unknown"
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu sse4_2 avx avx2\n\n"
                    "processor\t: 1\nmodel name\t: Other\nflags\t\t: fpu avx512f\n")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    assert host_info(info) == {"cpu": "Test CPU 9000", "isa": "avx2", "xla_flags": "--xla_cpu_max_isa=SSE4_2"}
    monkeypatch.delenv("XLA_FLAGS")
    missing = host_info(tmp_path / "absent")
    assert missing["isa"] == "unknown" and missing["xla_flags"] == "" and missing["cpu"]
