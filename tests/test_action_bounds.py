"""The learners scale their actions to the env's box: normalised for the Panda, raw gripper radians for the xArm6."""

import numpy as np

import envs
from rdrl_jax.loop import action_bounds


def test_panda_box_is_normalised():
    low, high = action_bounds(envs.make("PickCube", "panda"))
    np.testing.assert_array_equal(low, -np.ones(8))
    np.testing.assert_array_equal(high, np.ones(8))


def test_xarm6_gripper_box_is_raw_radians():
    env = envs.make("PickCube", "xarm6")
    low, high = action_bounds(env)
    assert low.shape == high.shape == (env.action_size,) == (7,)
    np.testing.assert_allclose(low, [-1, -1, -1, -1, -1, -1, 0.0])
    np.testing.assert_allclose(high, [1, 1, 1, 1, 1, 1, 0.81])
