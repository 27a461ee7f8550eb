"""Where a robot's geometry is: world-frame bounding-box corners of its geoms in a posed ``MjData``,
and the support polygon of its feet (metres, world ``xy``)."""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

_SIGNS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
_SOLE_TOLERANCE_M = 0.003


def is_collision_geom(m: mujoco.MjModel, g: int) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def geom_corners(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> np.ndarray:
    """The 8 corners (8, 3) of geom ``g``'s bounding box, world frame (kinematics must be computed)."""
    aabb = m.geom_aabb[g]
    local = aabb[:3] + _SIGNS * aabb[3:]
    return local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]


def body_points(m: mujoco.MjModel, d: mujoco.MjData, bodies: list[int] | set[int],
                collision_only: bool = False) -> np.ndarray:
    """Bounding-box corners (N, 3) of every geom on ``bodies`` (N = 0 if they have none)."""
    bodies = set(bodies)
    pts = [geom_corners(m, d, g) for g in range(m.ngeom)
           if m.geom_bodyid[g] in bodies and (is_collision_geom(m, g) or not collision_only)]
    return np.vstack(pts) if pts else np.zeros((0, 3))


def to_body_frame(d: mujoco.MjData, body: int, point: np.ndarray) -> np.ndarray:
    """A world point expressed in ``body``'s frame."""
    return d.xmat[body].reshape(3, 3).T @ (np.asarray(point) - d.xpos[body])


def sole_points(m: mujoco.MjModel, d: mujoco.MjData, foot_bodies: list[int]) -> np.ndarray:
    """World points (K, 3) of the feet's collision geometry (any geometry if none) within 3 mm of
    their lowest point: the soles, where the feet are flat in ``d``."""
    pts = body_points(m, d, foot_bodies, collision_only=True)
    if pts.size == 0:
        pts = body_points(m, d, foot_bodies)
    return pts[pts[:, 2] <= pts[:, 2].min() + _SOLE_TOLERANCE_M]


def convex_hull(points: np.ndarray) -> np.ndarray:
    """The vertices (K, 2) of the convex hull of ``points`` (N, 2) (the points if they span no area)."""
    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points


def support_polygon(m: mujoco.MjModel, d: mujoco.MjData, foot_bodies: list[int]) -> np.ndarray:
    """Vertices (K, 2) of the convex hull of the feet's geometry within 3 mm of their lowest point."""
    return convex_hull(sole_points(m, d, foot_bodies)[:, :2])


def polygon_margin(point: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance (m) from ``point`` (2,) to the edge of a convex ``polygon`` (K, 2); > 0 inside."""
    if len(polygon) < 3:
        return -float(np.linalg.norm(polygon - point, axis=1).min()) if len(polygon) else -np.inf
    centre = polygon.mean(axis=0)
    margin = np.inf
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        edge = b - a
        normal = np.array([edge[1], -edge[0]]) / max(np.linalg.norm(edge), 1e-12)
        if normal @ (centre - a) < 0:
            normal = -normal
        margin = min(margin, float(normal @ (point - a)))
    return margin


def polygon_centroid(polygon: np.ndarray) -> np.ndarray:
    """Area centroid (2,) of a convex polygon (the mean of its points if degenerate)."""
    if len(polygon) < 3:
        return polygon.mean(axis=0)
    x, y = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    if abs(area) < 1e-12:
        return polygon.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area)
