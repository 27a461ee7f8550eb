"""Dance files: choreo's own ``.npz`` and every export format, written and read back.

``write_dance(path, robot, trajectory, format=None)`` picks the format from ``format`` or the
file extension and writes atomically, refusing unsafe dances (:mod:`choreo.motion.safety`) and existing
files (unless ``force``). ``read_dance(path, robot)`` reads any format choreo writes back to the
motion the robot would play, so ``choreo simulate`` accepts it. ``plan_export`` computes the exact
keys and the played motion without writing, so a dance can be verified in simulation first, and
``check_output`` refuses an output that could not be written before that work is done.

Each function looks the format up in the one table, :data:`choreo.export.formats.TABLE` (naoqi
.json, choregraphe .xar, choregraphe-project .pml, op2 .bin, csv .csv, ros .yaml/.yml, ros-goal
.goal.yaml, rosbag .mcap, choreo .npz: one module each, ros-goal beside ros), and hands the work to
that entry; nothing here knows a format by name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from choreo.errors import ExportError, TrajectoryError
from choreo.export.base import ExportPlan, ExportResult
from choreo.export.formats import TABLE, Format, Options, entry_for
from choreo.export.keyframes import DEFAULT_TOLERANCE_RAD, Keyframes, keyframes_to_trajectory
from choreo.export.op2 import DEFAULT_START_PAGE
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot

__all__ = ["FORMATS", "ExportPlan", "ExportResult", "check_output", "format_for", "plan_export", "read_dance",
           "write_dance", "DEFAULT_TOLERANCE_RAD", "keyframes_to_trajectory", "Keyframes"]

#: Format name -> file extensions (the first is the default), in the order messages list them.
FORMATS: dict[str, tuple[str, ...]] = {entry.name: entry.extensions for entry in TABLE}


def format_for(path: Path, format: str | None = None) -> str:
    """The format name for ``path``: ``format`` if given (name or extension), else by extension."""
    return entry_for(path, format).name


def check_output(path: Path, format: str | None = None, force: bool = False, *, audio: Path | None = None) -> Path:
    """Check before any work that a dance can be written to ``path`` (as :func:`write_dance` would with
    these arguments); the path of the file that will be written. Raises :class:`~choreo.errors.ChoreoError`."""
    path = Path(path)
    return entry_for(path, format).check(path, force, Options(audio=audio))


def plan_export(robot: Robot, trajectory: Trajectory, format: str, *, tolerance_rad: float = DEFAULT_TOLERANCE_RAD,
                start_page: int = DEFAULT_START_PAGE) -> ExportPlan:
    """The exact keys ``format`` would hold for a safe ``trajectory`` and the motion played from them.

    Raises :class:`~choreo.errors.SafetyError` if the dance or the keys are not safe. Fitting is
    deterministic, so :func:`write_dance` of the same dance writes these keys.
    """
    entry = entry_for(Path("."), format)
    return entry.plan(robot, trajectory, Options(tolerance_rad=tolerance_rad, start_page=start_page))


def write_dance(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan, format: str | None = None,
                force: bool = False, metadata: dict[str, Any] | None = None, *,
                start_page: int = DEFAULT_START_PAGE, base: Path | None = None,
                audio: Path | None = None) -> ExportResult:
    """Write ``trajectory`` (a safe dance, or a plan from :func:`plan_export`) to ``path``.

    ``format``: a name of :data:`FORMATS` (default: from the extension). ``metadata``: completion
    ratio, verified flag, repaired, seed, song path/hash, ... stored in the file where the format
    allows. OP2 only: ``start_page`` and ``base`` (an existing motion file to keep). Choregraphe
    project only: ``audio``, the song file to copy into the project (others ignore it). The result's
    ``path`` is the file written (a project's ``.pml`` inside its folder).
    """
    path = Path(path)
    entry = entry_for(path, format)
    if isinstance(trajectory, ExportPlan) and (trajectory.format != entry.name or trajectory.robot != robot.name):
        raise ExportError(f"the plan is for format {trajectory.format} on robot {trajectory.robot}, "
                          f"not {entry.name} on {robot.name}; plan it again with plan_export")
    return entry.write(path, robot, trajectory, metadata, force, Options(start_page=start_page, base=base, audio=audio))


def read_dance(path: Path, robot: Robot | None = None, format: str | None = None) -> Trajectory:
    """Read a dance file of any format choreo writes (chosen by ``format`` or the extension).

    Keyframe formats come back as the motion the robot plays from them. ``robot`` is needed for
    every format but ``.npz``; if it is ``None`` the robot named in the file's metadata is used.
    A path that is not there is read where a write to it puts the file (``show.pml``: ``show/show.pml``).
    """
    given = Path(path)
    absent = f"{given} does not exist; give the path of a dance file"
    try:
        entry = entry_for(given, format)
    except ExportError as exc:
        raise TrajectoryError(str(exc) if given.exists() else absent) from None
    path = given if given.exists() else entry.written_path(given)
    if not path.exists():
        raise TrajectoryError(absent)
    if entry.robot_name is not None:  # None: the file names its own joints
        robot = robot or _robot_from_file(path, entry)
    return entry.read(path, robot)


def _robot_from_file(path: Path, entry: Format) -> Robot:
    """The robot named in a file's metadata (sidecar for OP2), for :func:`read_dance` without a robot."""
    from choreo.robot.registry import load_robot

    try:
        robot_name = entry.robot_name(path)
    except (OSError, ValueError, AttributeError):
        robot_name = None
    if not robot_name:
        raise TrajectoryError(f"{path} does not name its robot; pass --robot")
    return load_robot(str(robot_name))
