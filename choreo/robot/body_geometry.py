"""Where a robot's geometry is: world-frame bounding-box corners of its geoms in a posed ``MjData``."""

from __future__ import annotations

import mujoco
import numpy as np

_SIGNS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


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
