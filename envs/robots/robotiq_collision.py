"""The Robotiq 2F-85's inner and outer finger collision shapes, as MuJoCo convex meshes
(``lab/notes/xarm6_gripper.md``, *Finger shapes fitted to PhysX's hulls*).  ``envs.robots.xarm6`` builds the
gripper around them."""

# The inner and outer fingers' collision shapes: prisms along the joint axis x, each a polygon in the link's
# (y, z) plane (m) swept over +-half width.  PhysX collides with the convex hulls of the Robotiq meshes, which are
# such extrusions; these polygons are the 6 and 8 hull vertices that keep the most of the hull's profile area
# (94.8 % and 96.7 %), measured with lab/validation/collision_fit.py (lab/notes/xarm6_gripper.md).
# The capsules they replace covered 49 % / 40 % of the hulls by volume (IoU).
INNER_FINGER_PROFILE = (
    (-0.0189, 0.04451),
    (-0.0239, 0.01351),
    (-0.01995, 0.00088),
    (-0.00205, -0.00564),
    (0.00556, 0.00225),
    (-0.0139, 0.04451),
)
INNER_FINGER_HALF_WIDTH = 0.0075
OUTER_FINGER_PROFILE = (
    (0.01206, 0.04635),
    (0.01087, 0.05079),
    (0.00554, 0.0531),
    (0.00016, 0.0479),
    (-0.00595, 0.00077),
    (-0.00513, -0.00311),
    (0.00057, -0.00597),
    (0.00595, -0.00077),
)
OUTER_FINGER_HALF_WIDTH = 0.0135


def _prism(name: str, profile, half_width: float) -> str:
    """A ``<mesh>`` asset: the (y, z) polygon ``profile`` swept over x in [-half_width, half_width]."""
    verts = " ".join(f"{x:.6g} {y:.6g} {z:.6g}" for x in (-half_width, half_width) for y, z in profile)
    return f'<mesh name="{name}" vertex="{verts}"/>'


def mjcf_asset() -> str:
    """``<asset>`` children the body needs: the finger prisms (both sides share them; the left side's frames are
    the right side's turned by pi about z)."""
    return _prism("robotiq_inner_finger_prism", INNER_FINGER_PROFILE, INNER_FINGER_HALF_WIDTH) + _prism(
        "robotiq_outer_finger_prism", OUTER_FINGER_PROFILE, OUTER_FINGER_HALF_WIDTH
    )
