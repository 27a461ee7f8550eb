"""ROS 2 ``trajectory_msgs/msg/JointTrajectory`` as YAML (robot-formats.md 4.1).

The document is the message in ROS 2's YAML message layout (as ``ros2 topic pub`` and
``rosidl_runtime_py.set_message_fields`` take it): ``header`` {stamp {sec, nanosec}, frame_id},
``joint_names``, and ``points``, each with ``positions`` (rad), ``velocities`` (rad/s, central
differences, 0 at both ends), empty ``accelerations`` and ``effort``, and ``time_from_start``
{sec, nanosec}. All joints share one time grid: the robot's command period from the first one at
or after 0.02 s. Metadata is a leading comment line ``# choreo {json}``.

Format ``ros-goal`` (``.goal.yaml``) is the same message as a ``control_msgs/action/FollowJointTrajectory``
goal, in the YAML ``ros2 action send_goal`` takes: ``trajectory`` (the message above), empty
``path_tolerance`` and ``goal_tolerance`` (the controller's own constraints apply) and
``goal_time_tolerance`` {sec, nanosec} 0 (the controller's own). The reader takes either document.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from choreo.errors import TrajectoryError
from choreo.export.base import ExportPlan, ExportResult, file_metadata, metadata_json, select_joints
from choreo.export.csvfile import DECIMALS, output_table, plan_sampled
from choreo.fileio import check_output_path, write_text_atomic
from choreo.inputs import optional_json_object, read_text
from choreo.motion.trajectory import MAX_DANCE_FILE_BYTES, Trajectory, check_dance_size
from choreo.robot.model import Robot

FORMAT = "ros"
GOAL_FORMAT = "ros-goal"
COMMENT_TAG = "# choreo "
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def plan_ros(robot: Robot, trajectory: Trajectory) -> ExportPlan:
    return plan_sampled(robot, trajectory, FORMAT)


def joint_trajectory(robot: Robot, plan: ExportPlan) -> dict[str, Any]:
    """The JointTrajectory message (plain dict) of a sampled plan."""
    names, times, angles = output_table(robot, plan)
    velocities = np.zeros_like(angles)
    if times.size > 2:
        velocities[1:-1] = (angles[2:] - angles[:-2]) / (times[2:] - times[:-2])[:, None]
    velocities = np.round(velocities, DECIMALS)
    points = []
    for t, q, v in zip(times, angles, velocities):
        nanoseconds = int(round(float(t) * 1e9))
        points.append({"positions": q.tolist(), "velocities": v.tolist(), "accelerations": [], "effort": [],
                       "time_from_start": {"sec": nanoseconds // 1_000_000_000,
                                           "nanosec": nanoseconds % 1_000_000_000}})
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "joint_names": names, "points": points}


def message_yaml(message: dict[str, Any]) -> str:
    """YAML text of a JointTrajectory dict: block mappings, flow lists, fixed-point numbers.

    Written directly (PyYAML's dumper takes seconds for a long dance); numbers always carry a
    decimal point, so every YAML 1.1 loader reads them as floats.
    """
    def floats(values: list[float]) -> str:
        return "[" + ", ".join(f"{x:.{DECIMALS}f}" for x in values) + "]"

    lines = ["header:", "  stamp: {sec: 0, nanosec: 0}", "  frame_id: ''",
             "joint_names: [" + ", ".join(json.dumps(n) for n in message["joint_names"]) + "]", "points:"]
    for p in message["points"]:
        tfs = p["time_from_start"]
        lines += [f"- positions: {floats(p['positions'])}", f"  velocities: {floats(p['velocities'])}",
                  "  accelerations: []", "  effort: []",
                  f"  time_from_start: {{sec: {int(tfs['sec'])}, nanosec: {int(tfs['nanosec'])}}}"]
    return "\n".join(lines) + "\n"


def goal_yaml(message: dict[str, Any]) -> str:
    """YAML text of a FollowJointTrajectory goal holding the JointTrajectory dict ``message``."""
    return ("trajectory:\n" + textwrap.indent(message_yaml(message), "  ")
            + "path_tolerance: []\ngoal_tolerance: []\ngoal_time_tolerance: {sec: 0, nanosec: 0}\n")


def plan_ros_goal(robot: Robot, trajectory: Trajectory) -> ExportPlan:
    return plan_sampled(robot, trajectory, GOAL_FORMAT)


def write_ros(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan,
              metadata: dict[str, Any] | None = None, force: bool = False) -> ExportResult:
    """Write a JointTrajectory ``.yaml`` atomically (never over an existing file unless ``force``)."""
    return _write_yaml(path, robot, trajectory, metadata, force, FORMAT)


def write_ros_goal(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan,
                   metadata: dict[str, Any] | None = None, force: bool = False) -> ExportResult:
    """Write a FollowJointTrajectory goal ``.goal.yaml`` atomically, as :func:`write_ros` does."""
    return _write_yaml(path, robot, trajectory, metadata, force, GOAL_FORMAT)


def _write_yaml(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan, metadata: dict[str, Any] | None,
                force: bool, fmt: str) -> ExportResult:
    path = check_output_path(Path(path), force)
    plan = trajectory if isinstance(trajectory, ExportPlan) else plan_sampled(robot, trajectory, fmt)
    text = COMMENT_TAG + metadata_json(file_metadata(robot, plan, metadata)) + "\n"
    message = joint_trajectory(robot, plan)
    text += goal_yaml(message) if fmt == GOAL_FORMAT else message_yaml(message)
    write_text_atomic(path, text, force=force)
    return ExportResult(path, fmt, plan)


def read_ros(path: Path, robot: Robot) -> Trajectory:
    """Positions of a JointTrajectory YAML (or a FollowJointTrajectory goal with ``trajectory:``).

    Robot joints the message does not name hold the stand pose.
    """
    text = read_text(path, "a dance file", TrajectoryError, MAX_DANCE_FILE_BYTES)
    try:
        doc = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as exc:
        raise TrajectoryError(f"{path} is not a YAML file: {' '.join(str(exc).split())}") from None
    except RecursionError:  # the pure-Python loader recurses; libyaml stops at 1000 levels itself
        raise TrajectoryError(f"{path} nests YAML too deep to be a JointTrajectory") from None
    first = text.split("\n", 1)[0]
    meta = optional_json_object(first[len(COMMENT_TAG):]) if first.startswith(COMMENT_TAG) else {}
    del text
    fmt = FORMAT
    if isinstance(doc, dict) and "joint_names" not in doc and isinstance(doc.get("trajectory"), dict):
        doc, fmt = doc["trajectory"], GOAL_FORMAT
    if not isinstance(doc, dict) or "joint_names" not in doc or "points" not in doc:
        raise TrajectoryError(f"{path} is not a JointTrajectory (needs joint_names and points)")
    try:
        check_dance_size(len(doc["points"]), len(doc["joint_names"]), str(path))
        names = [str(n) for n in doc["joint_names"]]
        stamps = [p["time_from_start"] for p in doc["points"]]
        times = np.array([float(s.get("sec", 0)) + 1e-9 * float(s.get("nanosec", 0)) for s in stamps])
        positions = np.array([[float(x) for x in p["positions"]] for p in doc["points"]], dtype=np.float64)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise TrajectoryError(f"{path}: malformed JointTrajectory points ({exc})") from None
    return points_trajectory(path, robot, names, times, positions, {**meta, "format": fmt})


def points_trajectory(path: Path, robot: Robot, names: list[str], times: np.ndarray, positions: np.ndarray,
                      meta: dict[str, Any]) -> Trajectory:
    """The robot's Trajectory of a JointTrajectory's points: ``times`` (N,) s, ``positions`` (N, len(names)) rad.

    Robot joints the message does not name hold the stand pose; ``meta`` gains the joints missing and
    ignored and ``source_path``.
    """
    if positions.ndim != 2 or positions.shape != (times.size, len(names)):
        raise TrajectoryError(f"{path}: every point needs one position per joint name")
    index, missing, ignored = select_joints(robot, names, str(path))
    angles = np.tile(robot.stand_pose, (times.size, 1))
    for j, name in enumerate(robot.joint_names):
        if name in index:
            angles[:, j] = positions[:, index[name]]
    meta = {**meta, "missing_joints": missing, "ignored_joints": ignored, "source_path": str(path)}
    try:
        return Trajectory(robot.joint_names, np.round(times, 9), angles, meta)
    except TrajectoryError as exc:
        raise TrajectoryError(f"{path}: {exc}") from None
