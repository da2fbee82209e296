"""Scene options from the command line, and the contact limit reaching MJX."""

import argparse

import pytest

import envs
from envs.tasks.scene import PhysicsOptions, parse_physics


def test_parse_physics_reads_each_field_type():
    got = parse_physics(
        "iterations=2, ls_iterations=3,max_contact_points=24,cone=elliptic,"
        "table_contacts_for_gripper=false,solref=0.02:1.0,torsional=0.01"
    )
    assert got == {
        "iterations": 2,
        "ls_iterations": 3,
        "max_contact_points": 24,
        "cone": "elliptic",
        "table_contacts_for_gripper": False,
        "solref": (0.02, 1.0),
        "torsional": 0.01,
    }
    assert parse_physics("") == {}
    PhysicsOptions(**got)


@pytest.mark.parametrize(
    "text, match",
    [
        ("iterations", "NAME=VALUE"),
        ("speed=3", "NAME one of"),
        ("iterations=two", "takes a int"),
        ("table_contacts_for_gripper=maybe", "takes a bool"),
        ("impratio=0", "ratio > 0"),
        ("cone=round", "pyramidal"),
    ],
)
def test_parse_physics_rejects_bad_settings_with_the_valid_names(text, match):
    with pytest.raises(ValueError, match=match):
        parse_physics(text)


def test_env_throughput_turns_bad_physics_into_an_argument_error():
    from benchmarks.env_throughput import physics_setting

    assert physics_setting("iterations=2,ls_iterations=2") == {"iterations": 2, "ls_iterations": 2}
    with pytest.raises(argparse.ArgumentTypeError, match="bad physics setting"):
        physics_setting("iterations=0.5")


def test_impratio_reaches_the_model():
    assert envs.make("PickCube", "panda").mj_model.opt.impratio == 1.0  # MuJoCo's default: the scene is unchanged
    env = envs.make("PickCube", "panda", physics={"cone": "elliptic", "impratio": 10.0})
    assert env.mj_model.opt.impratio == 10.0 and env.mj_model.opt.cone == 1  # mjCONE_ELLIPTIC


def test_robot_physics_defaults_start_the_scene_and_the_callers_settings_win():
    # the xArm6 collides with elliptic friction cones (RobotSpec.physics_defaults), the Panda keeps the pyramid
    xarm = envs.make("PushCube", "xarm6")
    assert xarm.physics.cone == "elliptic" and xarm.mj_model.opt.cone == 1  # mjCONE_ELLIPTIC
    assert envs.make("PushCube", "panda").mj_model.opt.cone == 0  # mjCONE_PYRAMIDAL
    override = envs.make("PushCube", "xarm6", physics={"cone": "pyramidal", "iterations": 3})
    assert override.mj_model.opt.cone == 0 and override.physics.iterations == 3
    explicit = PhysicsOptions(impratio=2.0)  # a whole PhysicsOptions replaces the robot's defaults
    assert envs.make("PushCube", "xarm6", physics=explicit).physics == explicit


def test_max_contact_points_limits_the_contacts_mjx_allocates():
    full = envs.make("StackCube", "panda", physics={"max_contact_points": -1})
    limited = envs.make("StackCube", "panda", physics={"max_contact_points": 24})
    n_full, n_limited = int(full._data0._impl.ncon), int(limited._data0._impl.ncon)
    assert n_full > 24 and n_limited == 24
    assert int(envs.make("StackCube", "panda")._data0._impl.ncon) == 24  # the default keeps the 24 deepest
    assert int(limited._data0._impl.nefc) < int(full._data0._impl.nefc)


