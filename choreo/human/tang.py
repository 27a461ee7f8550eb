"""Loader of the Tang et al. 2018 "Dance with Melody" sequences (``DANCE_<G>_<n>`` folders).

A folder holds ``skeletons.json`` (25 fps, 23 points, cm, y up, positions relative to ``center``),
``config.json`` (``start_position``: the audio offset in 25-fps frames) and ``audio.mp3``.
Motion frame ``i`` is at audio time ``(start_position + i) / 25`` s. The format, the joint meanings
and the quirks handled here are described in ``shared/reference/dance/SOURCES.md`` and
``docs/retargeting.md``.

Quirks repaired, in order:

1. **Frozen frames** (mocap dropouts: a whole frame repeats the previous one exactly) are
   treated as missing and re-interpolated (PCHIP) from the frames around them.
2. **Spikes**: a point further than :data:`SPIKE_THRESHOLD_M` from the median of its 5-frame
   neighbourhood is treated as missing for that point and re-interpolated.
3. **Handedness and sides**: the axes are converted as a right-handed y-up frame
   (x, y, z) -> (x, -z, y); then the side whose hip lies on the dancer's left (up x forward,
   forward = heel -> toe) is taken as the left side, per sequence, by majority over frames.
4. **Floor height** drifts (up to ~40 cm over a sequence): the floor is estimated per frame as a
   running low percentile of the lowest foot point and subtracted.

Finally the dancer is moved so that frame 0 has the pelvis above the origin, facing +x, and the
positions are resampled from 25 to 100 fps with a cubic spline.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import median_filter, percentile_filter, uniform_filter1d

from choreo.errors import MotionError
from choreo.human.skeleton import FPS, HumanMotion, assemble, face_forward, resample_positions, unit
from choreo.inputs import parse_json

TANG_FPS = 25.0
TANG_POINTS = 23
SPIKE_THRESHOLD_M = 0.20  # largest genuine 5-frame-median residual in the shared set: 0.166 m
FLOOR_WINDOW_S = 4.0
FLOOR_PERCENTILE = 10.0

#: Point indices of the two body sides. Side A is {3-11, 22}, side B {12-20, 21} (SOURCES.md);
#: 0/1 are the two head points. Which side is left is decided per sequence (:func:`side_of_a`).
SIDE_A = {"shoulder": 3, "elbow": 4, "forearm": 5, "wrist": 6, "hip": 7, "knee": 8, "ankle": 9,
          "heel": 10, "toe": 11}
SIDE_B = {"shoulder": 12, "elbow": 13, "forearm": 14, "wrist": 15, "hip": 16, "knee": 17, "ankle": 18,
          "heel": 19, "toe": 20}
HEAD_POINTS = (0, 1)
WAIST_POINT = 2


@dataclass(frozen=True)
class TangRepairs:
    """What :func:`load_tang` changed: frame indices at 25 fps, heights in m."""

    frozen_frames: tuple[int, ...]
    spike_points: int
    floor_min_m: float
    floor_max_m: float
    side_a: str
    side_a_evidence: float
    knee_flexion_agreement: float

    def to_dict(self) -> dict:
        return {
            "frozen_frames": len(self.frozen_frames),
            "frozen_runs": _runs(self.frozen_frames),
            "spike_points": self.spike_points,
            "floor_min_m": round(self.floor_min_m, 4),
            "floor_max_m": round(self.floor_max_m, 4),
            "side_a": self.side_a,
            "side_a_evidence": round(self.side_a_evidence, 4),
            "knee_flexion_agreement": round(self.knee_flexion_agreement, 4),
        }


def is_tang_folder(path: Path) -> bool:
    """True if ``path`` is a folder with a ``skeletons.json``."""
    return Path(path).is_dir() and (Path(path) / "skeletons.json").is_file()


def read_tang_raw(folder: Path) -> tuple[np.ndarray, int, Path | None]:
    """Absolute points (N, 23, 3) in cm (file axes), ``start_position`` and the audio path (or None)."""
    folder = Path(folder)
    skel_path, config_path = folder / "skeletons.json", folder / "config.json"
    if not folder.is_dir():
        raise MotionError(f"{folder} is not a folder; give a DANCE_* folder with skeletons.json and config.json")
    for p in (skel_path, config_path):
        if not p.is_file():
            raise MotionError(f"{p} is missing; a Tang 2018 sequence folder needs skeletons.json and config.json")
    try:
        data = parse_json(skel_path.read_text(encoding="utf-8"), str(skel_path), MotionError)
        config = parse_json(config_path.read_text(encoding="utf-8"), str(config_path), MotionError)
    except (OSError, UnicodeDecodeError, MotionError) as exc:
        raise MotionError(f"{folder}: cannot read the sequence JSON ({exc}); the files are damaged") from None
    try:
        skeletons = np.asarray(data["skeletons"], dtype=np.float64)
        center = np.asarray(data["center"], dtype=np.float64)
        start = config["start_position"]
    except (KeyError, TypeError, ValueError) as exc:
        raise MotionError(
            f"{folder}: skeletons.json needs 'skeletons' (N, 23, 3) and 'center' (N, 3), config.json "
            f"'start_position' ({type(exc).__name__}: {exc})"
        ) from None
    if skeletons.ndim != 3 or skeletons.shape[1:] != (TANG_POINTS, 3):
        raise MotionError(f"{skel_path}: 'skeletons' has shape {skeletons.shape}, expected (frames, 23, 3)")
    if center.shape != (skeletons.shape[0], 3):
        raise MotionError(f"{skel_path}: 'center' has shape {center.shape}, expected ({skeletons.shape[0]}, 3)")
    if skeletons.shape[0] < 2:
        raise MotionError(f"{skel_path}: only {skeletons.shape[0]} frames; a dance needs at least 2")
    if not (np.all(np.isfinite(skeletons)) and np.all(np.isfinite(center))):
        raise MotionError(f"{skel_path}: contains NaN or infinite positions; the file is damaged")
    if not isinstance(start, (int, float)) or isinstance(start, bool) or start < 0:
        raise MotionError(f"{config_path}: start_position must be a non-negative frame number, got {start!r}")
    return skeletons + center[:, None, :], int(start), find_audio(folder)


AUDIO_NAMES = ("audio.mp3", "audio.wav", "audio.flac", "audio.ogg")


def find_audio(folder: Path) -> Path | None:
    """The song of a sequence folder (``audio.mp3``, else .wav/.flac/.ogg), or None."""
    return next((Path(folder) / n for n in AUDIO_NAMES if (Path(folder) / n).is_file()), None)


HANDEDNESS = "right"  # how the file's axes are read; docs/retargeting.md gives the evidence


def file_to_world(points_cm: np.ndarray, handedness: str = HANDEDNESS) -> np.ndarray:
    """Tang axes (x, y up, z) in cm -> choreo world (x, y, z up) in m.

    ``handedness="right"`` reads the file as a right-handed frame (a rotation: (x, -z, y));
    ``"left"`` as a left-handed one such as Unity's (a reflection: (x, z, y)), which mirrors the dance.
    """
    p = np.asarray(points_cm, dtype=np.float64) / 100.0
    if handedness == "right":
        return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
    if handedness == "left":
        return np.stack([p[..., 0], p[..., 2], p[..., 1]], axis=-1)
    raise MotionError(f"handedness must be 'right' or 'left', not {handedness!r}")


def frozen_frames(points: np.ndarray) -> np.ndarray:
    """Indices of frames that repeat the previous frame exactly (N frames -> sorted int array)."""
    same = np.all(points[1:] == points[:-1], axis=(1, 2))
    return np.nonzero(same)[0] + 1


def spike_mask(points: np.ndarray, threshold_m: float = SPIKE_THRESHOLD_M) -> np.ndarray:
    """(N, P) True where a point is further than ``threshold_m`` from its 5-frame median."""
    med = median_filter(points, size=(5, 1, 1), mode="nearest")
    return np.linalg.norm(points - med, axis=-1) > threshold_m


def fill_missing(points: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """Re-interpolate points (N, P, 3) where ``missing`` (N, P) is True, per point, with PCHIP.

    Runs at the start or end of the motion are held at the nearest valid frame.
    """
    out = points.copy()
    t = np.arange(points.shape[0], dtype=np.float64)
    for j in np.nonzero(missing.any(axis=0))[0]:
        good = ~missing[:, j]
        if good.sum() < 2:
            raise MotionError("a motion point is missing in almost every frame; the sequence cannot be repaired")
        bad = ~good
        tg = t[good]
        tb = np.clip(t[bad], tg[0], tg[-1])
        out[bad, j] = PchipInterpolator(tg, points[good, j], axis=0)(tb)
    return out


def forward_from_feet(points: np.ndarray) -> np.ndarray:
    """Horizontal forward direction (N, 3) from heel -> toe of both feet (world z up)."""
    fwd = (points[:, SIDE_A["toe"]] - points[:, SIDE_A["heel"]]
           + points[:, SIDE_B["toe"]] - points[:, SIDE_B["heel"]])
    fwd = fwd.copy()
    fwd[:, 2] = 0.0
    return unit(fwd)


def side_of_a(points: np.ndarray) -> tuple[str, float, float]:
    """Which side side A is ("left" or "right"), the fraction of frames that agree, and knee agreement.

    The dancer's left is ``up x forward`` with forward = heel -> toe; side A is left if its hip
    is on that side in most frames. The second figure checks the forward direction independently:
    the fraction of frames in which the knees bend forward (knee in front of the hip-ankle line).
    """
    forward = forward_from_feet(points)
    left = np.cross(np.array([0.0, 0.0, 1.0]), forward)
    a_minus_b = points[:, SIDE_A["hip"]] - points[:, SIDE_B["hip"]]
    a_left = np.sum(a_minus_b * left, axis=1) > 0
    frac_left = float(a_left.mean())
    knees = []
    for side in (SIDE_A, SIDE_B):
        mid = 0.5 * (points[:, side["hip"]] + points[:, side["ankle"]])
        knees.append(np.sum((points[:, side["knee"]] - mid) * forward, axis=1) > 0)
    knee_agreement = float(np.mean(knees))
    if frac_left >= 0.5:
        return "left", frac_left, knee_agreement
    return "right", 1.0 - frac_left, knee_agreement


def floor_height(points: np.ndarray, fps: float = TANG_FPS) -> np.ndarray:
    """Floor height (N,) in m: running low percentile of the lowest foot point, smoothed."""
    feet = [SIDE_A[k] for k in ("ankle", "heel", "toe")] + [SIDE_B[k] for k in ("ankle", "heel", "toe")]
    lowest = points[:, feet, 2].min(axis=1)
    window = max(3, int(round(FLOOR_WINDOW_S * fps)) | 1)
    low = percentile_filter(lowest, FLOOR_PERCENTILE, size=window, mode="nearest")
    return uniform_filter1d(low, size=window, mode="nearest")


def load_tang(folder: Path, handedness: str = HANDEDNESS) -> HumanMotion:
    """Read one ``DANCE_*`` folder into a :class:`HumanMotion` at 100 fps (quirks repaired).

    ``start_s = start_position / 25``; ``audio_path`` is the folder's ``audio.mp3`` (None if absent).
    Raises :class:`MotionError` for a missing or malformed folder.
    """
    folder = Path(folder)
    raw_cm, start, audio = read_tang_raw(folder)
    frozen = frozen_frames(raw_cm)
    points = file_to_world(raw_cm, handedness)
    missing = np.zeros(points.shape[:2], dtype=bool)
    missing[frozen] = True
    points = fill_missing(points, missing)
    spikes = spike_mask(points) & ~missing
    if spikes.any():
        points = fill_missing(points, spikes)
    side_a, evidence, knees = side_of_a(points)
    floor = floor_height(points)
    points = points.copy()
    points[..., 2] -= floor[:, None]

    left_side, right_side = (SIDE_A, SIDE_B) if side_a == "left" else (SIDE_B, SIDE_A)
    named: dict[str, np.ndarray] = {
        "head": 0.5 * (points[:, HEAD_POINTS[0]] + points[:, HEAD_POINTS[1]]),
        "spine": points[:, WAIST_POINT],
        "neck": 0.5 * (points[:, SIDE_A["shoulder"]] + points[:, SIDE_B["shoulder"]]),
    }
    for side_name, idx in (("left", left_side), ("right", right_side)):
        for joint in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "heel", "toe"):
            named[f"{side_name}_{joint}"] = points[:, idx[joint]]
    named["pelvis"] = 0.5 * (named["left_hip"] + named["right_hip"])
    stacked, estimated = assemble(named, str(folder))
    stacked = face_forward(stacked, named["pelvis"],
                                  named["left_hip"] - named["right_hip"]
                                  + named["left_shoulder"] - named["right_shoulder"])
    positions = resample_positions(stacked, TANG_FPS, FPS)
    repairs = TangRepairs(
        frozen_frames=tuple(int(i) for i in frozen),
        spike_points=int(spikes.sum()),
        floor_min_m=float(floor.min()),
        floor_max_m=float(floor.max()),
        side_a=side_a,
        side_a_evidence=evidence,
        knee_flexion_agreement=knees,
    )
    return HumanMotion(
        positions=positions,
        start_s=start / TANG_FPS,
        audio_path=audio,
        source=str(folder),
        estimated=estimated,
        metadata={"format": "tang2018", "name": folder.name, "source_fps": TANG_FPS, "handedness": handedness,
                  "source_frames": int(raw_cm.shape[0]), "start_position": start, "repairs": repairs.to_dict()},
    )


def _runs(indices: tuple[int, ...]) -> list[list[int]]:
    runs: list[list[int]] = []
    for i in indices:
        if runs and runs[-1][1] == i - 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return runs
