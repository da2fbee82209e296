"""``envs.tasks.drives.JointDrives``: the drive model a robot spec asks for, and clear errors for the ones that
cannot work. (Its numbers are held by the parity tests: tests/test_envs_panda.py, tests/test_envs_xarm6.py and
``python -m envs.validation``.)"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco")

from envs.robots import get_robot  # noqa: E402
from envs.tasks.drives import JointDrives  # noqa: E402


def drives(robot, **changes):
    # sys / mj_model are only read by a linkage servo; every check below fails before one is built
    return JointDrives(None, dataclasses.replace(robot, **changes), pads=[], obstacles=[], mj_model=None)


def test_the_panda_spec_gives_armature_drives_with_its_gains_and_tgs_iterations():
    panda = get_robot("panda")
    d = drives(panda)
    assert d.scheme == "armature" and d.solver_iterations == 15 and d.linkage is None
    np.testing.assert_array_equal(d.kp, panda.drive_kp)
    np.testing.assert_array_equal(d.flim, panda.drive_force_limit)
    assert int(d.arm_mask.sum()) == panda.arm_dofs and d.nr == panda.nq


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(drive_scheme="explicit"), "unknown drive_scheme 'explicit'; valid: resolve, armature"),
        (dict(drive_scheme="resolve"), "drive_solver_iterations needs drive_scheme='armature'"),
    ],
)
def test_drive_schemes_that_cannot_work_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        drives(get_robot("panda"), **changes)


def test_a_linkage_gripper_needs_the_armature_scheme():
    xarm6 = get_robot("xarm6")
    assert xarm6.linkage_drive is not None
    with pytest.raises(ValueError, match="linkage_drive needs drive_scheme='armature'"):
        drives(xarm6, drive_scheme="resolve", drive_solver_iterations=None)
