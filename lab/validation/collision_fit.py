"""How well the xArm6 port's collision primitives cover the hulls PhysX collides with (lab/notes/xarm6_gripper.md,
*Finger shapes fitted to PhysX's hulls*), and the box that covers each hull best.

    MS_ASSET_DIR=$PWD/../shared/maniskill_assets .venv-ms/bin/python lab/validation/maniskill_hulls.py
    python -m lab.validation.collision_fit runs/xarm6_hulls.npz

Per collision geom of the MJX model: the volume IoU with its link's PhysX hull, the hull volume it leaves out,
the volume it adds, and how far its bounds lie past the hull's along each axis of the link (positive: the geom
reaches further; the fingertip's reach down onto a cube is what matters on PushCube).  Then two boxes rotated
about the link's x axis (the Robotiq joints' common axis; every finger hull is an extrusion along it): the one
with the largest IoU and the largest one inside the hull.  Volumes are counted on a regular grid.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull

GRID = 48  # points per axis of the counting grid; IoU changes by < 0.01 from 48 to 96 on the finger hulls


def _facet_distances(points: np.ndarray, facets: np.ndarray) -> np.ndarray:
    """Signed distances [N, F] of ``points`` from the hull facets ``ConvexHull(...).equations`` (<= 0: inside)."""
    return points @ facets[:, :3].T + facets[:, 3]


def inside_hull(points: np.ndarray, vertices: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Which ``points`` [N, 3] lie in the convex hull of ``vertices`` [M, 3] (its facet half-spaces)."""
    return (_facet_distances(points, ConvexHull(vertices).equations) <= tol).all(axis=1)


def _rot(quat) -> np.ndarray:
    """The rotation matrix of a (w, x, y, z) quaternion, normalised first (MuJoCo's ``mju_quat2Mat``)."""
    import mujoco

    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, np.float64) / np.linalg.norm(quat))
    return m.reshape(3, 3)


def inside_primitive(points: np.ndarray, kind: str, size, pos, quat) -> np.ndarray:
    """Which ``points`` (body frame) lie in a MuJoCo box (``size``: half sizes), capsule (radius, half length
    along its z), sphere (radius) or convex mesh (``size``: its vertices [N, 3] in the geom frame) at ``pos`` /
    ``quat`` (w, x, y, z) in the body frame."""
    local = (points - np.asarray(pos)) @ _rot(quat)  # rows: R^T (p - pos)
    if kind == "mesh":
        return inside_hull(local, np.asarray(size))
    if kind == "box":
        return (np.abs(local) <= np.asarray(size[:3])).all(axis=1)
    if kind == "capsule":
        z = np.clip(local[:, 2], -size[1], size[1])
        return np.linalg.norm(local - np.stack([0 * z, 0 * z, z], 1), axis=1) <= size[0]
    if kind == "sphere":
        return np.linalg.norm(local, axis=1) <= size[0]
    raise ValueError(f"unsupported primitive {kind!r}; supported: box, capsule, sphere, mesh")


def _grid(lo, hi, n=GRID):
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return pts, float(np.prod((np.asarray(hi) - lo) / (n - 1)))


def coverage(vertices: np.ndarray, inside_geom, margin: float = 0.01, n: int = GRID) -> dict:
    """IoU of a shape (``inside_geom(points) -> bool[N]``) with the hull of ``vertices``, the hull volume it
    misses and the volume it adds (m^3), on a grid over the hull's bounds grown by ``margin``."""
    pts, cell = _grid(vertices.min(0) - margin, vertices.max(0) + margin, n)
    h, g = inside_hull(pts, vertices), inside_geom(pts)
    return {
        "iou": float((h & g).sum() / max((h | g).sum(), 1)),
        "hull_m3": float(h.sum() * cell),
        "missed_m3": float((h & ~g).sum() * cell),
        "added_m3": float((g & ~h).sum() * cell),
    }


def primitive_bounds(kind: str, size, pos, quat) -> tuple[np.ndarray, np.ndarray]:
    """Exact axis-aligned bounds (body frame) of a MuJoCo box, capsule, sphere or mesh (vertices as ``size``)."""
    r = _rot(quat)
    if kind == "mesh":
        body = np.asarray(size) @ r.T + np.asarray(pos)
        return body.min(0), body.max(0)
    if kind == "box":
        ext = np.abs(r) @ np.asarray(size[:3])
    elif kind == "capsule":
        ext = np.abs(r[:, 2]) * size[1] + size[0]
    elif kind == "sphere":
        ext = np.full(3, size[0])
    else:
        raise ValueError(f"unsupported primitive {kind!r}; supported: box, capsule, sphere, mesh")
    return np.asarray(pos) - ext, np.asarray(pos) + ext


def _box_about_x(p):
    cy, cz, angle, hx, hy, hz = p
    return (np.abs(np.array([hx, hy, hz])), (0.0, cy, cz), (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0))


def _box_corners(size, pos, quat):
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
    return (signs * size) @ _rot(quat).T + np.asarray(pos)


