"""Training pairs (music features, retargeted human dance) for one robot.

A :class:`TrainingDance` is one song's features m_i (T, 18) and the human dance p^H_i (T, J) in
the robot's joint space, both at 100 frames/s from the dance's first frame, checked and ready for
the trainer. It is made from a :class:`choreo.training.prepared.PreparedDance` (the file record of
``choreo prepare``, :func:`training_dances`), read from a *prepared* folder or from a raw dataset
(Tang 2018 sequence folders), which is prepared into the cache
(``choreo.paths.cache_dir()/prepared/ROBOT/KEY``) on first use.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from choreo.errors import ChoreoError
from choreo.motion.trajectory import FPS
from choreo.paths import cache_dir

BEAT_MASK_COLUMN = 16


@dataclass(frozen=True)
class TrainingDance:
    """One training pair: ``features`` (T, 18) float32, ``angles`` (T, J) float64 rad in the robot's
    joint order, 100 fps (checked when made with :meth:`validated`); frame 0 is ``start_s`` s into
    the song ``audio_path`` (None: not known)."""

    name: str
    features: np.ndarray
    angles: np.ndarray
    audio_path: str | None = None
    start_s: float = 0.0

    @property
    def frames(self) -> int:
        return int(self.angles.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.frames - 1) / FPS

    @classmethod
    def validated(cls, name: str, features: np.ndarray, angles: np.ndarray, dof: int,
                  audio_path: str | None = None, start_s: float = 0.0) -> TrainingDance:
        """A dance from ``features`` (T, 18) and ``angles`` (T', J) rad checked for the robot's ``dof``
        joints, finite values and 2 s at least; both trimmed to the shorter length."""
        features = np.asarray(features, dtype=np.float32)
        angles = np.asarray(angles, dtype=np.float64)
        if features.ndim != 2 or features.shape[1] != 18:
            raise ChoreoError(f"dance {name}: music features must be (frames, 18), got {features.shape}; "
                              "re-run 'choreo prepare'")
        if angles.ndim != 2 or angles.shape[1] != dof:
            raise ChoreoError(f"dance {name}: angles have {angles.shape[-1] if angles.ndim == 2 else '?'} joints, "
                              f"the robot {dof}; prepare the data for this robot (choreo prepare --robot)")
        n = min(features.shape[0], angles.shape[0])
        if n < 2 * int(FPS):
            raise ChoreoError(f"dance {name} is shorter than 2 s; give longer dances")
        if not (np.all(np.isfinite(features[:n])) and np.all(np.isfinite(angles[:n]))):
            raise ChoreoError(f"dance {name} contains NaN or infinite values; re-run 'choreo prepare'")
        return cls(name, features[:n], angles[:n], audio_path, float(start_s))

    def beat_times(self) -> np.ndarray:
        """Music beat times (s, dance time base) from the features' beat mask column."""
        return np.flatnonzero(self.features[:, _beat_column()] > 0.5) / FPS

    def crop(self, start_s: float, duration_s: float) -> TrainingDance:
        """The part [start_s, start_s + duration_s) of the dance (for short tests and benches)."""
        a = int(round(start_s * FPS))
        b = a + int(round(duration_s * FPS))
        return TrainingDance(f"{self.name}[{start_s:g}s+{duration_s:g}s]", self.features[a:b], self.angles[a:b],
                             self.audio_path, self.start_s + a / FPS)


def _beat_column() -> int:
    try:
        from choreo.music.features import FEATURE_NAMES

        return FEATURE_NAMES.index("beat_mask")
    except (ImportError, ValueError):
        return BEAT_MASK_COLUMN


def training_dances(prepared: list[Any], robot: Any) -> list[TrainingDance]:
    """The :class:`TrainingDance` of each :class:`choreo.training.prepared.PreparedDance`, its columns
    in the robot's order (a prepared dance of another robot, or one missing a joint, is refused)."""
    dances = []
    for p in prepared:
        made_for = getattr(p, "robot", robot.name)
        if made_for != robot.name:
            raise ChoreoError(f"dance {p.name} was prepared for robot '{made_for}', not '{robot.name}'; "
                              f"run 'choreo prepare --robot {robot.name}' or pass --robot {made_for}")
        angles = np.asarray(p.angles)
        names = tuple(getattr(p, "joint_names", robot.joint_names))
        if names != tuple(robot.joint_names):
            missing = [n for n in robot.joint_names if n not in names]
            if missing:
                raise ChoreoError(f"dance {p.name} has no column for joints {missing} of robot {robot.name}; "
                                  "prepare the data again for this robot")
            angles = angles[:, [names.index(n) for n in robot.joint_names]]
        dances.append(TrainingDance.validated(str(p.name), p.features, angles, robot.dof,
                                              getattr(p, "audio_path", None), float(getattr(p, "start_s", 0.0))))
    if not dances:
        raise ChoreoError("the dataset holds no dances; give a folder of dance sequences or a prepared dataset")
    return dances


def _prepared_module():
    from choreo.training import prepared  # deferred: it pulls in retargeting and the music features

    return prepared


def is_prepared(path: Path) -> bool:
    """True if ``path`` is a folder written by ``choreo prepare``."""
    return bool(_prepared_module().is_prepared(Path(path)))


def prepared_cache_dir(path: Path, robot: Any) -> Path:
    """Where a raw dataset ``path`` is prepared for ``robot`` in the cache (keyed by path, file times,
    the robot's ``robot.toml`` and the retargeter's version)."""
    from choreo.retarget.retargeter import RETARGET_VERSION

    path = Path(path).resolve()
    h = hashlib.sha256(f"{path}|retarget {RETARGET_VERSION}".encode())
    for f in sorted(path.rglob("*")):
        if f.is_file():
            st = f.stat()
            h.update(f"{f.relative_to(path)}:{st.st_size}:{st.st_mtime_ns}".encode())
    robot_toml = Path(robot.config.root) / "robot.toml"
    if robot_toml.is_file():
        h.update(robot_toml.read_bytes())
    return cache_dir() / "prepared" / robot.name / h.hexdigest()[:16]


def load_dances(path: Path, robot: Any) -> list[TrainingDance]:
    """The training pairs in ``path``: a prepared folder, a raw dataset folder or one sequence folder."""
    path = Path(path)
    if not path.exists():
        raise ChoreoError(f"{path} does not exist; give a dataset folder (e.g. Tang 2018) or a 'choreo prepare' output")
    if not path.is_dir():
        raise ChoreoError(f"{path} is not a folder; give a dataset folder or a prepared dataset folder")
    module = _prepared_module()
    if not is_prepared(path):
        out = prepared_cache_dir(path, robot)
        if not is_prepared(out):
            out.parent.mkdir(parents=True, exist_ok=True)
            module.prepare(path, robot, out, force=True)
        path = out
    return training_dances(list(module.load_prepared(path)), robot)


def load_many(paths: list[Path], robot: Any) -> list[TrainingDance]:
    dances: list[TrainingDance] = []
    for p in paths:
        dances.extend(load_dances(p, robot))
    return dances
