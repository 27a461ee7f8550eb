"""The one table of dance-file formats: what each is called, its extensions, and how to plan, write and read it.

A :class:`Format` entry is everything :mod:`choreo.export` needs to know about one format:

- ``name``: what ``--format`` and :attr:`ExportPlan.format` call it; ``aliases``: other names
  ``--format`` accepts (an extension without its dot, or ``motion`` for OP2);
- ``extensions``: the file extensions it is picked by (lower case, the first is the default; the
  longest one a file name ends with wins, so ``show.goal.yaml`` is ``ros-goal`` and ``show.yaml`` ``ros``);
- ``plan(robot, dense, options)``: the exact keys a file would hold and the motion played from
  them (:class:`~choreo.export.base.ExportPlan`), without writing;
- ``write(path, robot, dance_or_plan, metadata, force, options)``: write the file atomically
  (:class:`~choreo.export.base.ExportResult`);
- ``read(path, robot)``: the motion the robot plays from the file (a :class:`~choreo.motion.trajectory.Trajectory`);
- ``robot_name(path)``: the robot the file's metadata names, for reading without ``--robot``
  (may raise OSError, ValueError or AttributeError, or TrajectoryError for a bag it cannot read);
  ``None`` where ``read`` needs no robot;
- ``check(path, force, options)``: refuse, before any work, an output that cannot be written (an
  existing file without ``force``, a missing folder); it returns the path that will be written;
- ``written_path(path)``: the file a write to ``path`` creates (a Choregraphe project writes
  ``show.pml`` as ``show/show.pml``); ``read`` of ``path`` reads that file when ``path`` is not there.

The order of :data:`TABLE` is the order of the supported-format lists in messages. The formats
themselves live one per module (``naoqi``, ``choregraphe``, ``choregraphe_project``, ``op2``, ``csvfile``,
``ros`` (with ``ros-goal``), ``rosbag``, ``npzfile``).

======================  ============  =====================================================
format                  extensions    robot runtime
======================  ============  =====================================================
``naoqi``               .json         ALMotion.angleInterpolation / angleInterpolationBezier
``choregraphe``         .xar          Choregraphe timeline behavior (25 fps, degrees)
``choregraphe-project`` .pml          Choregraphe project: show/show.pml, manifest.xml, behavior_1/
                                      (that timeline as behavior.xar, and the song)
``op2``                 .bin          ROBOTIS OP2 motion_4096.bin action pages
``csv``                 .csv          time_s + one column per joint (rad)
``ros``                 .yaml .yml    ROS 2 trajectory_msgs/JointTrajectory
``ros-goal``            .goal.yaml    ROS 2 control_msgs/action/FollowJointTrajectory goal
``rosbag``              .mcap         ROS 2 bag (MCAP): JointTrajectory + JointState stream
``choreo``              .npz          choreo's own dense dance
======================  ============  =====================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import choreo.export.choregraphe as choregraphe
import choreo.export.choregraphe_project as choregraphe_project
import choreo.export.csvfile as csvfile
import choreo.export.naoqi as naoqi
import choreo.export.npzfile as npzfile
import choreo.export.op2 as op2
import choreo.export.ros as ros
import choreo.export.rosbag as rosbag
from choreo.errors import ExportError
from choreo.export.base import ExportPlan, ExportResult, robot_named_in_text
from choreo.export.keyframes import DEFAULT_TOLERANCE_RAD
from choreo.fileio import check_output_path
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot


@dataclass(frozen=True)
class Options:
    """What some formats take beyond the dance: fit tolerance (rad), for OP2 the page layout, for a
    Choregraphe project the song to copy in."""

    tolerance_rad: float = DEFAULT_TOLERANCE_RAD
    start_page: int = op2.DEFAULT_START_PAGE  # OP2: the first action page of the dance
    base: Path | None = None  # OP2: an existing motion file whose other pages are kept
    audio: Path | None = None  # Choregraphe project: the song file the user gave (None: a project without)


@dataclass(frozen=True)
class Format:
    """One dance-file format (see the module docstring for what each field means)."""

    name: str
    extensions: tuple[str, ...]
    description: str
    plan: Callable[[Robot, Trajectory, Options], ExportPlan]
    write: Callable[[Path, Robot, Trajectory | ExportPlan, dict[str, Any] | None, bool, Options], ExportResult]
    read: Callable[[Path, Robot | None], Trajectory]
    robot_name: Callable[[Path], Any] | None = robot_named_in_text
    aliases: tuple[str, ...] = ()
    check: Callable[[Path, bool, Options], Path] = lambda path, force, o: check_output_path(path, force)
    written_path: Callable[[Path], Path] = Path


# Writers plan with their own default tolerance; only plan_export passes one.
TABLE: tuple[Format, ...] = (
    Format(naoqi.FORMAT, (".json",), "ALMotion.angleInterpolation / angleInterpolationBezier",
           plan=lambda robot, dense, o: naoqi.plan_naoqi(robot, dense, o.tolerance_rad),
           write=lambda path, robot, dance, meta, force, o: naoqi.write_naoqi(path, robot, dance, meta, force),
           read=naoqi.read_naoqi, robot_name=naoqi.robot_named_in, aliases=("json",)),
    Format(choregraphe.FORMAT, (".xar",), "Choregraphe timeline behavior (25 fps, degrees)",
           plan=lambda robot, dense, o: choregraphe.plan_choregraphe(robot, dense, o.tolerance_rad),
           write=lambda path, robot, dance, meta, force, o: choregraphe.write_choregraphe(path, robot, dance, meta,
                                                                                         force),
           read=choregraphe.read_choregraphe, aliases=("xar",)),
    Format(choregraphe_project.FORMAT, (".pml",), "Choregraphe project: .pml, manifest.xml, behavior_1/ with the "
           "timeline and the song",
           plan=lambda robot, dense, o: choregraphe_project.plan_project(robot, dense, o.tolerance_rad),
           write=lambda path, robot, dance, meta, force, o: choregraphe_project.write_project(
               path, robot, dance, meta, force, audio=o.audio),
           read=choregraphe_project.read_project, robot_name=choregraphe_project.robot_named_in, aliases=("pml",),
           check=lambda path, force, o: choregraphe_project.check_project_path(path, force, o.audio),
           written_path=choregraphe_project.project_file),
    Format(op2.FORMAT, (".bin",), "ROBOTIS OP2 motion_4096.bin action pages",
           plan=lambda robot, dense, o: op2.plan_op2(robot, dense, o.tolerance_rad, o.start_page),
           write=lambda path, robot, dance, meta, force, o: op2.write_op2(path, robot, dance, meta, force,
                                                                          start_page=o.start_page, base=o.base),
           read=op2.read_op2, robot_name=op2.robot_named_in, aliases=("bin", "motion")),
    Format(csvfile.FORMAT, (".csv",), "time_s + one column per joint (rad)",
           plan=lambda robot, dense, o: csvfile.plan_csv(robot, dense),
           write=lambda path, robot, dance, meta, force, o: csvfile.write_csv(path, robot, dance, meta, force),
           read=csvfile.read_csv),
    Format(ros.FORMAT, (".yaml", ".yml"), "ROS 2 trajectory_msgs/JointTrajectory",
           plan=lambda robot, dense, o: ros.plan_ros(robot, dense),
           write=lambda path, robot, dance, meta, force, o: ros.write_ros(path, robot, dance, meta, force),
           read=ros.read_ros, aliases=("yaml", "yml")),
    Format(ros.GOAL_FORMAT, (".goal.yaml",), "ROS 2 control_msgs/action/FollowJointTrajectory goal",
           plan=lambda robot, dense, o: ros.plan_ros_goal(robot, dense),
           write=lambda path, robot, dance, meta, force, o: ros.write_ros_goal(path, robot, dance, meta, force),
           read=ros.read_ros, aliases=("goal",)),
    Format(rosbag.FORMAT, (".mcap",), "ROS 2 bag (MCAP): JointTrajectory + JointState stream",
           plan=lambda robot, dense, o: rosbag.plan_rosbag(robot, dense),
           write=lambda path, robot, dance, meta, force, o: rosbag.write_rosbag(path, robot, dance, meta, force),
           read=rosbag.read_rosbag, robot_name=rosbag.robot_named_in_bag, aliases=("mcap",),
           check=lambda path, force, o: rosbag.check_bag_path(path, force)),
    Format(npzfile.FORMAT, (".npz",), "choreo's own dense dance",
           plan=lambda robot, dense, o: npzfile.plan_npz(robot, dense),
           write=lambda path, robot, dance, meta, force, o: npzfile.write_npz(path, robot, dance, meta, force),
           read=npzfile.read_npz, robot_name=None, aliases=("npz",)),
)

# Every name ``--format`` accepts (names and aliases) -> its entry.
_BY_NAME: dict[str, Format] = {alias: entry for entry in TABLE for alias in (entry.name, *entry.aliases)}


def supported() -> str:
    """The supported formats as messages list them: ``naoqi (.json), ..., ros (.yaml .yml), ...``."""
    return ", ".join(f"{entry.name} ({' '.join(entry.extensions)})" for entry in TABLE)


def entry_for(path: Path, format: str | None = None) -> Format:
    """The entry for ``format`` if given (a name, an alias or an extension), else for ``path``'s extension.

    Raises :class:`~choreo.errors.ExportError` naming the supported formats if there is none.
    """
    if format:
        entry = _BY_NAME.get(format.lower().lstrip("."))
        if entry is None:
            raise ExportError(f"unknown format '{format}'; supported: {supported()}")
        return entry
    name, suffix = Path(path).name.lower(), Path(path).suffix.lower()
    matches = [(len(x), entry) for entry in TABLE for x in entry.extensions
               if name.endswith(x) and len(name) > len(x)]
    if matches:
        return max(matches, key=lambda match: match[0])[1]
    raise ExportError(f"{path}: no format for extension '{suffix or '(none)'}'; supported: {supported()} "
                      "(or pass --format)")
