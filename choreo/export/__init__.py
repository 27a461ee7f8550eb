"""Dance files: choreo's own ``.npz`` and every export format, written and read back.

``write_dance(path, robot, trajectory, format=None)`` picks the format from ``format`` or the
file extension and writes atomically, refusing unsafe dances (:mod:`choreo.safety`) and existing
files (unless ``force``). ``read_dance(path, robot)`` reads any format choreo writes back to the
motion the robot would play, so ``choreo simulate`` accepts it. ``plan_export`` computes the exact
keys and the played motion without writing, so a dance can be verified in simulation first.

======================  ============  =====================================================
format                  extensions    robot runtime
======================  ============  =====================================================
``naoqi``               .json         ALMotion.angleInterpolation / angleInterpolationBezier
``choregraphe``         .xar          Choregraphe timeline behavior (25 fps, degrees)
``op2``                 .bin          ROBOTIS OP2 motion_4096.bin action pages
``csv``                 .csv          time_s + one column per joint (rad)
``ros``                 .yaml .yml    ROS 2 trajectory_msgs/JointTrajectory
``choreo``              .npz          choreo's own dense dance
======================  ============  =====================================================
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from choreo.errors import ExportError, TrajectoryError
from choreo.export.base import ExportPlan, ExportResult, file_metadata, finish_plan, safe_input
from choreo.export.choregraphe import plan_choregraphe, read_choregraphe, write_choregraphe
from choreo.export.csvfile import plan_csv, read_csv, write_csv
from choreo.export.keyframes import DEFAULT_TOLERANCE_RAD, Keyframes, keyframes_to_trajectory
from choreo.export.naoqi import plan_naoqi, read_naoqi, write_naoqi
from choreo.export.op2 import DEFAULT_START_PAGE, plan_op2, read_op2, write_op2
from choreo.export.ros import plan_ros, read_ros, write_ros
from choreo.fileio import check_output_path
from choreo.robot.model import Robot
from choreo.trajectory import Trajectory

__all__ = ["FORMATS", "ExportPlan", "ExportResult", "format_for", "plan_export", "read_dance", "write_dance",
           "DEFAULT_TOLERANCE_RAD", "keyframes_to_trajectory", "Keyframes"]

#: Format name -> file extensions (the first is the default).
FORMATS: dict[str, tuple[str, ...]] = {
    "naoqi": (".json",),
    "choregraphe": (".xar",),
    "op2": (".bin",),
    "csv": (".csv",),
    "ros": (".yaml", ".yml"),
    "choreo": (".npz",),
}
_ALIASES = {"json": "naoqi", "xar": "choregraphe", "bin": "op2", "motion": "op2", "yaml": "ros", "yml": "ros",
            "npz": "choreo"}


def _supported() -> str:
    return ", ".join(f"{name} ({' '.join(ext)})" for name, ext in FORMATS.items())


def format_for(path: Path, format: str | None = None) -> str:
    """The format name for ``path``: ``format`` if given (name or extension), else by extension."""
    if format:
        name = format.lower().lstrip(".")
        name = _ALIASES.get(name, name)
        if name not in FORMATS:
            raise ExportError(f"unknown format '{format}'; supported: {_supported()}")
        return name
    suffix = Path(path).suffix.lower()
    for name, extensions in FORMATS.items():
        if suffix in extensions:
            return name
    raise ExportError(f"{path}: no format for extension '{suffix or '(none)'}'; supported: {_supported()} "
                      "(or pass --format)")


def plan_export(robot: Robot, trajectory: Trajectory, format: str, *, tolerance_rad: float = DEFAULT_TOLERANCE_RAD,
                start_page: int = DEFAULT_START_PAGE) -> ExportPlan:
    """The exact keys ``format`` would hold for a safe ``trajectory`` and the motion played from them.

    Raises :class:`~choreo.errors.SafetyError` if the dance or the keys are not safe. Fitting is
    deterministic, so :func:`write_dance` of the same dance writes these keys.
    """
    name = format_for(Path("."), format)
    if name == "naoqi":
        return plan_naoqi(robot, trajectory, tolerance_rad)
    if name == "choregraphe":
        return plan_choregraphe(robot, trajectory, tolerance_rad)
    if name == "op2":
        return plan_op2(robot, trajectory, tolerance_rad, start_page)
    if name == "csv":
        return plan_csv(robot, trajectory)
    if name == "ros":
        return plan_ros(robot, trajectory)
    return _plan_npz(robot, trajectory)


def write_dance(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan, format: str | None = None,
                force: bool = False, metadata: dict[str, Any] | None = None, *,
                start_page: int = DEFAULT_START_PAGE, base: Path | None = None) -> ExportResult:
    """Write ``trajectory`` (a safe dance, or a plan from :func:`plan_export`) to ``path``.

    ``format``: a name of :data:`FORMATS` (default: from the extension). ``metadata``: completion
    ratio, verified flag, repaired, seed, song path/hash, ... stored in the file where the format
    allows. OP2 only: ``start_page`` and ``base`` (an existing motion file to keep).
    """
    path = Path(path)
    name = format_for(path, format)
    if isinstance(trajectory, ExportPlan) and (trajectory.format != name or trajectory.robot != robot.name):
        raise ExportError(f"the plan is for format {trajectory.format} on robot {trajectory.robot}, "
                          f"not {name} on {robot.name}; plan it again with plan_export")
    if name == "naoqi":
        return write_naoqi(path, robot, trajectory, metadata, force)
    if name == "choregraphe":
        return write_choregraphe(path, robot, trajectory, metadata, force)
    if name == "op2":
        return write_op2(path, robot, trajectory, metadata, force, start_page=start_page, base=base)
    if name == "csv":
        return write_csv(path, robot, trajectory, metadata, force)
    if name == "ros":
        return write_ros(path, robot, trajectory, metadata, force)
    return _write_npz(path, robot, trajectory, metadata, force)


def read_dance(path: Path, robot: Robot | None = None, format: str | None = None) -> Trajectory:
    """Read a dance file of any format choreo writes (chosen by ``format`` or the extension).

    Keyframe formats come back as the motion the robot plays from them. ``robot`` is needed for
    every format but ``.npz``; if it is ``None`` the robot named in the file's metadata is used.
    """
    path = Path(path)
    if not path.exists():
        raise TrajectoryError(f"{path} does not exist; give the path of a dance file")
    try:
        name = format_for(path, format)
    except ExportError as exc:
        raise TrajectoryError(str(exc)) from None
    if name == "choreo":
        return Trajectory.load(path)
    robot = robot or _robot_from_file(path, name)
    if name == "naoqi":
        return read_naoqi(path, robot)
    if name == "choregraphe":
        return read_choregraphe(path, robot)
    if name == "op2":
        return read_op2(path, robot)
    if name == "csv":
        return read_csv(path, robot)
    return read_ros(path, robot)


# --- choreo .npz --------------------------------------------------------------------------------
def _plan_npz(robot: Robot, trajectory: Trajectory) -> ExportPlan:
    dense = safe_input(robot, trajectory)
    keys = Keyframes(robot.joint_names, tuple(dense.times for _ in robot.joint_names),
                     tuple(dense.angles[:, j] for j in range(robot.dof)), "linear", robot.stand_pose,
                     robot.config.control_period_s)
    return finish_plan(robot, "choreo", dense, keys, DEFAULT_TOLERANCE_RAD, None)


def _write_npz(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan, metadata: dict[str, Any] | None,
               force: bool) -> ExportResult:
    path = check_output_path(path, force)
    plan = trajectory if isinstance(trajectory, ExportPlan) else _plan_npz(robot, trajectory)
    meta = file_metadata(robot, plan, metadata)
    Trajectory(plan.dense.joint_names, plan.dense.times, plan.dense.angles, meta).save(path, force=force)
    return ExportResult(path, "choreo", plan)


def _robot_from_file(path: Path, name: str) -> Robot:
    """The robot named in a file's metadata (sidecar for OP2), for :func:`read_dance` without a robot."""
    from choreo.robot.registry import load_robot

    robot_name = None
    try:
        if name == "naoqi":
            robot_name = json.loads(path.read_text(encoding="utf-8")).get("robot")
        elif name == "op2":
            side = Path(str(path) + ".json")
            robot_name = json.loads(side.read_text(encoding="utf-8")).get("choreo", {}).get("robot") \
                if side.is_file() else "op2"
        else:
            head = path.read_text(encoding="utf-8", errors="replace")[:200_000]
            marker = '"robot":"'
            if marker in head:
                robot_name = head.split(marker, 1)[1].split('"', 1)[0]
    except (OSError, ValueError, AttributeError):
        robot_name = None
    if not robot_name:
        raise TrajectoryError(f"{path} does not name its robot; pass --robot")
    return load_robot(str(robot_name))

