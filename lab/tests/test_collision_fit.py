"""lab.validation.collision_fit: the primitive/hull geometry behind the xArm6 collision-shape fits."""

import numpy as np
import pytest

from lab.validation import collision_fit as cf


def _box_corners(half, pos, angle):
    """The 8 corners of a box rotated by ``angle`` about x, in the body frame."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return (signs * half) @ r.T + pos


def _quat_x(angle):
    return (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)


def test_inside_primitive_box_and_capsule_poses():
    q = _quat_x(np.pi / 2)  # local z -> body -y
    pts = np.array([[0, -0.029, 0], [0, -0.031, 0], [0, 0, 0.029]])
    # capsule of radius 5 mm, half length 25 mm along its local z, centred at the origin
    assert cf.inside_primitive(pts, "capsule", (0.005, 0.025), (0, 0, 0), q).tolist() == [True, False, False]
    # a box of half sizes (1, 2, 3) cm turned the same way and moved by +1 cm along y spans y -2 .. 4 cm, z +-2 cm
    box_pts = np.array([[0, 0.035, 0.015], [0, -0.025, 0], [0, 0, 0.025], [0.011, 0, 0]])
    assert cf.inside_primitive(box_pts, "box", (0.01, 0.02, 0.03), (0, 0.01, 0), q).tolist() == [
        True,
        False,
        False,
        False,
    ]
    with pytest.raises(ValueError, match="unsupported primitive"):
        cf.inside_primitive(pts, "ellipsoid", (1, 1, 1), (0, 0, 0), q)


def test_mesh_kind_is_its_vertices_hull_at_the_geom_pose():
    half, pos, q = np.array([0.01, 0.02, 0.03]), (0.0, 0.01, 0.0), _quat_x(np.pi / 2)
    corners = _box_corners(half, np.zeros(3), 0.0)
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, (2000, 3))
    assert (cf.inside_primitive(pts, "mesh", corners, pos, q) == cf.inside_primitive(pts, "box", half, pos, q)).all()
    lo, hi = cf.primitive_bounds("mesh", corners, pos, q)
    np.testing.assert_allclose(np.stack([lo, hi]), np.stack(cf.primitive_bounds("box", half, pos, q)), atol=1e-12)


def test_primitive_bounds_are_exact():
    lo, hi = cf.primitive_bounds("capsule", (0.005, 0.02), (0, 0.01, 0.03), _quat_x(np.pi / 2))
    np.testing.assert_allclose(lo, [-0.005, -0.015, 0.025], atol=1e-12)
    np.testing.assert_allclose(hi, [0.005, 0.035, 0.035], atol=1e-12)
    lo, hi = cf.primitive_bounds("box", (0.01, 0.01, 0.02), (0, 0, 0), _quat_x(np.pi / 4))
    np.testing.assert_allclose(hi, [0.01, 0.03 / np.sqrt(2), 0.03 / np.sqrt(2)], atol=1e-12)


def test_coverage_of_a_hull_by_itself_and_by_half_of_it():
    half, pos = np.array([0.01, 0.02, 0.03]), np.array([0.0, 0.005, 0.01])
    v = _box_corners(half, pos, 0.0)
    same = cf.coverage(v, lambda p: cf.inside_primitive(p, "box", half, pos, (1, 0, 0, 0)))
    assert same["iou"] > 0.99 and same["missed_m3"] < 0.02 * same["hull_m3"]
    np.testing.assert_allclose(same["hull_m3"], np.prod(2 * half), rtol=0.1)
    lower = cf.coverage(
        v, lambda p: cf.inside_primitive(p, "box", half * [1, 1, 0.5], pos - [0, 0, 0.015], (1, 0, 0, 0))
    )
    assert 0.45 < lower["iou"] < 0.55 and lower["added_m3"] < 0.02 * lower["hull_m3"]


def test_fit_box_recovers_a_rotated_offset_box():
    half, pos, angle = np.array([0.0075, 0.01, 0.022]), np.array([0.0, -0.011, 0.016]), 0.43
    box, iou = cf.fit_box(_box_corners(half, pos, angle))
    assert iou > 0.9
    np.testing.assert_allclose(box["pos"], pos, atol=1.5e-3)
    np.testing.assert_allclose(box["size"], half, atol=1.5e-3)
    fitted = 2 * np.arctan2(box["quat"][1], box["quat"][0])
    assert abs(np.sin(fitted - angle)) < 0.05  # a box is the same box turned by pi


def test_inscribed_box_stays_inside_a_wedge_that_the_iou_box_leaves():
    """On a wedge (a hull like the Robotiq inner finger's: thick at one end, thin at the other), the IoU-optimal
    box sticks out of the hull; the inscribed one has every corner on or inside every facet."""
    from scipy.spatial import ConvexHull

    yz = np.array([[0.0, 0.0], [-0.024, 0.006], [-0.019, 0.044], [-0.014, 0.044], [0.006, 0.002]])
    v = np.array([[x, y, z] for x in (-0.0075, 0.0075) for y, z in yz])
    eq = ConvexHull(v).equations

    def outside(box):
        return float((cf._box_corners(box["size"], box["pos"], box["quat"]) @ eq[:, :3].T + eq[:, 3]).max())

    loose, iou = cf.fit_box(v)
    tight, tight_iou = cf.fit_box(v, inscribed=True)
    assert outside(loose) > 1e-3 and outside(tight) < 1e-6
    assert 0.3 < tight_iou < iou
