"""choreo's own dance file: joint angles over time for one robot.

A ``.npz`` with ``joint_names`` (J,), ``times`` (T,) in s, ``angles`` (T, J) in rad, and a
JSON ``metadata`` string (robot, song, verification result, ...). Dances are sampled at
:data:`FPS` frames per second unless they came from a keyframe export.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from choreo.errors import TrajectoryError
from choreo.fileio import write_bytes_atomic

FPS = 100.0


@dataclass(frozen=True)
class Trajectory:
    """Joint angles ``angles`` (T, J) in rad at ``times`` (T,) in s, strictly increasing."""

    joint_names: tuple[str, ...]
    times: np.ndarray
    angles: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64)
        angles = np.asarray(self.angles, dtype=np.float64)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "joint_names", tuple(str(n) for n in self.joint_names))
        if times.ndim != 1 or times.size < 1:
            raise TrajectoryError("times must be a non-empty 1-D array (seconds)")
        if angles.ndim != 2 or angles.shape != (times.size, len(self.joint_names)):
            raise TrajectoryError(
                f"angles must have shape (frames, joints) = ({times.size}, {len(self.joint_names)}), "
                f"got {angles.shape}"
            )
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(angles))):
            raise TrajectoryError("the dance contains NaN or infinite values; regenerate or clean it")
        if times.size > 1 and np.any(np.diff(times) <= 0):
            raise TrajectoryError("times must be strictly increasing")

    @classmethod
    def from_fps(cls, joint_names: tuple[str, ...] | list[str], angles: np.ndarray, fps: float = FPS,
                 start_s: float = 0.0, metadata: dict[str, Any] | None = None) -> Trajectory:
        """A uniformly sampled trajectory: frame ``i`` at ``start_s + i / fps``."""
        angles = np.asarray(angles, dtype=np.float64)
        times = start_s + np.arange(angles.shape[0]) / fps
        return cls(tuple(joint_names), times, angles, dict(metadata or {}))

    @property
    def frames(self) -> int:
        return int(self.times.size)

    @property
    def duration_s(self) -> float:
        """End time of the dance in s (the last key's time)."""
        return float(self.times[-1])

    @property
    def robot(self) -> str | None:
        return self.metadata.get("robot")

    def with_metadata(self, **items: Any) -> Trajectory:
        return replace(self, metadata={**self.metadata, **items})

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Piecewise-linear angles at ``times`` (N,), held constant outside the keys. Returns (N, J)."""
        times = np.asarray(times, dtype=np.float64)
        if self.frames == 1:
            return np.repeat(self.angles, times.size, axis=0)
        idx = np.clip(np.searchsorted(self.times, times, side="right") - 1, 0, self.frames - 2)
        t0 = self.times[idx]
        t1 = self.times[idx + 1]
        w = np.clip((times - t0) / (t1 - t0), 0.0, 1.0)[:, None]
        return self.angles[idx] * (1.0 - w) + self.angles[idx + 1] * w

    def resample(self, fps: float = FPS) -> Trajectory:
        """Uniform samples at ``fps`` from 0 s to the end of the dance (keys start at 0 s)."""
        n = int(np.floor(self.duration_s * fps + 1e-9)) + 1
        times = np.arange(n) / fps
        return Trajectory(self.joint_names, times, self.sample(times), dict(self.metadata))

    def reorder(self, joint_names: tuple[str, ...] | list[str]) -> Trajectory:
        """Columns in the order of ``joint_names``; every name must be present."""
        missing = [n for n in joint_names if n not in self.joint_names]
        if missing:
            raise TrajectoryError(f"the dance has no column for joints {missing}")
        cols = [self.joint_names.index(n) for n in joint_names]
        return Trajectory(tuple(joint_names), self.times, self.angles[:, cols], dict(self.metadata))

    def save(self, path: Path) -> None:
        """Write a ``.npz`` atomically."""
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            joint_names=np.array(self.joint_names),
            times=self.times,
            angles=self.angles,
            metadata=np.array(json.dumps(self.metadata, default=_json_default)),
        )
        write_bytes_atomic(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path) -> Trajectory:
        """Read a ``.npz`` written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise TrajectoryError(f"{path} does not exist; give the path of a dance file")
        try:
            with np.load(path, allow_pickle=False) as data:
                names = tuple(str(n) for n in data["joint_names"])
                times = data["times"]
                angles = data["angles"]
                meta = json.loads(str(data["metadata"])) if "metadata" in data else {}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
            raise TrajectoryError(
                f"{path} is not a choreo dance (.npz with joint_names, times, angles): {exc}"
            ) from None
        return cls(names, times, angles, meta)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot store {type(obj).__name__} in dance metadata")
