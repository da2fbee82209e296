"""Forward kinematics of both robots against ManiSkill 3.0.1 (fixtures ``fk_<robot>.npz``): every compared link,
the TCP and the pads within 1 mm and 1e-3 rad, and the TCP quaternion's sign as ManiSkill reports it (the sign
is part of the observation)."""

from __future__ import annotations

import pytest

from envs.validation import fk_check, parity

LINKS = {
    "panda": {"panda_hand_tcp", "panda_leftfinger", "panda_rightfinger", "panda_leftfinger_pad"},
    "xarm6": {"eef", "left_inner_finger_pad", "right_inner_finger_pad", "robotiq_arg2f_base_link"},
}


@pytest.mark.parametrize("robot", sorted(LINKS))
def test_forward_kinematics_matches_maniskill(robot):
    if not (parity.FIXTURES / f"fk_{robot}.npz").exists():
        pytest.skip(f"fk_{robot}.npz not generated")
    r = fk_check.fk_errors(robot)
    assert r["configs"] >= 100
    assert LINKS[robot] <= set(r["links_compared"])
    assert r["max_pos_err_m"] < 1e-3
    assert r["max_rot_err_rad"] < 1e-3
    assert r["tcp_quat_err_signed"] < 1e-4
