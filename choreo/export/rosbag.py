"""A ROS 2 bag of a dance: one rosbag2 MCAP file, ``show.mcap`` (docs/export-formats.md 6).

``ros2 bag info show.mcap`` and ``ros2 bag play show.mcap`` read it (rosbag2's mcap storage plugin
opens a bare ``.mcap`` file; add ``-s mcap`` where it is not the default). Three topics, CDR messages
with ROS 2 Humble's definitions (rosbags' typestore; these messages are unchanged in later releases):

- ``/joint_trajectory``: one ``trajectory_msgs/msg/JointTrajectory``, the ``ros`` format's message
  (:func:`choreo.export.ros.joint_trajectory`): positions rad, velocities rad/s, one point every
  control period from the first at or after 0.02 s; header stamp 0 ("start now"); bag time 0.
- ``/joint_states``: one ``sensor_msgs/msg/JointState`` per point of that grid (the robot's control
  rate): ``position`` rad, ``velocity`` rad/s, empty ``effort``; header stamp and bag time are the
  point's time from start (the bag's clock starts at 0 ns; ``ros2 bag play`` replays relative times).
- ``/choreo/metadata``: one ``std_msgs/msg/String``, choreo's metadata as JSON; bag time 0.

rosbags' Writer makes a bag folder (``metadata.yaml`` and ``NAME.mcap``); the ``.mcap`` holds the same
bag metadata in its own ``rosbag2`` record, so the bag is written in a scratch folder beside the target
and its ``.mcap`` alone is renamed into place (atomically, never over a file without ``force``).
Chunks are not compressed; the bag metadata is version 8. The name must end in ``.mcap`` (also with
``--format rosbag``): rosbags' Reader (and ``ros2 bag`` without ``-s``) chooses the storage by it.

Reading is bounded: the file is read whole (at most ``MAX_DANCE_FILE_BYTES``), its MCAP records are
walked before rosbags' Reader sees the bytes, and a bag with compressed chunks is refused (a chunk
could unpack to any size); the trajectory's joint and point counts are checked before it is decoded.
"""

from __future__ import annotations

import functools
import io
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from choreo.errors import ExportError, TrajectoryError
from choreo.export.base import ExportPlan, ExportResult, file_metadata, metadata_json
from choreo.export.csvfile import plan_sampled
from choreo.export.ros import joint_trajectory, points_trajectory
from choreo.fileio import atomic_path, check_output_path, scratch_dir
from choreo.inputs import optional_json_object, read_bytes
from choreo.motion.trajectory import MAX_DANCE_FILE_BYTES, MAX_JOINTS, Trajectory, check_dance_size
from choreo.robot.model import Robot

FORMAT = "rosbag"
TRAJECTORY_TOPIC = "/joint_trajectory"
STATES_TOPIC = "/joint_states"
METADATA_TOPIC = "/choreo/metadata"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
BAG_VERSION = 8
_MAGIC = b"\x89MCAP0\r\n"
_CHUNK, _CHUNK_INDEX = 0x06, 0x08
_FIX = "give a .mcap bag that choreo wrote (choreo dance ... --export show.mcap)"


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    """rosbags' typestore of ROS 2 Humble (rosbags is imported only when a bag is written or read)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def plan_rosbag(robot: Robot, trajectory: Trajectory) -> ExportPlan:
    return plan_sampled(robot, trajectory, FORMAT)


# --- writing ------------------------------------------------------------------------------------
def check_bag_path(path: Path, force: bool) -> Path:
    """Refuse, before any work, a bag name not ending in ``.mcap`` (rosbags' Reader picks the storage by
    that extension and refuses any other), then the checks of any output file."""
    path = Path(path)
    if path.suffix != ".mcap":
        raise ExportError(f"{path}: a ROS 2 bag is opened by its .mcap extension (rosbags, ros2 bag); "
                          "give a name ending in .mcap")
    return check_output_path(path, force)


def write_rosbag(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan,
                 metadata: dict[str, Any] | None = None, force: bool = False) -> ExportResult:
    """Write the bag ``.mcap`` atomically (never over an existing file unless ``force``)."""
    path = check_bag_path(path, force)
    plan = trajectory if isinstance(trajectory, ExportPlan) else plan_rosbag(robot, trajectory)
    text = metadata_json(file_metadata(robot, plan, metadata))
    with atomic_path(path, force=force) as tmp:
        _write_bag(tmp, path.stem, joint_trajectory(robot, plan), text)
    return ExportResult(path, FORMAT, plan)


def _write_bag(target: Path, name: str, message: dict[str, Any], metadata_text: str) -> None:
    """Write the three topics with rosbags' Writer in a scratch folder, then move its ``.mcap`` onto ``target``.

    ``name``: the bag's name (its ``.mcap`` is ``NAME.mcap`` in the metadata it holds).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    with scratch_dir(target) as folder:
        bag = folder / (name or "dance")
        with Writer(bag, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP) as writer:
            meta = writer.add_connection(METADATA_TOPIC, STRING, typestore=store)
            trajectory = writer.add_connection(TRAJECTORY_TOPIC, JOINT_TRAJECTORY, typestore=store)
            states = writer.add_connection(STATES_TOPIC, JOINT_STATE, typestore=store)
            writer.write(meta, 0, store.serialize_cdr(store.types[STRING](data=metadata_text), STRING))
            writer.write(trajectory, 0, store.serialize_cdr(_trajectory_message(store, message), JOINT_TRAJECTORY))
            for stamp_ns, state in _joint_states(store, message):
                writer.write(states, stamp_ns, store.serialize_cdr(state, JOINT_STATE))
        (mcap,) = bag.glob("*.mcap")
        os.replace(mcap, target)


