"""Camera paths: where MuJoCo's free camera looks at each frame.

Robots are taken to face +x in their MJCF (the ROS REP-103 convention, x forward), so the ``front``
camera sits on +x looking back (azimuth 180 deg) and ``side`` on -y (azimuth 90 deg). ``front`` and
``side`` stay where the robot started, so drift and falls show as such; ``track`` follows the robot's root across the floor
(smoothed over :data:`TRACK_SMOOTH_S`) but never its height; ``orbit`` tracks and turns around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.ndimage import uniform_filter1d

from choreo.errors import ChoreoError

CAMERAS = ("front", "side", "orbit", "track")
TRACK_SMOOTH_S = 1.0
"""Width (s) of the moving average that smooths the tracking camera's path."""
ORBIT_PERIOD_S = 12.0
"""Seconds per turn of the ``orbit`` camera."""
FILL = 0.62
"""Fraction of the image height the standing robot takes."""
ELEVATION_DEG = -12.0


@dataclass(frozen=True)
class CameraPath:
    """Free-camera parameters per frame: ``lookat`` (N, 3) m, ``azimuth`` (N,) deg; fixed distance and elevation."""

    lookat: np.ndarray
    azimuth: np.ndarray
    distance: float
    elevation: float = ELEVATION_DEG

    def apply(self, camera: mujoco.MjvCamera, frame: int) -> None:
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = self.lookat[frame]
        camera.azimuth = float(self.azimuth[frame])
        camera.elevation = self.elevation
        camera.distance = self.distance


def camera_distance(height_m: float, fovy_deg: float, aspect: float, fill: float = FILL) -> float:
    """Distance (m) at which a robot ``height_m`` tall fills ``fill`` of the image height (or of a narrow width)."""
    span = height_m / fill
    vertical = span / (2.0 * math.tan(math.radians(fovy_deg) / 2.0))
    # a portrait image (aspect < 1) must also fit the robot's reach, about 0.8 of its height, across
    horizontal = 0.8 * height_m / fill / (2.0 * math.tan(math.radians(fovy_deg) / 2.0) * max(aspect, 1e-3))
    return float(max(vertical, horizontal))


def camera_path(kind: str, times: np.ndarray, root_xy: np.ndarray, height_m: float, fovy_deg: float,
                aspect: float, orbit_period_s: float = ORBIT_PERIOD_S) -> CameraPath:
    """The camera for ``kind`` (one of :data:`CAMERAS`) at frame ``times`` (N,) s.

    ``root_xy`` (N, 2) m is the robot's root position on the floor at each frame.
    """
    if kind not in CAMERAS:
        raise ChoreoError(f"unknown camera {kind!r}; use one of {', '.join(CAMERAS)}")
    times = np.asarray(times, dtype=np.float64)
    root_xy = np.asarray(root_xy, dtype=np.float64)
    n = times.size
    z = np.full((n, 1), 0.5 * height_m)
    if kind in ("front", "side"):
        xy = np.repeat(root_xy[:1], n, axis=0)
    else:
        xy = _smooth(times, root_xy, TRACK_SMOOTH_S)
    azimuth = np.full(n, 90.0 if kind == "side" else 180.0)
    if kind == "orbit":
        azimuth = 180.0 + 360.0 * (times - times[0]) / orbit_period_s
    distance = camera_distance(height_m, fovy_deg, aspect)
    return CameraPath(lookat=np.hstack([xy, z]), azimuth=azimuth, distance=distance)


def _smooth(times: np.ndarray, xy: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average of ``xy`` (N, 2) over ``window_s`` seconds (edges held)."""
    if times.size < 3:
        return xy.copy()
    step = float(np.median(np.diff(times)))
    half = max(1, int(round(window_s / step / 2)))
    return uniform_filter1d(np.asarray(xy, dtype=np.float64), 2 * half + 1, axis=0, mode="nearest")
