"""The ROS 2 bag (``rosbag``, .mcap) and the FollowJointTrajectory goal (``ros-goal``, .goal.yaml), issue 26.

Bags are written through choreo's API and CLI and read back with rosbags' own Reader (not choreo's
reader): topics, message types and counts, joint names, times and positions against the plan; also
with rosbags' AnyReader on the message definitions the file holds (no typestore given). Broken
and hostile bags are made with rosbags' Writer or by cutting real ones, and must give exit 2 with one
``error:`` line.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf
import yaml
from test_export import META, bag_messages, smooth_dance
from test_features import click_track
from test_hostile_input import _refused

from choreo.cli.main import main
from choreo.errors import ExportError, OutputExistsError, TrajectoryError
from choreo.export import plan_export, read_dance, write_dance
from choreo.export.ros import joint_trajectory
from choreo.music.audio import ANALYSIS_SR

TRAJECTORY, STATES, METADATA = "/joint_trajectory", "/joint_states", "/choreo/metadata"


@pytest.fixture(scope="module")
def dance(nao):
    return smooth_dance(nao, 3.0, 4, 0.3, 0.7)


@pytest.fixture(scope="module")
def bag(nao, dance, tmp_path_factory):
    """A bag written through the API, with its plan."""
    plan = plan_export(nao, dance, "rosbag")
    path = tmp_path_factory.mktemp("bag") / "show.mcap"
    write_dance(path, nao, plan, metadata=META)
    return path, plan


def _times(stamps) -> np.ndarray:
    return np.array([s.sec + 1e-9 * s.nanosec for s in stamps])


def test_the_bag_holds_the_trajectory_the_states_and_the_metadata(nao, bag):
    path, plan = bag
    messages = bag_messages(path)
    assert sorted(messages) == [METADATA, STATES, TRAJECTORY]
    ((kind, stamp, trajectory),) = messages[TRAJECTORY]
    assert kind == "trajectory_msgs/msg/JointTrajectory" and stamp == 0
    expected = joint_trajectory(nao, plan)
    assert list(trajectory.joint_names) == expected["joint_names"]
    assert "RHipYawPitch" in trajectory.joint_names  # NAO's coupled joint, as in the ros format
    keys = plan.keyframes
    assert len(trajectory.points) == keys.times[0].size
    assert np.allclose(_times(p.time_from_start for p in trajectory.points), keys.times[0], atol=1e-6, rtol=0)
    positions = np.array([p.positions for p in trajectory.points])
    for j, name in enumerate(nao.joint_names):
        assert np.allclose(positions[:, trajectory.joint_names.index(name)], keys.angles[j], atol=1e-6, rtol=0)
    states = messages[STATES]
    assert len(states) == len(trajectory.points) and all(k == "sensor_msgs/msg/JointState" for k, _, _ in states)
    for (_, stamp, state), point in zip(states, trajectory.points):
        assert list(state.name) == list(trajectory.joint_names)
        assert stamp == state.header.stamp.sec * 10**9 + state.header.stamp.nanosec
        assert (state.header.stamp.sec, state.header.stamp.nanosec) == (point.time_from_start.sec,
                                                                         point.time_from_start.nanosec)
        assert np.array_equal(state.position, point.positions) and np.array_equal(state.velocity, point.velocities)
        assert state.effort.size == 0
    ((kind, stamp, text),) = messages[METADATA]
    meta = json.loads(text.data)
    assert kind == "std_msgs/msg/String" and stamp == 0
    assert meta["robot"] == "nao" and meta["format"] == "rosbag" and meta["verified"] is True


def _mcap_schemas(data: bytes) -> dict[str, tuple[str, str]]:
    """The MCAP Schema records (opcode 0x03) of a bag, walked by hand: name -> (encoding, text)."""
    schemas, pos = {}, 8  # after the magic
    while pos < len(data) - 8:
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        body, pos = data[pos + 9:pos + 9 + length], pos + 9 + length
        if op != 0x03:
            continue
        fields, at = [], 2  # after the schema id (uint16): name, encoding, data, each length-prefixed (uint32)
        for _ in range(3):
            size = int.from_bytes(body[at:at + 4], "little")
            fields.append(body[at + 4:at + 4 + size].decode())
            at += 4 + size
        schemas[fields[0]] = (fields[1], fields[2])
    return schemas


def test_the_bag_decodes_with_the_message_definitions_it_holds(nao, bag):
    """rosbags' AnyReader with no default typestore builds its types from the definitions in the file alone."""
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import MessageDefinitionFormat

    path, plan = bag
    schemas = _mcap_schemas(path.read_bytes())
    with AnyReader([path]) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert sorted(connections) == [METADATA, STATES, TRAJECTORY]
        for c in connections.values():  # ROS 2 .msg text, as the MCAP's ros2msg schema holds it
            assert c.msgdef.format == MessageDefinitionFormat.MSG and c.msgdef.data.strip()
            assert schemas[c.msgtype] == ("ros2msg", c.msgdef.data)
        own, *used = connections[TRAJECTORY].msgdef.data.split("=" * 80 + "\n")
        assert own == "std_msgs/Header header\nstring[] joint_names\ntrajectory_msgs/JointTrajectoryPoint[] points\n"
        assert [u.splitlines()[0] for u in used] == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                                                      "MSG: trajectory_msgs/JointTrajectoryPoint",
                                                      "MSG: builtin_interfaces/Duration"]
        assert connections[STATES].msgdef.data.startswith(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n")
        assert set(reader.typestore.types) == {  # the file's types only, no ROS distribution's store
            "std_msgs/msg/String", "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
            "builtin_interfaces/msg/Duration", "trajectory_msgs/msg/JointTrajectory",
            "trajectory_msgs/msg/JointTrajectoryPoint", "sensor_msgs/msg/JointState"}
        decoded = {topic: [(stamp, reader.deserialize(raw, c.msgtype)) for c, stamp, raw in reader.messages([c])]
                   for topic, c in connections.items()}
    ((_, trajectory),) = decoded[TRAJECTORY]
    keys, names = plan.keyframes, list(trajectory.joint_names)
    assert names == joint_trajectory(nao, plan)["joint_names"]
    assert np.allclose(_times(p.time_from_start for p in trajectory.points), keys.times[0], atol=1e-6, rtol=0)
    states = decoded[STATES]
    assert len(states) == keys.times[0].size
    assert np.allclose([stamp * 1e-9 for stamp, _ in states], keys.times[0], atol=1e-6, rtol=0)
    state_positions = np.array([state.position for _, state in states])
    positions = np.array([p.positions for p in trajectory.points])
    for j, name in enumerate(nao.joint_names):
        assert np.allclose(positions[:, names.index(name)], keys.angles[j], atol=1e-6, rtol=0), name
        assert np.allclose(state_positions[:, names.index(name)], keys.angles[j], atol=1e-6, rtol=0), name
    assert all(list(state.name) == names for _, state in states)
    ((_, text),) = decoded[METADATA]
    assert json.loads(text.data)["robot"] == "nao"


def test_the_states_run_at_the_control_rate_with_finite_velocities(nao, bag):
    path, _ = bag
    states = [m for _, _, m in bag_messages(path)[STATES]]
    times = _times(s.header.stamp for s in states)
    assert np.allclose(np.diff(times), nao.config.control_period_s, atol=1e-9)
    velocities = np.array([s.velocity for s in states])
    assert np.all(np.isfinite(velocities)) and np.all(velocities[0] == 0) and np.all(velocities[-1] == 0)


def test_the_bag_reads_back_to_the_played_motion_without_a_robot(nao, bag):
    path, plan = bag
    back = read_dance(path)
    assert back.joint_names == nao.joint_names and back.metadata["robot"] == "nao"
    assert np.allclose(back.times, plan.played.times, atol=1e-9, rtol=0)
    assert np.max(np.abs(back.angles - plan.played.angles)) < 1e-7
    assert back.metadata["song_sha256"] == META["song_sha256"]


def test_a_bag_for_op2_holds_its_8_ms_grid(op2, tmp_path):
    plan = plan_export(op2, smooth_dance(op2, 1.0, 2, 0.2, 0.5), "rosbag")
    write_dance(tmp_path / "op2.mcap", op2, plan)
    states = bag_messages(tmp_path / "op2.mcap")[STATES]
    assert np.allclose(np.diff([stamp for _, stamp, _ in states]), 8_000_000)
    assert read_dance(tmp_path / "op2.mcap").metadata["robot"] == "op2"


def test_no_overwrite_without_force_and_nothing_left_beside_it(nao, dance, tmp_path, capsys):
    path = tmp_path / "show.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(OutputExistsError):
        write_dance(path, nao, dance)
    assert path.read_bytes() == b"keep me"
    write_dance(path, nao, dance, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["show.mcap"]  # no scratch folder, no temporary
    assert TRAJECTORY in bag_messages(path)


def test_a_write_that_fails_midway_leaves_nothing(nao, dance, tmp_path, monkeypatch):
    import choreo.export.rosbag as rosbag

    original = rosbag._joint_states

    def failing(store, message):
        yield from list(original(store, message))[:3]
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(rosbag, "_joint_states", failing)
    with pytest.raises(OSError):
        write_dance(tmp_path / "show.mcap", nao, dance)
    assert list(tmp_path.iterdir()) == []


def test_the_goal_is_what_ros2_action_send_goal_takes_and_reads_back(nao, dance, tmp_path):
    path = tmp_path / "show.goal.yaml"
    result = write_dance(path, nao, dance, metadata=META)
    assert result.format == "ros-goal"
    doc = yaml.safe_load(path.read_text())
    assert set(doc) == {"trajectory", "path_tolerance", "goal_tolerance", "goal_time_tolerance"}
    assert doc["trajectory"]["joint_names"] == joint_trajectory(nao, result.plan)["joint_names"]
    back = read_dance(path)
    assert back.metadata["format"] == "ros-goal" and back.metadata["robot"] == "nao"
    assert np.max(np.abs(back.angles - result.played.angles)) < 1e-7
    plain = write_dance(tmp_path / "show.yaml", nao, dance)
    assert plain.format == "ros" and "trajectory" not in yaml.safe_load((tmp_path / "show.yaml").read_text())


# --- the CLI -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_song(tmp_path_factory):
    y, _ = click_track(120, 2.0, ANALYSIS_SR)
    path = tmp_path_factory.mktemp("song") / "short.wav"
    sf.write(path, y, ANALYSIS_SR)
    return path


def test_choreo_dance_exports_a_verified_bag_and_simulate_reads_it(short_song, nao, tmp_path, capsys):
    out = tmp_path / "show.mcap"
    assert main(["dance", str(short_song), "--robot", "nao", "--export", str(out), "--json"]) == 0, \
        capsys.readouterr().err
    report = json.loads(capsys.readouterr().out)
    assert report["format"] == "rosbag" and report["verified"] and report["completion_ratio"] == 1.0
    meta = json.loads(bag_messages(out)[METADATA][0][2].data)
    assert meta["verified"] is True and meta["robot"] == "nao" and meta["song_file"] == "short.wav"
    assert main(["simulate", str(out), "--robot", "nao", "--json"]) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["completion_ratio"] == 1.0
    _refused(["dance", str(short_song), "--robot", "nao", "--export", str(out)], capsys, "--force")


def test_a_bag_named_without_mcap_is_refused_before_any_work(nao, dance, short_song, tmp_path, capsys):
    """rosbags' Reader picks the storage by the extension: a bag under another name could not be opened."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    bag = write_dance(tmp_path / "show.mcap", nao, dance).path
    (tmp_path / "copy.bin").write_bytes(bag.read_bytes())
    with pytest.raises(AnyReaderError, match="Unrecognized storage format"):
        AnyReader([tmp_path / "copy.bin"])
    for name in ("show.bag", "show.MCAP", "show"):
        with pytest.raises(ExportError, match="give a name ending in .mcap"):
            write_dance(tmp_path / name, nao, dance, format="rosbag")
    out = tmp_path / "cli.bag"
    last = _refused(["dance", str(short_song), "--robot", "nao", "--export", str(out), "--format", "rosbag"],
                    capsys, "give a name ending in .mcap")
    assert str(out) in last
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.bin", "show.mcap"]


# --- broken and hostile bags ---------------------------------------------------------------------
def _write_bag(path, topics):
    """A bag written with rosbags' Writer: ``topics`` is ``[(topic, type, [raw CDR, ...]), ...]``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    folder = path.parent / (path.name + ".d")
    with Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msgtype, raws in topics:
            connection = writer.add_connection(topic, msgtype, typestore=_store())
            for i, raw in enumerate(raws):
                writer.write(connection, i, raw)
    (folder / f"{folder.name}.mcap").rename(path)
    return path


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _trajectory_cdr(names, points):
    """A CDR JointTrajectory: ``points`` is ``[(time s, positions), ...]``."""
    store = _store()
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    empty = np.empty(0)
    message = types["trajectory_msgs/msg/JointTrajectory"](
        header=types["std_msgs/msg/Header"](stamp=stamp, frame_id=""), joint_names=list(names),
        points=[types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.asarray(q, dtype=np.float64), velocities=empty, accelerations=empty, effort=empty,
            time_from_start=types["builtin_interfaces/msg/Duration"](sec=int(t), nanosec=int(round(t % 1 * 1e9))))
            for t, q in points])
    return bytes(store.serialize_cdr(message, "trajectory_msgs/msg/JointTrajectory"))


@pytest.mark.parametrize("cut", [0, 7, 200, -37, -1])
def test_a_cut_or_garbage_bag_is_one_error_line(bag, tmp_path, capsys, cut):
    data = bag[0].read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[:cut] if cut else b"\x89PNG garbage" * 100)
    _refused(["simulate", str(broken), "--robot", "nao"], capsys, "broken.mcap")