def test_pair_impedances_and_solrefs_reach_only_their_pairs_and_default_to_the_global_ones():
    import mujoco
    import numpy as np

    def pair_values(env):  # (g1, g2) -> (solimp, solref) of each contact pair
        m = env.mj_model
        name = lambda kind, i: mujoco.mj_id2name(m, kind, i)  # noqa: E731
        out = {}
        for p in range(m.npair):
            g1, g2 = (name(mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in (m.pair_geom1[p], m.pair_geom2[p]))
            out[(g1, g2)] = (tuple(np.round(m.pair_solimp[p], 6)), tuple(np.round(m.pair_solref[p], 6)))
        return out

    base = pair_values(envs.make("PushCube", "panda"))
    default = (PhysicsOptions().solimp, PhysicsOptions().solref)
    assert set(base.values()) == {default}  # one impedance and one solref for every pair today
    table, finger = (0.99, 0.999, 0.001, 0.5, 2.0), (0.9, 0.95, 0.001, 0.5, 2.0)
    table_ref, finger_ref = (0.02, 2.0), (0.04, 0.5)
    got = pair_values(
        envs.make(
            "PushCube",
            "panda",
            physics={
                "table_solimp": table,
                "finger_solimp": finger,
                "table_solref": table_ref,
                "finger_solref": finger_ref,
            },
        )
    )
    assert got.keys() == base.keys()
    env = envs.make("PushCube", "panda")
    fingers, cubes = {g for gs in env.robot.finger_geoms for g in gs}, set(env.cubes)
    for (g1, g2), value in got.items():  # the gripper-table pairs keep solimp: only the cube's support is set
        pair = {g1, g2}
        want = (
            (table, table_ref)
            if pair & cubes and "table" in pair
            else (finger, finger_ref)
            if pair & cubes and pair & fingers
            else default
        )
        assert value == want, (g1, g2)
    assert parse_physics("table_solref=0.02:2")["table_solref"] == (0.02, 2.0)
    with pytest.raises(ValueError, match="2 numbers"):
        parse_physics("finger_solref=0.02")
    with pytest.raises(ValueError, match="5 numbers"):
        parse_physics("table_solimp=0.9:0.95")


def test_loop_softness_reaches_the_four_bar_equalities_and_bad_thresholds_are_refused():
    import numpy as np

    base = envs.make("PushCube", "xarm6").mj_model
    assert base.neq == 2 and np.all(base.eq_solimp[:, 0] > 0.999)  # the near-rigid loops of the robot spec
    soft = envs.make(
        "PushCube", "xarm6", physics=parse_physics("loop_solimp=0.99:0.995:0.001:0.5:2,loop_solref=0.01:2")
    ).mj_model
    np.testing.assert_allclose(soft.eq_solimp, [[0.99, 0.995, 0.001, 0.5, 2.0]] * 2)
    np.testing.assert_allclose(soft.eq_solref, [[0.01, 2.0]] * 2)
    np.testing.assert_array_equal(soft.pair_solimp, base.pair_solimp)  # the contacts are untouched
    assert parse_physics("loop_yield_above=0.1")["loop_yield_above"] == 0.1
    assert PhysicsOptions().loop_yield_above == 0.0  # JSON-safe default: no yield, every side projected
    with pytest.raises(ValueError, match="radians >= 0"):
        PhysicsOptions(loop_yield_above=-1.0)
    with pytest.raises(ValueError, match="5 numbers"):
        parse_physics("loop_solimp=0.9")


def test_gripper_table_solreffriction_reaches_only_the_gripper_table_pairs():
    import mujoco
    import numpy as np

    env = envs.make("PushCube", "xarm6", physics=parse_physics("gripper_table_solreffriction=0:-1000"))
    m = env.mj_model
    gripper = {g for gs in env.robot.finger_geoms for g in gs} | set(env.robot.gripper_geoms)
    name = lambda i: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(i))  # noqa: E731
    seen = 0
    for p in range(m.npair):
        pair = {name(m.pair_geom1[p]), name(m.pair_geom2[p])}
        want = [0.0, -1000.0] if "table" in pair and pair & gripper else [0.0, 0.0]  # 0 0: friction uses solref
        np.testing.assert_array_equal(m.pair_solreffriction[p], want, err_msg=str(pair))
        seen += want[1] != 0
    assert seen == len(gripper)  # every gripper geom has its table pair
    with pytest.raises(ValueError, match="gripper_table_solreffriction"):
        PhysicsOptions(gripper_table_solreffriction=(0.02,))
