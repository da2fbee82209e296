"""Fixtures shared by the robot test modules (tests/test_envs_panda.py, tests/test_envs_xarm6.py).

A module names its robot with ``ROBOT = "panda"`` (or ``"xarm6"``); ``runners`` then gives one
``envs.validation.parity.Runner`` per task for that robot (one jitted ``vmap(step)`` over the fixtures' batch),
built on first use and shared by every test of the module, because on CPU the MJX compile dominates.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def runners(request):
    from envs.validation import parity

    robot = getattr(request.module, "ROBOT", None)
    if robot is None:
        raise RuntimeError(f"{request.module.__name__} uses the runners fixture: set ROBOT = 'panda' or 'xarm6'")
    cache = {}

    def get(task):
        if task not in cache:
            cache[task] = parity.Runner(task, robot)
        return cache[task]

    return get


@pytest.fixture(scope="module")
def pick(runners):
    return runners("PickCube")
