"""ManiSkill tabletop cube tasks on MJX.  ``make_task(task, robot, **options)`` is what ``envs.make``
calls; see ``envs.tasks.base.CubeTaskEnv`` for the options and the episode semantics."""

from __future__ import annotations

from envs import TASKS, physics_stack  # TASKS: the one list (envs/__init__.py)

# Every module of this package imports mujoco.mjx; check the installed pair first (one clear line instead of
# an AttributeError deep inside model loading) and keep mjx's warp notices off stdout.
physics_stack.import_mjx()


def make_task(task: str, robot: str = "panda", **options):
    """Builds ``task`` for ``robot`` (a name or a ``RobotSpec``).  Unknown names raise ``ValueError``."""
    from envs.robots import RobotSpec, get_robot

    spec = robot if isinstance(robot, RobotSpec) else get_robot(robot)
    if task == "PickCube":
        from envs.tasks.pick_cube import PickCube as cls
    elif task == "PushCube":
        from envs.tasks.push_cube import PushCube as cls
    elif task == "StackCube":
        from envs.tasks.stack_cube import StackCube as cls
    else:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    return cls(spec, **options)