def _trajectory_message(store: Any, message: dict[str, Any]) -> Any:
    """The typestore's JointTrajectory of the plain dict :func:`joint_trajectory` builds."""
    types, empty = store.types, np.empty(0, dtype=np.float64)
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    points = [point(positions=np.asarray(p["positions"], dtype=np.float64),
                    velocities=np.asarray(p["velocities"], dtype=np.float64), accelerations=empty, effort=empty,
                    time_from_start=types["builtin_interfaces/msg/Duration"](**p["time_from_start"]))
              for p in message["points"]]
    return types[JOINT_TRAJECTORY](header=_header(store, 0, 0), joint_names=list(message["joint_names"]),
                                   points=points)


def _joint_states(store: Any, message: dict[str, Any]) -> Iterator[tuple[int, Any]]:
    """``(bag time ns, JointState)`` for each point: stamped with its time from start."""
    state, empty = store.types[JOINT_STATE], np.empty(0, dtype=np.float64)
    names = list(message["joint_names"])
    for p in message["points"]:
        sec, nanosec = p["time_from_start"]["sec"], p["time_from_start"]["nanosec"]
        yield sec * 1_000_000_000 + nanosec, state(
            header=_header(store, sec, nanosec), name=names, position=np.asarray(p["positions"], dtype=np.float64),
            velocity=np.asarray(p["velocities"], dtype=np.float64), effort=empty)


def _header(store: Any, sec: int, nanosec: int) -> Any:
    types = store.types
    return types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                        frame_id="")


# --- reading ------------------------------------------------------------------------------------
def read_rosbag(path: Path, robot: Robot) -> Trajectory:
    """Positions of the bag's ``/joint_trajectory`` message; robot joints it does not name hold the stand pose."""
    messages = _bag_messages(path)
    if len(messages[TRAJECTORY_TOPIC]) != 1:
        raise TrajectoryError(f"{path} holds {len(messages[TRAJECTORY_TOPIC])} messages on {TRAJECTORY_TOPIC}, "
                              f"not one JointTrajectory; {_FIX}")
    names, times, positions = _decode_trajectory(messages[TRAJECTORY_TOPIC][0], path)
    meta = {**_metadata(messages), "format": FORMAT}
    return points_trajectory(path, robot, names, times, positions, meta)


def robot_named_in_bag(path: Path) -> str | None:
    """The robot the bag's ``/choreo/metadata`` names, for :func:`choreo.export.read_dance` without a robot."""
    robot = _metadata(_bag_messages(path)).get("robot")
    return robot if isinstance(robot, str) else None


def _metadata(messages: dict[str, list[bytes]]) -> dict[str, Any]:
    """choreo's metadata from the first ``/choreo/metadata`` String ({} if none or not a JSON object)."""
    from rosbags.serde import SerdeError

    for raw in messages[METADATA_TOPIC][:1]:
        try:
            return optional_json_object(_typestore().deserialize_cdr(raw, STRING).data)
        except (SerdeError, *_BROKEN):
            return {}
    return {}


def _bag_messages(path: Path) -> dict[str, list[bytes]]:
    """The raw CDR messages on ``/joint_trajectory`` and ``/choreo/metadata`` (refused if the topic is missing)."""
    from rosbags.rosbag2 import Reader, ReaderError

    data = read_bytes(path, "a ROS 2 bag (.mcap)", TrajectoryError, MAX_DANCE_FILE_BYTES)
    _check_records(data, path)
    found: dict[str, list[bytes]] = {TRAJECTORY_TOPIC: [], METADATA_TOPIC: []}
    try:
        with Reader(_BagBytes(path, data)) as reader:
            wanted = _connections(reader.connections, path)
            for connection, _, raw in reader.messages(connections=wanted):
                found[connection.topic].append(bytes(raw))
    except (ReaderError, *_BROKEN) as exc:
        raise TrajectoryError(f"{path} is not a readable ROS 2 bag ({_one_line(exc)}); {_FIX}") from None
    return found


#: What rosbags' MCAP reader and CDR decoder raise on bytes that are not what they announce.
_BROKEN = (struct.error, AssertionError, IndexError, KeyError, TypeError, ValueError, OverflowError)