def test_a_bag_with_garbage_in_its_records_is_one_error_line(bag, tmp_path, capsys):
    data = bytearray(bag[0].read_bytes())
    data[40:4000] = bytes(np.random.default_rng(3).integers(0, 256, 3960, dtype=np.uint8))
    broken = tmp_path / "noise.mcap"
    broken.write_bytes(bytes(data))
    _refused(["simulate", str(broken), "--robot", "nao"], capsys, "noise.mcap")


def test_a_bag_without_the_trajectory_topic_names_its_topics(tmp_path, capsys):
    store = _store()
    text = bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    path = _write_bag(tmp_path / "chat.mcap", [("/chatter", "std_msgs/msg/String", [text])])
    last = _refused(["simulate", str(path), "--robot", "nao"], capsys, "has no /joint_trajectory topic")
    assert "/chatter" in last


def test_a_trajectory_topic_of_another_type_or_count_is_refused(tmp_path, capsys):
    store = _store()
    text = bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    path = _write_bag(tmp_path / "typed.mcap", [(TRAJECTORY, "std_msgs/msg/String", [text])])
    _refused(["simulate", str(path), "--robot", "nao"], capsys, "holds std_msgs/msg/String")
    one = _trajectory_cdr(["HeadYaw"], [(0.02, [0.0])])
    path = _write_bag(tmp_path / "two.mcap", [(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", [one, one])])
    _refused(["simulate", str(path), "--robot", "nao"], capsys, "holds 2 messages on /joint_trajectory")


def test_joint_names_not_the_robots_are_refused(tmp_path, capsys):
    raw = _trajectory_cdr(["wheel_left", "wheel_right"], [(0.02, [0.0, 0.0])])
    path = _write_bag(tmp_path / "rover.mcap", [(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", [raw])])
    _refused(["simulate", str(path), "--robot", "nao"], capsys, "names none of robot nao's joints")


def test_non_finite_positions_are_refused(tmp_path, capsys):
    raw = _trajectory_cdr(["HeadYaw"], [(0.02, [0.0]), (0.04, [float("nan")])])
    path = _write_bag(tmp_path / "nan.mcap", [(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", [raw])])
    _refused(["simulate", str(path), "--robot", "nao"], capsys, "nan.mcap")


def test_a_trajectory_announcing_a_billion_points_is_refused_before_it_is_decoded(nao, tmp_path):
    raw = bytearray(_trajectory_cdr(["HeadYaw"], []))
    raw[-4:] = (10**9).to_bytes(4, "little")  # the points count: the last field of a message without points
    path = _write_bag(tmp_path / "bomb.mcap", [(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", [bytes(raw)])])
    with pytest.raises(TrajectoryError, match="1,000,000,000 frames"):
        read_dance(path, nao)


def test_a_bag_over_the_size_cap_is_refused_before_it_is_read(tmp_path, capsys):
    path = tmp_path / "huge.mcap"
    with open(path, "wb") as f:
        f.truncate(257 << 20)  # sparse: nothing is written
    _refused(["simulate", str(path), "--robot", "nao"], capsys, "more than a ROS 2 bag (.mcap) can be")


def test_compressed_chunks_are_refused(nao, tmp_path, capsys):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    raw = _trajectory_cdr(["HeadYaw"], [(0.02, [0.0])])
    folder = tmp_path / "zstd"
    writer = Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connection = writer.add_connection(TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", typestore=_store())
        writer.write(connection, 0, raw)
    _refused(["simulate", str(folder / "zstd.mcap"), "--robot", "nao"], capsys, "compressed MCAP chunks")
