"""The evaluation metrics of ``choreo evaluate`` (paper Sec. IV-D-1 plus two from the dance literature).

All functions are pure, on arrays: ``angles`` (T, J) in rad at ``fps`` frames/s.

- :func:`mse`: mean over frames and joints of (p^R - p^H)^2, rad^2 (the paper's similarity).
- :func:`completion_ratio`: t_f / T from a simulation (1.0 if the robot never fell).
- :func:`beat_alignment_score`: Bailando's Beat Align Score (see anchors.md 2.2), pinned here:
  kinematic beats are the local minima of the mean absolute joint speed (rad/s, averaged over
  joints) after a Gaussian filter of sigma :data:`BEAT_SMOOTH_SIGMA_S`; the score is the mean over
  the *music* beats inside the dance of ``exp(-d^2 / (2 sigma^2))``, ``d`` the distance (s) to the
  nearest kinematic beat and ``sigma`` = :data:`BEAT_SIGMA_S`. Bailando's frame counts (smoothing 5
  frames, sigma 3 frames at 60 fps) are converted to seconds so the score does not depend on fps.
- :func:`motion_ratio`: mean absolute joint speed of the robot dance over that of the human dance
  (1.0: as much motion as the human; below 1: damped); :func:`motion_parts` splits it into the
  legs and the rest.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from choreo.motion.trajectory import FPS

BEAT_SIGMA_S = 3 / 60
BEAT_SMOOTH_SIGMA_S = 5 / 60
MOTION_RATIO_TARGET = 0.6
"""The least motion ratio a robot's dances should keep of the dancer's (docs/add-robot.md's targets)."""


def _check_pair(robot_angles: np.ndarray, human_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(robot_angles, dtype=np.float64)
    b = np.asarray(human_angles, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"dances must have the same (frames, joints) shape, got {a.shape} and {b.shape}")
    return a, b


def mse(robot_angles: np.ndarray, human_angles: np.ndarray) -> float:
    """Mean squared joint-angle difference (rad^2) between two dances (T, J)."""
    a, b = _check_pair(robot_angles, human_angles)
    return float(np.mean((a - b) ** 2))


def completion_ratio(fall_time_s: float | None, duration_s: float) -> float:
    """t_f / T in [0, 1]; 1.0 when the robot never fell."""
    if fall_time_s is None or duration_s <= 0:
        return 1.0
    return float(np.clip(fall_time_s / duration_s, 0.0, 1.0))


def mean_joint_speed(angles: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Mean absolute joint speed (T-1,) in rad/s between consecutive frames."""
    a = np.asarray(angles, dtype=np.float64)
    if a.shape[0] < 2:
        return np.zeros(0)
    return np.abs(np.diff(a, axis=0)).mean(axis=1) * fps


def kinematic_beats(angles: np.ndarray, fps: float = FPS, smooth_sigma_s: float = BEAT_SMOOTH_SIGMA_S) -> np.ndarray:
    """Times (s) of the dance's kinematic beats: local minima of the smoothed mean joint speed."""
    speed = mean_joint_speed(angles, fps)
    if speed.size < 3:
        return np.zeros(0)
    smooth = gaussian_filter1d(speed, sigma=max(1e-6, smooth_sigma_s * fps), mode="nearest")
    minima, _ = find_peaks(-smooth)  # like Bailando's argrelextrema(np.less), plus flat minima (their middle)
    return (minima + 0.5) / fps  # speed sample i lies between frames i and i+1


def beat_alignment_score(angles: np.ndarray, music_beats_s: np.ndarray, fps: float = FPS,
                         sigma_s: float = BEAT_SIGMA_S) -> float:
    """Beat Align Score in [0, 1] of a dance (T, J) against music beat times (s, dance time base).

    NaN when no music beat falls inside the dance; 0 when the dance has no kinematic beat.
    """
    angles = np.asarray(angles, dtype=np.float64)
    duration = (angles.shape[0] - 1) / fps
    beats = np.asarray(music_beats_s, dtype=np.float64)
    beats = beats[(beats >= 0) & (beats <= duration)]
    if beats.size == 0:
        return float("nan")
    motion = kinematic_beats(angles, fps)
    if motion.size == 0:
        return 0.0
    nearest = np.min(np.abs(beats[:, None] - motion[None, :]), axis=1)
    return float(np.mean(np.exp(-(nearest**2) / (2 * sigma_s**2))))


def motion_ratio(robot_angles: np.ndarray, human_angles: np.ndarray, fps: float = FPS) -> float:
    """Mean absolute joint speed of the robot dance divided by the human dance's (NaN if the human is still)."""
    a, b = _check_pair(robot_angles, human_angles)
    human = mean_joint_speed(b, fps).mean() if b.shape[0] > 1 else 0.0
    if human <= 0:
        return float("nan")
    return float(mean_joint_speed(a, fps).mean() / human)


def motion_parts(robot_dances: list[np.ndarray], human_dances: list[np.ndarray], legs: np.ndarray,
                 fps: float = FPS) -> dict[str, float]:
    """The mean over dances of :func:`motion_ratio` (each pair (T_i, J), cut to the shorter) over all
    joints (``"all"``), the ``legs`` (J,) bool (``"legs"``) and the other joints (``"rest"``); NaN
    for a part with no joints or a still human."""
    legs = np.asarray(legs, dtype=bool)
    parts: dict[str, list[float]] = {"all": [], "legs": [], "rest": []}
    for robot, human in zip(robot_dances, human_dances):
        n = min(len(robot), len(human))
        for name, mask in (("all", np.ones_like(legs)), ("legs", legs), ("rest", ~legs)):
            parts[name].append(motion_ratio(robot[:n, mask], human[:n, mask], fps) if mask.any() else float("nan"))
    return {k: float(np.mean(v)) if v else float("nan") for k, v in parts.items()}
