"""Robot specs (``RobotSpec``) by ManiSkill uid-like name.  ``get_robot(name)`` imports lazily so that a
robot module that is still being written (or absent) does not break the others."""

from __future__ import annotations

from envs import ROBOTS  # the one list (envs/__init__.py)
from envs.robots.base import RobotSpec


def get_robot(name: str) -> RobotSpec:
    """Returns the ``RobotSpec`` for ``name``; ``ValueError`` listing valid names otherwise."""
    if name == "panda":
        from envs.robots.panda import PANDA

        return PANDA
    if name == "xarm6":
        from envs.robots import xarm6  # written in parallel by the xArm6 port

        return xarm6.XARM6
    raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(ROBOTS)}")