def _connections(connections: list[Any], path: Path) -> list[Any]:
    """The bag's JointTrajectory connections on ``/joint_trajectory`` and String ones on ``/choreo/metadata``."""
    trajectory = [c for c in connections if c.topic == TRAJECTORY_TOPIC]
    if not trajectory:
        topics = ", ".join(sorted({c.topic for c in connections})[:6]) or "none"
        raise TrajectoryError(f"{path} has no {TRAJECTORY_TOPIC} topic (its topics: {topics}); {_FIX}")
    for c in trajectory:
        if c.msgtype != JOINT_TRAJECTORY or getattr(c.ext, "serialization_format", "cdr") != "cdr":
            raise TrajectoryError(f"{path}: its {TRAJECTORY_TOPIC} topic holds {c.msgtype}, not CDR "
                                  f"{JOINT_TRAJECTORY}; {_FIX}")
    return trajectory + [c for c in connections if c.topic == METADATA_TOPIC and c.msgtype == STRING]


def _decode_trajectory(raw: bytes, path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Joint names, times (N,) s and positions (N, len(names)) rad of a CDR JointTrajectory."""
    from rosbags.serde import SerdeError

    try:
        joints, points = _announced_counts(raw)
        check_dance_size(points, joints, str(path))
        message = _typestore().deserialize_cdr(raw, JOINT_TRAJECTORY)
    except (SerdeError, *_BROKEN) as exc:
        raise TrajectoryError(f"{path}: its JointTrajectory message is malformed ({_one_line(exc)}); {_FIX}") from None
    names = [str(n) for n in message.joint_names]
    if not message.points or any(p.positions.shape != (len(names),) for p in message.points):
        raise TrajectoryError(f"{path}: its JointTrajectory needs points with one position per joint name; {_FIX}")
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in message.points])
    return names, times, np.array([p.positions for p in message.points], dtype=np.float64)


def _announced_counts(raw: bytes) -> tuple[int, int]:
    """(joint names, points) that a CDR JointTrajectory announces, read without decoding it."""
    order = "<" if raw[1:2] == b"\x01" else ">"
    body, pos = memoryview(raw)[4:], 8  # after the encapsulation header and header.stamp

    def count(skip: bool = False) -> int:
        """The next aligned uint32; ``skip``: it is a string's length, and the string is passed over."""
        nonlocal pos
        pos += -pos % 4
        (value,) = struct.unpack_from(order + "I", body, pos)
        pos += 4 + (value if skip else 0)
        return value

    count(skip=True)  # header.frame_id
    joints = count()
    if joints > MAX_JOINTS:
        return joints, 0
    for _ in range(joints):
        count(skip=True)
    return joints, count()


def _check_records(data: bytes, path: Path) -> None:
    """Walk the MCAP records of ``data``: whole, no chunk compressed, the summary where a record starts."""
    if len(data) < 2 * len(_MAGIC) + 37 or not (data.startswith(_MAGIC) and data.endswith(_MAGIC)):
        raise TrajectoryError(f"{path} is not an MCAP file (no MCAP magic at its start and end: not a bag, "
                              f"or cut short); {_FIX}")
    starts, pos, end = set(), len(_MAGIC), len(data) - len(_MAGIC)
    while pos < end:
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if pos + 9 + length > end:
            raise TrajectoryError(f"{path} is cut short or corrupt (the MCAP record at byte {pos:,} runs past "
                                  f"the end); {_FIX}")
        if data[pos] in (_CHUNK, _CHUNK_INDEX) and _compression(data[pos + 9:pos + 9 + length], data[pos]):
            raise TrajectoryError(f"{path} has compressed MCAP chunks, which choreo does not read (they could "
                                  "unpack to any size); write the bag without chunk compression")
        starts.add(pos)
        pos += 9 + length
    summary = int.from_bytes(data[-28:-20], "little")  # the footer's summary_start
    if summary and summary not in starts:
        raise TrajectoryError(f"{path} is corrupt (its MCAP summary does not start at a record); {_FIX}")


def _compression(body: bytes, op: int) -> str:
    """The compression a Chunk or ChunkIndex record names ("" for none)."""
    at = 28 if op == _CHUNK else 32 + 4 + int.from_bytes(body[32:36], "little") + 8
    size = int.from_bytes(body[at:at + 4], "little")
    return body[at + 4:at + 4 + size].decode("utf-8", errors="replace")


class _BagBytes:
    """A bag's bytes, read once, as the path rosbags' Reader opens (what it uses of its RPath protocol)."""

    suffix = ".mcap"

    def __init__(self, path: Path, data: bytes) -> None:
        self.path, self.data = Path(path), data

    def exists(self) -> bool:
        return True

    def is_dir(self) -> bool:
        return False

    def open(self, *_args: Any, **_kwargs: Any) -> io.BytesIO:
        return io.BytesIO(self.data)

    def __str__(self) -> str:
        return str(self.path)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split()).rstrip(".") or type(exc).__name__
