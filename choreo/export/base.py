"""What every exporter shares: the export plan, the result, file metadata and coupled joints.

An :class:`ExportPlan` is everything a writer needs, computed before any file is touched: the
safe dense dance, the exact keys that will be written (after fitting and quantisation) and the
motion the robot will play from them (``played``: what the simulator should verify).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import choreo
from choreo.errors import SafetyError, TrajectoryError
from choreo.export.keyframes import Keyframes, check_keyframes, fit_error, keyframes_to_trajectory
from choreo.motion.safety import coupled_source, require_safe
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot

#: Standard metadata keys written into every file (where the format has room for them).
_MAX_ARRAY_ITEMS = 64
STANDARD_KEYS = ("completion_ratio", "verified", "repaired", "seed", "choreo_version", "robot",
                 "song_sha256", "song_file")
#: Metadata keys that may name a dance's song, newest first (older files held the song's absolute
#: path in ``song_path``; retargeted dances name theirs in ``audio_path``).
SONG_KEYS = ("song_file", "song_path", "audio_path", "song")


@dataclass(frozen=True)
class ExportPlan:
    """The keys a format will hold and what the robot plays from them.

    ``dense``: the safe input dance. ``keyframes``: the exact keys written (rad, s). ``played``:
    :func:`~choreo.export.keyframes.keyframes_to_trajectory` of them. ``fit_error_rad``: largest
    |played - dense|. ``details``: format specifics (OP2 pages, tolerance actually used, ...).
    """

    format: str
    robot: str
    dense: Trajectory
    keyframes: Keyframes
    played: Trajectory
    fit_error_rad: float
    tolerance_rad: float
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def key_count(self) -> int:
        return self.keyframes.key_count


@dataclass(frozen=True)
class ExportResult:
    """A written dance file: where, in which format, and the plan it was written from."""

    path: Path
    format: str
    plan: ExportPlan
    extra_paths: tuple[Path, ...] = ()
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def played(self) -> Trajectory:
        return self.plan.played

    @property
    def key_count(self) -> int:
        return self.plan.key_count

    @property
    def fit_error_rad(self) -> float:
        return self.plan.fit_error_rad

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "format": self.format, "keys": self.key_count,
                "fit_error_deg": round(float(np.degrees(self.fit_error_rad)), 4),
                "duration_s": round(self.played.duration_s, 3),
                "extra_paths": [str(p) for p in self.extra_paths], **self.details}


def finish_plan(robot: Robot, fmt: str, dense: Trajectory, keys: Keyframes, tolerance_rad: float,
                min_spacing_s: float | None, details: dict[str, Any] | None = None,
                extra_checks: list[Keyframes] = (), move_speed_limit: np.ndarray | None = None) -> ExportPlan:
    """Check ``keys`` (and ``extra_checks``) and wrap them in an :class:`ExportPlan`; raise if unsafe."""
    for k in (keys, *extra_checks):
        problems = check_keyframes(robot, k, min_spacing_s=min_spacing_s, move_speed_limit=move_speed_limit)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise SafetyError(f"the {fmt} keyframes for {robot.name} would not be safe: {problems[0]}{more}; "
                              "nothing was written")
    played = keyframes_to_trajectory(keys, metadata={"format": fmt})
    return ExportPlan(fmt, robot.name, dense, keys, played, fit_error(keys, dense), tolerance_rad,
                      dict(details or {}))


def safe_input(robot: Robot, trajectory: Trajectory) -> Trajectory:
    """``trajectory`` in robot joint order after :func:`choreo.motion.safety.require_safe` (raises if unsafe)."""
    robot.check_joint_names(trajectory.joint_names)
    require_safe(robot, trajectory)
    return trajectory.reorder(robot.joint_names)


# --- metadata -----------------------------------------------------------------------------------
def file_metadata(robot: Robot, plan: ExportPlan, metadata: dict[str, Any] | None) -> dict[str, Any]:
    """The metadata stored in the file: the dance's own, then ``metadata``, then choreo's fields.

    No absolute path of this machine goes into a file: a ``song_path`` given in ``metadata`` is
    stored as ``song_file`` (its file name) and ``song_sha256`` (hashed here if not given), and
    any other absolute path is cut to its file name (:func:`portable`).
    """
    given = {**plan.dense.metadata, **(metadata or {})}
    song = given.pop("song_path", None)
    meta: dict[str, Any] = {}
    for key, value in given.items():
        if isinstance(value, np.ndarray) and value.size > _MAX_ARRAY_ITEMS:
            continue  # per-frame data (features, labels) does not belong in a robot file
        meta[str(key)] = portable(to_jsonable(value))
    if song:
        song = _expand(str(song))
        if not meta.get("song_sha256") and song.is_file():
            meta["song_sha256"] = sha256_file(song)
        meta.setdefault("song_file", song.name)
    meta["choreo_version"] = choreo.__version__
    meta["robot"] = robot.name
    meta["format"] = plan.format
    meta["tolerance_deg"] = round(float(np.degrees(plan.tolerance_rad)), 6)
    meta["fit_error_deg"] = round(float(np.degrees(plan.fit_error_rad)), 6)
    meta["keys"] = plan.key_count
    for key in STANDARD_KEYS:
        meta.setdefault(key, None)
    return meta


def portable(value: Any) -> Any:
    """JSON ``value`` with every string that is an absolute path (``/...``, ``~/...``, ``C:\\...``,
    ``file://...``) cut to its last component, in nested lists and dicts too."""
    if isinstance(value, dict):
        return {k: portable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [portable(v) for v in value]
    if isinstance(value, str) and _ABSOLUTE.match(value):
        return _last_component(value)
    return value


_ABSOLUTE = re.compile(r"^(?:file://|~|/|\\\\|[A-Za-z]:[\\/])")


def _last_component(path: str) -> str:
    """``"/a/b/song.mp3"`` or ``"C:\\a\\song.mp3"`` -> ``"song.mp3"``."""
    return re.split(r"[\\/]+", path.strip().rstrip("/\\"))[-1]


def _expand(path: str) -> Path:
    return Path(os.path.expanduser(path))  # unlike Path.expanduser, never raises for an unknown ~user


def song_name(metadata: dict[str, Any]) -> str | None:
    """The file name of the song a dance's ``metadata`` names (any of :data:`SONG_KEYS`), or None."""
    for key in SONG_KEYS:
        value = metadata.get(key)
        if isinstance(value, str) and value.strip():
            return _last_component(value) or None
    return None


def find_song(metadata: dict[str, Any], dance_path: Path | str | None = None) -> tuple[Path | None, str | None]:
    """The song of a dance: ``(path, None)``, or ``(None, why not)`` when it names one not found here.

    Looked for, in order: the path an older file recorded (``song_path``, absolute), then the song's
    file name beside ``dance_path`` (default: the ``source_path`` the readers record). A file whose
    SHA-256 differs from the recorded ``song_sha256`` is not the song. ``(None, None)``: no song named.
    """
    name = song_name(metadata)
    if name is None:
        return None, None
    dance_path = dance_path or metadata.get("source_path")
    candidates = []
    for key in SONG_KEYS[1:]:
        value = metadata.get(key)
        if isinstance(value, str) and _expand(value).is_absolute():
            candidates.append(_expand(value))
    if dance_path:
        candidates.append(Path(dance_path).parent / name)
    expected = metadata.get("song_sha256")
    for path in candidates:
        if path.is_file():
            if expected and sha256_file(path) != expected:
                return None, f"{path} is not the dance's song {name} (other content: its SHA-256 differs)"
            return path, None
    where = f" beside {dance_path}" if dance_path else ""
    return None, f"the dance's song {name} was not found{where}"


_PEEK_BYTES = 1 << 20
_JSON_ROBOT = re.compile(r'"robot"\s*:\s*"([^"\\]{1,200})"')
_COMMENT_JSON = re.compile(r"^# choreo (\{.*\})$|<!-- choreo (\{.*?\}) -->", re.MULTILINE)


def named_robot(path: Path) -> str | None:
    """The robot a dance file's choreo metadata names (for OP2 its ``.bin.json`` sidecar), or None.

    A cheap look at the first MiB, for messages only: it never raises and never loads a robot.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    target = Path(str(path) + ".json") if suffix == ".bin" else path
    if not target.is_file():  # a FIFO would block the open (and a folder cannot be read)
        return None
    try:
        with open(target, "rb") as fh:
            head = fh.read(_PEEK_BYTES).decode("utf-8", errors="replace")
        if suffix == ".bin":  # the sidecar: {"choreo": {... "robot": ...}, ...}
            name = json.loads(head).get("choreo", {}).get("robot")
        elif suffix in (".json", ".mcap"):  # a NAOqi file names its robot first; a bag in its metadata message
            match = _JSON_ROBOT.search(head)
            name = match.group(1) if match else None
        else:
            match = _COMMENT_JSON.search(head)
            name = json.loads(match.group(1) or match.group(2)).get("robot") if match else None
    except (OSError, ValueError, AttributeError, RecursionError):
        return None
    return name if isinstance(name, str) and name else None


def robot_named_in_text(path: Path) -> str | None:
    """The robot a text file's choreo metadata comment names (the first ``"robot":"..."`` in 200 000 characters).

    For :func:`choreo.export.read_dance` without a robot; raises OSError if the file cannot be read.
    """
    with open(path, encoding="utf-8", errors="replace") as fh:
        head = fh.read(200_000)  # the same characters read_text()[:200_000] gave, without reading the rest
    marker = '"robot":"'
    return head.split(marker, 1)[1].split('"', 1)[0] if marker in head else None


def to_jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays and paths turned into JSON types."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def metadata_json(meta: dict[str, Any]) -> str:
    """One-line JSON of ``meta`` (never containing ``--``, so it fits in an XML comment)."""
    return json.dumps(meta, sort_keys=True, separators=(",", ":")).replace("--", "-\\u002d")


# --- joints -------------------------------------------------------------------------------------
def output_joints(robot: Robot) -> list[tuple[str, str, float, float]]:
    """Joints a robot file names, in order: ``(name, source, multiplier, offset)``.

    Independent joints map to themselves; each coupled joint (NAO RHipYawPitch) follows right
    after its source and carries ``multiplier * source + offset`` (exactly the source's keys).
    """
    coupled = coupled_source(robot)
    out = []
    for name in robot.joint_names:
        out.append((name, name, 1.0, 0.0))
        out.extend((c, s, m, o) for c, (s, m, o) in coupled.items() if s == name)
    return out


def select_joints(robot: Robot, names: list[str], what: str) -> tuple[dict[str, int], list[str], list[str]]:
    """Map robot joints to column indices of ``names``.

    Returns ``(index by robot joint, missing joints, ignored names)``; coupled joints are ignored
    (their source wins, as on NAO). Raises :class:`TrajectoryError` if no robot joint is present.
    """
    coupled = set(coupled_source(robot))
    index = {n: i for i, n in enumerate(names) if n in robot.joint_names}
    missing = [n for n in robot.joint_names if n not in index]
    ignored = [n for n in names if n not in index and n not in coupled]
    if not index:
        shown = ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
        raise TrajectoryError(f"{what} names none of robot {robot.name}'s joints (it names {shown or 'none'}); "
                              f"pass the robot it was made for (--robot)")
    return index, missing, ignored
