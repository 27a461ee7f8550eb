"""The one human skeleton of choreo: named joint positions over time, aligned with the music.

Every human motion source (Tang 2018 JSON, BVH) is converted to a :class:`HumanMotion`:

* joint positions ``(T, K, 3)`` in metres for the fixed joint set :data:`JOINTS`;
* a right-handed world frame with **z up** (x forward, y left at the start, as in ROS);
* :data:`FPS` = 100 frames per second, the rate of the music features: frame ``i`` is at audio
  time ``start_s + i / 100`` s of ``audio_path``.

Segments (:data:`SEGMENTS`) are ``from -> to`` joint pairs; robots name the same segments in the
``[mapping]`` table of their ``robot.toml``. Joints a source does not measure (for example the
top of the head in Tang 2018) are estimated from the others and listed in
:attr:`HumanMotion.estimated`; no segment used by the retargeter depends on an estimated joint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from choreo.errors import MotionError

FPS = 100.0

SIDES = ("left", "right")
_LIMB_JOINTS = ("shoulder", "elbow", "wrist", "hand", "hip", "knee", "ankle", "heel", "toe")

#: The joint set, in column order of :attr:`HumanMotion.positions`.
JOINTS: tuple[str, ...] = ("pelvis", "spine", "neck", "head", "head_top") + tuple(
    f"{side}_{j}" for side in SIDES for j in _LIMB_JOINTS
)
JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}

#: Segment name -> (from joint, to joint). The names are those of ``robot.toml`` ``[mapping]``.
SEGMENTS: dict[str, tuple[str, str]] = {
    "torso": ("pelvis", "neck"),
    "head": ("neck", "head"),
    **{
        f"{side}_{seg}": (f"{side}_{a}", f"{side}_{b}")
        for side in SIDES
        for seg, (a, b) in {
            "upper_arm": ("shoulder", "elbow"),
            "forearm": ("elbow", "wrist"),
            "thigh": ("hip", "knee"),
            "shin": ("knee", "ankle"),
            "foot": ("ankle", "toe"),
        }.items()
    },
}

#: Joints every source must measure (the segment end points); the rest may be estimated.
REQUIRED_JOINTS: tuple[str, ...] = tuple(dict.fromkeys(j for pair in SEGMENTS.values() for j in pair))


@dataclass(frozen=True)
class HumanMotion:
    """A human dance: ``positions`` (T, K, 3) in m, z up, at :data:`FPS`, K = ``len(JOINTS)``.

    ``start_s`` is the audio time (s) of frame 0 in ``audio_path`` (None if the motion has no music).
    ``estimated`` names joints that were not measured but filled in from the others.
    ``metadata`` records where the motion came from and what the loader repaired.
    """

    positions: np.ndarray
    start_s: float = 0.0
    audio_path: Path | None = None
    source: str = ""
    estimated: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=np.float64)
        where = self.source or "human motion"
        if pos.ndim != 3 or pos.shape[1:] != (len(JOINTS), 3):
            raise MotionError(
                f"{where}: positions must have shape (frames, {len(JOINTS)}, 3), got {pos.shape}; "
                "convert the motion with choreo.human loaders"
            )
        if pos.shape[0] < 2:
            raise MotionError(f"{where}: a motion needs at least 2 frames, got {pos.shape[0]}")
        if not np.all(np.isfinite(pos)):
            bad = int(np.count_nonzero(~np.isfinite(pos).all(axis=(1, 2))))
            raise MotionError(f"{where}: {bad} frames contain NaN or infinite positions; clean the motion file")
        unknown = set(self.estimated) - set(JOINTS)
        if unknown:
            raise MotionError(f"{where}: estimated joints {sorted(unknown)} are not human joints")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "start_s", float(self.start_s))
        if self.audio_path is not None:
            object.__setattr__(self, "audio_path", Path(self.audio_path))

    # --- sizes and time --------------------------------------------------------------------
    @property
    def frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration_s(self) -> float:
        """Time (s) from the first to the last frame."""
        return (self.frames - 1) / FPS

    @property
    def times(self) -> np.ndarray:
        """Motion time (T,) in s from frame 0 (add :attr:`start_s` for audio time)."""
        return np.arange(self.frames) / FPS

    # --- geometry ----------------------------------------------------------------------------
    def joint(self, name: str) -> np.ndarray:
        """Positions (T, 3) of joint ``name``."""
        return self.positions[:, JOINT_INDEX[name]]

    def segment_vector(self, name: str) -> np.ndarray:
        """``to - from`` (T, 3) in m for segment ``name`` of :data:`SEGMENTS`."""
        a, b = SEGMENTS[name]
        return self.joint(b) - self.joint(a)

    def segment_directions(self) -> dict[str, np.ndarray]:
        """Unit direction (T, 3) of every segment, in the world frame."""
        return {name: unit(self.segment_vector(name)) for name in SEGMENTS}

    def torso_frame(self) -> np.ndarray:
        """Rotation (T, 3, 3) whose columns are the torso's forward, left and up axes in the world.

        Up is pelvis -> neck; left is the mean of the shoulder and hip lines (right -> left),
        made orthogonal to up; forward = left x up.
        """
        up = self.segment_vector("torso")
        left = (self.joint("left_shoulder") - self.joint("right_shoulder")
                + self.joint("left_hip") - self.joint("right_hip"))
        return frame_from_up_left(up, left)

    def heading_frame(self) -> np.ndarray:
        """Rotation (T, 3, 3): hip line as left, world z as up (the pelvis heading, no tilt)."""
        left = self.joint("left_hip") - self.joint("right_hip")
        up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), left.shape)
        return frame_from_up_left(up, left, keep="up")

    def directions_in(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        """Segment directions (T, 3) expressed in ``frame`` (T, 3, 3) (world -> frame)."""
        return {name: np.einsum("tji,tj->ti", frame, d) for name, d in self.segment_directions().items()}

    def lowest_foot_z(self) -> np.ndarray:
        """Height (T,) in m of the lowest ankle, heel or toe point."""
        idx = [JOINT_INDEX[f"{s}_{j}"] for s in SIDES for j in ("ankle", "heel", "toe")]
        return self.positions[:, idx, 2].min(axis=1)

    def with_metadata(self, **items: Any) -> HumanMotion:
        return HumanMotion(self.positions, self.start_s, self.audio_path, self.source, self.estimated,
                           {**self.metadata, **items})


def unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """``v / |v|`` along the last axis (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def frame_from_up_left(up: np.ndarray, left: np.ndarray, keep: str = "up") -> np.ndarray:
    """Right-handed frames (..., 3, 3), columns (forward, left, up), from two rough axes (..., 3).

    ``keep`` says which axis is kept exactly; the other is made orthogonal to it.
    """
    up = unit(np.asarray(up, dtype=np.float64))
    left = unit(np.asarray(left, dtype=np.float64))
    if keep == "up":
        left = unit(left - np.sum(left * up, axis=-1, keepdims=True) * up)
    else:
        up = unit(up - np.sum(up * left, axis=-1, keepdims=True) * left)
    forward = np.cross(left, up)
    return np.stack([forward, left, up], axis=-1)


def face_forward(positions: np.ndarray, pelvis: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Move positions (N, P, 3) so frame 0's pelvis (N, 3) is above the origin and ``left`` (N, 3) is +y.

    The dancer then faces +x at frame 0 (a rotation about z and a horizontal shift only).
    """
    frame0 = frame_from_up_left(np.array([0.0, 0.0, 1.0]), left[0], keep="up")  # columns fwd, left, up
    offset = np.array([pelvis[0, 0], pelvis[0, 1], 0.0])
    return (positions - offset) @ frame0


def resample_positions(positions: np.ndarray, fps_in: float, fps_out: float = FPS) -> np.ndarray:
    """Resample ``positions`` (N, ...) from ``fps_in`` to ``fps_out`` with a C2 cubic spline.

    The output spans the same time, from frame 0 to the last input frame:
    ``floor((N - 1) * fps_out / fps_in) + 1`` frames.
    """
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[0]
    if n < 2:
        raise MotionError("a motion needs at least 2 frames to resample")
    t_in = np.arange(n) / fps_in
    m = int(np.floor((n - 1) * fps_out / fps_in + 1e-9)) + 1
    t_out = np.arange(m) / fps_out
    if fps_in == fps_out:
        return positions.copy()
    spline = CubicSpline(t_in, positions, axis=0, bc_type="natural")
    return spline(t_out)


def assemble(points: dict[str, np.ndarray], source: str) -> tuple[np.ndarray, tuple[str, ...]]:
    """Stack measured joint positions {name: (T, 3)} into (T, K, 3), estimating missing joints.

    Required joints (:data:`REQUIRED_JOINTS`) must be present. Estimates (documented in
    docs/retargeting.md): pelvis = mid-hips; spine = 30 % of the way pelvis -> neck;
    head_top = head + 0.5 (head - neck); hand = wrist + 0.3 (wrist - elbow);
    heel = ankle pushed back 25 % of ankle -> toe and down to the toe height.
    """
    pts = dict(points)
    if "pelvis" not in pts and "left_hip" in pts and "right_hip" in pts:
        pts["pelvis"] = 0.5 * (pts["left_hip"] + pts["right_hip"])
    missing = [j for j in REQUIRED_JOINTS if j not in pts]
    if missing:
        raise MotionError(f"{source}: no positions for joints {missing}; the motion cannot be retargeted")
    estimated: list[str] = []
    if "pelvis" not in points:
        estimated.append("pelvis")

    def estimate(name: str, value: np.ndarray) -> None:
        if name not in pts:
            pts[name] = value
            estimated.append(name)

    estimate("spine", pts["pelvis"] + 0.3 * (pts["neck"] - pts["pelvis"]))
    estimate("head_top", pts["head"] + 0.5 * (pts["head"] - pts["neck"]))
    for s in SIDES:
        estimate(f"{s}_hand", pts[f"{s}_wrist"] + 0.3 * (pts[f"{s}_wrist"] - pts[f"{s}_elbow"]))
        ankle, toe = pts[f"{s}_ankle"], pts[f"{s}_toe"]
        heel = ankle - 0.25 * (toe - ankle)
        heel = heel.copy()
        heel[..., 2] = np.minimum(heel[..., 2], toe[..., 2])
        estimate(f"{s}_heel", heel)
    positions = np.stack([np.asarray(pts[j], dtype=np.float64) for j in JOINTS], axis=1)
    return positions, tuple(estimated)