def fit_box(vertices: np.ndarray, inscribed: bool = False, n: int = 40, starts: int = 7) -> tuple[dict, float]:
    """The box centred on the link's x = 0 plane and rotated about x that best matches the hull of ``vertices``:
    ``({"size", "pos", "quat"}, iou)``.  ``inscribed=False``: the largest IoU (Nelder-Mead from ``starts`` angles
    in [-0.6, 0.6] rad); such a box trades missed volume against added volume and can stick out of the hull by
    millimetres where a contact matters.  ``inscribed=True``: the largest box inside the hull (SLSQP, corners on
    or inside every facet), which never reaches past the PhysX shape."""
    lo, hi = vertices.min(0), vertices.max(0)
    pad = 0.25 * (hi - lo).max()
    pts, _ = _grid(lo - pad, hi + pad, n)
    eq = ConvexHull(vertices).equations
    h = (_facet_distances(pts, eq) <= 1e-9).all(axis=1)  # inside_hull with the facets computed once

    def iou(p):
        g = inside_primitive(pts, "box", *_box_about_x(p))
        return (h & g).sum() / max((h | g).sum(), 1)

    c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    f0 = 0.4 if inscribed else 0.7  # start inside the hull for SLSQP, near the hull's size for Nelder-Mead
    x0s = [[c[1], c[2], a0, f0 * half[0], f0 * half[1], f0 * half[2]] for a0 in np.linspace(-0.6, 0.6, starts)]
    if inscribed:
        scale = float(half.max())  # volume in units of the hull's size, so SLSQP's tolerances mean something

        def inside(p):  # >= 0 where every corner is on the inner side of every facet
            return -_facet_distances(_box_corners(*_box_about_x(p)), eq).ravel() / scale

        runs = [
            minimize(
                lambda p: -np.prod(np.abs(p[3:])) / scale**3,
                x0,
                method="SLSQP",
                constraints=[{"type": "ineq", "fun": inside}],
                options={"maxiter": 500, "ftol": 1e-12},
            )
            for x0 in x0s
        ]
        best = min((r for r in runs if inside(r.x).min() > -1e-6), key=lambda r: r.fun).x
    else:
        best = min(
            (
                minimize(
                    lambda p: -iou(p), x0, method="Nelder-Mead", options={"maxiter": 3000, "xatol": 1e-5, "fatol": 1e-6}
                )
                for x0 in x0s
            ),
            key=lambda r: r.fun,
        ).x
    size, pos, quat = _box_about_x(best)
    return {"size": size.tolist(), "pos": list(pos), "quat": list(quat)}, float(iou(best))


def model_geoms(model, names):
    """``{geom: (kind, size, pos, quat, body)}`` of the named geoms of a compiled ``mujoco.MjModel``; a mesh's
    ``size`` is its vertices in the geom frame (MuJoCo recentres a mesh and moves the geom's pose to match)."""
    import mujoco

    kinds = {
        int(mujoco.mjtGeom.mjGEOM_BOX): "box",
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
        int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
        int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
    }
    out = {}
    for name in names:
        g = model.geom(name)
        kind, size = kinds.get(int(g.type[0]), str(g.type[0])), g.size.copy()
        if kind == "mesh":
            adr, n = model.mesh_vertadr[g.dataid[0]], model.mesh_vertnum[g.dataid[0]]
            size = model.mesh_vert[adr : adr + n].astype(np.float64)
        out[name] = (kind, size, g.pos.copy(), g.quat.copy(), model.body(int(g.bodyid[0])).name)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("hulls", help="the .npz maniskill_hulls.py wrote")
    p.add_argument(
        "--sides",
        default="right",
        choices=["left", "right", "both"],
        help="which Robotiq side to report (the two sides' shapes are mirror images)",
    )
    a = p.parse_args(argv)
    from envs.robots import xarm6
    from envs.tasks import scene

    model = scene.build_model(xarm6.XARM6, ("cube",))
    names = [model.geom(i).name for i in range(model.ngeom) if model.geom(i).name.endswith("_col")]
    if a.sides != "both":
        names = [n for n in names if not n.startswith("left_" if a.sides == "right" else "right_")]
    with np.load(a.hulls) as f:
        hulls = {k: f[k] for k in f.files}
    for name, (kind, size, pos, quat, body) in model_geoms(model, names).items():
        if body not in hulls:
            print(f"{name}: link {body} has no hull in {a.hulls}")
            continue
        v = hulls[body]
        cov = coverage(v, lambda pts: inside_primitive(pts, kind, size, pos, quat))
        lo, hi = primitive_bounds(kind, size, pos, quat)
        reach = " ".join(
            f"{sign}{ax} {1000 * d:+.1f}"
            for ax, dl, dh in zip("xyz", v.min(0) - lo, hi - v.max(0))
            for sign, d in (("-", dl), ("+", dh))
        )
        box, iou = fit_box(v)
        ibox, iiou = fit_box(v, inscribed=True)
        print(
            f"{name} ({kind} on {body}): IoU {cov['iou']:.3f}, hull {1e6 * cov['hull_m3']:.1f} cm^3, "
            f"missed {1e6 * cov['missed_m3']:.1f}, added {1e6 * cov['added_m3']:.1f}; bounds past the hull's "
            f"(mm): {reach}\n"
            f"  best box about x: IoU {iou:.3f}, half size {np.round(box['size'], 5).tolist()}, "
            f"pos {np.round(box['pos'], 5).tolist()}, quat {np.round(box['quat'], 6).tolist()}\n"
            f"  largest box inside the hull: IoU {iiou:.3f}, half size {np.round(ibox['size'], 5).tolist()}, "
            f"pos {np.round(ibox['pos'], 5).tolist()}, quat {np.round(ibox['quat'], 6).tolist()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
