"""The investigations' own measures (lab/validation): what-if replays, contact traces, the Robotiq's four-bar
offsets, on synthetic inputs and on the recorded sets; and the lab's held-out sets (lab/validation/holdout2-4): no
reset seed shared with any other set, ManiSkill's cube tracks where the episodes are."""

import numpy as np
import pytest

from lab.validation.sets import DEMO_SETS, HELD_OUT_SETS, LAB_HELD_OUT


def test_no_two_sets_share_a_reset_seed():
    # a held-out set is only held out if none of its episodes is one the port was tuned on
    compared = 0
    for task, robot in ((t, r) for t in ("PickCube", "PushCube", "StackCube") for r in ("panda", "xarm6")):
        seeds = {}
        for name, root in DEMO_SETS.items():
            for path in sorted(root.glob(f"{task}_{robot}_*.npz")):
                with np.load(path) as f:
                    if "seed" in f.files:
                        seeds.setdefault(name, set()).update(int(x) for x in np.ravel(f["seed"]))
        names = sorted(seeds)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                assert not seeds[a] & seeds[b], (task, robot, a, b, sorted(seeds[a] & seeds[b])[:5])
                compared += 1
    assert compared >= 3 * 6 + 3 * 3  # xarm6: fixtures and four held-out sets per task; panda: fixtures, holdout2, 3


@pytest.mark.parametrize("held_out", LAB_HELD_OUT)
def test_lab_demo_tracks_start_at_the_recorded_state_and_end_with_the_episode(held_out):
    from envs.validation import parity

    for task, cubes in (("PickCube", ["cube"]), ("PushCube", ["cube"]), ("StackCube", ["cubeA", "cubeB"])):
        fx = parity.load(task, "xarm6", "demo", HELD_OUT_SETS[held_out])
        for c in cubes:
            track = fx[f"track__{c}"]
            assert track.shape[:2] == fx["qpos"].shape[:2]
            np.testing.assert_allclose(track[:, 0], fx[f"actor__{c}"][:, 0, :7], atol=1e-6)
            for e, T in enumerate(fx["T"]):  # finite through the episode's last state, NaN after it
                assert np.isfinite(track[e, : T + 1]).all() and np.isnan(track[e, T + 1 :]).all()


def test_maniskill_arm_actions_command_maniskills_own_arm_velocity_only_on_held_steady_steps():
    from envs.robots import get_robot
    from envs.validation import parity
    from lab.validation.what_if import maniskill_arm_actions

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
    from lab.validation.what_if import perturbed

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
    from lab.validation.what_if import cube_heights

    xyz = np.full((2, 7, 2, 3), 0.02)  # 2 demos, 6 control steps (+ the initial state), 2 cubes
    xyz[0, 3, 0, 2] = 0.008  # pressed into the table after step 2 (state 3)
    xyz[0, 6, 0, 2] = 0.09  # thrown after step 5: outside the window 1:4
    xyz[1, 2, 1, 2] = 0.001  # the second cube does not count
    xyz[1, 5:, 0, 2] = np.nan  # a shorter episode's padding
    h = cube_heights(xyz, 1, 4)
    assert h["steps"] == [1, 4]
    assert np.allclose(h["min_m"], [0.008, 0.02]) and np.allclose(h["max_m"], [0.02, 0.02])


def test_contact_rows_list_only_forceful_contacts_on_the_geom_deepest_first():
    from lab.validation.trace_contacts import contact_rows

    names = ["table", "pad", "cube", "other"]
    g1, g2 = np.array([0, 1, 1, 3, 0]), np.array([2, 2, 2, 0, 2])
    dist = np.array([-0.001, -0.004, -0.002, -0.05, -0.03])
    force = np.array([5.0, 12.0, 0.0, 99.0, 2.4])  # the third is inactive; the fourth does not touch the cube
    normal = np.tile([0.0, 0.0, 1.0], (5, 1))
    rows = contact_rows(names, g1, g2, dist, force, normal, geom=2)
    assert rows == [
        "table-cube d=-30.0mm F=2N n=(0.00,0.00,1.00)",
        "pad-cube d=-4.0mm F=12N n=(0.00,0.00,1.00)",
        "table-cube d=-1.0mm F=5N n=(0.00,0.00,1.00)",
    ]
    assert contact_rows(names, g1, g2, dist, force, normal, geom=2, min_force=10.0) == [rows[1]]


