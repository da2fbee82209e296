"""The three arm commands of the one-step comparison (lab/notes/xarm6_gripper.md, *The gripper's one-step
response*), shared by the ManiSkill side (``one_step_maniskill.py``, which imports this file as a sibling: it runs
without MJX) and the MJX side (``one_step.py``).  numpy only."""

import numpy as np

MODES = ("orig", "hold", "zero")  # the recorded action; the arm held at its velocity; the arm stopped


def arm_command(mode: str, actions, qvel, arm_dofs: int = 6) -> np.ndarray:
    """Actions [..., A] with the arm part as ``mode`` says; ``qvel`` [..., dof] the joint velocities at each
    action's state (the xArm6's arm actions are rad/s in [-1, 1]); the gripper command is kept."""
    if mode not in MODES:
        raise ValueError(f"unknown arm command {mode!r}; valid: {', '.join(MODES)}")
    a = np.array(actions, np.float32)
    if mode == "hold":
        a[..., :arm_dofs] = np.clip(np.asarray(qvel)[..., :arm_dofs], -1, 1)
    elif mode == "zero":
        a[..., :arm_dofs] = 0.0
    return a