@pytest.mark.slow
def test_maniskill_overlaps_poses_the_model_at_maniskills_recorded_states():
    # held-out PushCube demo 22: the closed pads come down onto the cube's top face at step 22 (ManiSkill's own
    # states overlap our pad boxes by < 1 mm there, vertically), and nothing of the robot is near the cube at first
    from lab.validation.trace_contacts import maniskill_overlaps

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
    from lab.validation.trace_contacts import touch_kind

    up, along_x, diagonal = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.8, 0.6])
    assert touch_kind([]) == "none"
    assert touch_kind([("left_inner_finger_pad", -0.0006, up), ("right_inner_finger_pad", 0.0, along_x)]) == "top"
    assert (
        touch_kind([("left_inner_finger_pad", 0.0, along_x), ("right_inner_finger_pad", 0.0, -along_x)])
        == "pads behind"
    )
    assert touch_kind([("right_inner_finger_col", -0.0003, diagonal)]) == "finger side"
    assert (
        touch_kind([("right_inner_finger_col", 0.001, along_x), ("left_inner_finger_pad", 0.0, along_x)])
        == "finger side"
    )


@pytest.mark.slow
def test_first_touch_finds_the_pads_on_top_of_demo_22_and_behind_the_cube_in_demo_3():
    # lab/notes/xarm6_gripper.md, *PhysX loses its own PushCube demos*: demo 22's pads come down onto the cube's top,
    # demo 3's push it from behind
    from lab.validation.trace_contacts import first_touch

    lines = list(first_touch("PushCube"))
    assert len(lines) == 24
    assert lines[22].startswith("demo 22 T=95 cube moves at 24: top |")
    assert lines[3].startswith("demo 3 T=218 cube moves at 171: pads behind |")


def test_loop_offsets_measure_how_far_each_four_bar_leaves_its_manifold():
    from lab.validation.linkage_offsets import loop_offsets

    names = [
        "j1",
        "left_outer_knuckle_joint",
        "right_outer_knuckle_joint",
        "left_inner_finger_joint",
        "right_inner_finger_joint",
    ]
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
    # lab/notes/xarm6_gripper.md, *Pads jammed on the table*: PhysX's D6 loop closure opens once the closed pads press
    # on the table
    from envs.validation import parity
    from lab.validation.linkage_offsets import loop_offsets

    push = parity.load("PushCube", "xarm6", "demo", HELD_OUT_SETS["holdout2"])
    pick = parity.load("PickCube", "xarm6", "demo", HELD_OUT_SETS["holdout2"])
    assert loop_offsets(push["qpos"], push["joint_names"], push["T"]).min() > 0.2
    assert loop_offsets(pick["qpos"], pick["joint_names"], pick["T"]).max() < 0.1


@pytest.mark.slow
def test_trace_lists_the_contacts_on_a_named_geom():
    # holdout2 PushCube demo 2, step 54: the closed pads are pressed into the table (*Pads jammed on the table* in the
    # notes)
    from lab.validation.trace_contacts import trace

    lines = list(trace("PushCube", 2, 54, 55, root=HELD_OUT_SETS["holdout2"], geom="table"))
    assert len(lines) == 5  # one per substep
    assert all("table-left_inner_finger_pad" in line and "table-right_inner_finger_pad" in line for line in lines)
    with pytest.raises(ValueError, match="no such geom"):
        list(trace("PushCube", 2, 54, 55, root=HELD_OUT_SETS["holdout2"], geom="tabel"))
