"""choreo.export: every format's files obey the robot's limits and read back to what was written.

Random and adversarial generator outputs go through make_safe and each exporter; the files are
then parsed directly (json, xml.etree, struct, csv, yaml) and every invariant is checked on the
raw contents: keys inside the limits less the margin, key-to-key speeds within the nominal
limits, NAO hip coupling, first key at or after 0.02 s, strictly increasing times, key spacing
at least the control period; OP2: 131 072 bytes, checksum on every page, a page chain that
covers the dance. Each reader must give back the motion the writer planned.
"""

from __future__ import annotations

import json
import math
import struct
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicHermiteSpline

from choreo.errors import ChoreoError, ExportError, OutputExistsError, SafetyError, TrajectoryError
from choreo.export import FORMATS, format_for, plan_export, read_dance, write_dance
from choreo.export import op2 as op2fmt
from choreo.export.formats import TABLE
from choreo.export.keyframes import (
    DEFAULT_TOLERANCE_RAD,
    Keyframes,
    evaluate_keyframes,
    fit_error,
    fit_keyframes,
    key_grid,
    keyframes_to_trajectory,
)
from choreo.export.naoqi import read_naoqi
from choreo.motion.safety import (
    CHECK_MARGIN_RAD,
    FIRST_KEY_TIME_S,
    acceleration_limit,
    check_safe,
    make_safe,
    margin_bounds,
)
from choreo.motion.trajectory import Trajectory
from choreo.robot.config import parse_config
from choreo.robot.model import Robot
from choreo.robot.registry import load_robot

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = ("noise", "smooth", "constant", "spikes", "nan", "out_of_range", "steps")
META = {"completion_ratio": 0.97, "verified": True, "repaired": 2, "seed": 11, "song_file": "song.mp3",
        "song_sha256": "ab" * 32}
NAO_FORMATS = ("naoqi", "choregraphe", "csv", "ros", "ros-goal", "rosbag", "choreo")
OP2_FORMATS = ("op2", "csv", "ros", "choreo")
#: The formats tested in a module of their own: a Choregraphe project (tests/test_choregraphe_project.py).
OWN_TESTS = ("choregraphe-project",)
SPEED_TOL = 1e-6
#: Formats whose readers open a file by its extension, so a name without it is refused (docs/export-formats.md 6).
NAMED_BY_EXTENSION = {"rosbag": ".mcap"}


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load_robot("nao")


@pytest.fixture(scope="module")
def op2() -> Robot:
    return load_robot("op2")


def raw_output(robot: Robot, kind: str, frames: int, seed: int, scale: float) -> np.ndarray:
    """Generator-like output (frames, J) at 100 fps: noise, sines, constants, spikes, NaN, out of range."""
    rng = np.random.default_rng(seed)
    J = robot.dof
    mid, half = 0.5 * (robot.lower + robot.upper), 0.5 * (robot.upper - robot.lower)
    t = np.arange(frames)[:, None] / 100.0
    if kind == "noise":
        return mid + scale * half * rng.normal(size=(frames, J))
    if kind == "constant":
        return np.tile(mid + scale * half * rng.uniform(-1.2, 1.2, J), (frames, 1))
    out = robot.stand_pose + scale * half * np.sin(2 * np.pi * rng.uniform(0.2, 3.0, J) * t + rng.uniform(0, 6, J))
    if kind == "spikes":
        idx = rng.integers(0, frames, size=max(1, frames // 20))
        out[idx, rng.integers(0, J, size=idx.size)] += 5.0
    elif kind == "nan":
        out[rng.random((frames, J)) < 0.2] = np.nan
    elif kind == "out_of_range":
        out += 3.0 * half
    elif kind == "steps":
        out = np.repeat(rng.uniform(robot.lower - 0.5, robot.upper + 0.5, size=(max(1, frames // 50), J)), 50,
                        axis=0)[:frames]
    return out


def smooth_dance(robot: Robot, seconds: float, seed: int, amplitude: float, frequency: float) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 100))[:, None] / 100.0
    raw = robot.stand_pose + amplitude * np.sin(2 * np.pi * frequency * t + rng.uniform(0, 6, robot.dof))
    return make_safe(robot, raw)


def ext(fmt: str) -> str:
    return FORMATS[fmt][0]


# --- raw-file invariant checks, format by format ---------------------------------------------------
def limits_by_name(robot: Robot) -> dict[str, tuple[float, float, float]]:
    """(lower less margin, upper less margin, nominal speed) per file joint, coupled joints as their source."""
    lower, upper = margin_bounds(robot, CHECK_MARGIN_RAD)
    out = {n: (lower[j], upper[j], robot.velocity_limit[j]) for j, n in enumerate(robot.joint_names)}
    for c in robot.config.coupled:
        out[c.name] = out[c.source]
    return out


def stand_by_name(robot: Robot) -> dict[str, float]:
    out = {n: float(robot.stand_pose[j]) for j, n in enumerate(robot.joint_names)}
    for c in robot.config.coupled:
        out[c.name] = c.multiplier * out[c.source] + c.offset
    return out


def assert_keys_ok(robot: Robot, name: str, t: np.ndarray, q: np.ndarray, spacing: float) -> None:
    lo, hi, vmax = limits_by_name(robot)[name]
    assert t.size >= 1 and t.shape == q.shape
    assert t[0] >= FIRST_KEY_TIME_S - 1e-9, name
    assert np.all(np.diff(t) > 0), name
    assert np.all(np.diff(t) >= spacing - 1e-9), name
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9), name
    tt = np.concatenate([[0.0], t])
    qq = np.concatenate([[stand_by_name(robot)[name]], q])
    assert np.all(np.abs(np.diff(qq)) / np.diff(tt) <= vmax * (1 + SPEED_TOL) + SPEED_TOL), name


def check_naoqi_file(robot: Robot, path: Path) -> None:
    doc = json.loads(path.read_text())
    linear, bezier = doc["angleInterpolation"], doc["angleInterpolationBezier"]
    assert linear["isAbsolute"] is True
    names = linear["names"]
    assert names == bezier["names"]
    assert set(names) == set(robot.joint_names) | {c.name for c in robot.config.coupled}
    for i, name in enumerate(names):
        t, q = np.array(linear["timeLists"][i]), np.array(linear["angleLists"][i])
        assert_keys_ok(robot, name, t, q, 0.02)
        assert np.array_equal(np.array(bezier["times"][i]), t)
        points = bezier["controlPoints"][i]
        assert [p[0] for p in points] == q.tolist()
        for p in points:  # [angle, [type, dTime, dAngle] before, [type, dTime, dAngle] after]
            assert len(p) == 3 and p[1][0] == 2 and p[2][0] == 2
            assert p[1][1] < 0 < p[2][1]
    for c in robot.config.coupled:  # RHipYawPitch: exactly LHipYawPitch's keys
        a, b = names.index(c.name), names.index(c.source)
        assert linear["timeLists"][a] == linear["timeLists"][b]
        assert linear["angleLists"][a] == linear["angleLists"][b]
        assert bezier["controlPoints"][a] == bezier["controlPoints"][b]


def check_xar_file(robot: Robot, path: Path, song: str | None) -> None:
    root = ET.parse(path).getroot()
    ns = "{http://www.ald.softbankrobotics.com/schema/choregraphe/project.xsd}"
    assert root.tag == ns + "ChoregrapheProject" and root.get("xar_version") == "3"
    timelines = [t for t in root.iter(ns + "Timeline") if t.find(ns + "ActuatorList") is not None]
    assert len(timelines) == 1
    timeline = timelines[0]
    assert timeline.get("fps") == "25" and timeline.get("start_frame") == "1"
    curves = {c.get("actuator"): c for c in timeline.iter(ns + "ActuatorCurve")}
    assert set(curves) == set(robot.joint_names) | {c.name for c in robot.config.coupled}
    keys = {}
    for name, curve in curves.items():
        assert curve.get("unit") == "0"
        frames = np.array([int(k.get("frame")) for k in curve.findall(ns + "Key")])
        degrees = np.array([float(k.get("value")) for k in curve.findall(ns + "Key")])
        for k in curve.findall(ns + "Key"):
            assert {t.get("side") for t in k.findall(ns + "Tangent")} == {"left", "right"}
        assert frames[0] >= 2  # after the start frame, so at or after 0.04 s
        assert_keys_ok(robot, name, (frames - 1) / 25.0, np.radians(degrees), 0.04)
        keys[name] = (frames.tolist(), degrees.tolist())
    for c in robot.config.coupled:
        assert keys[c.name] == keys[c.source]
    sounds = [b for b in root.iter(ns + "Box") if b.get("name") == "Play Sound"]
    if song:
        assert len(sounds) == 1
        params = {p.get("name"): p.get("value") for p in sounds[0].iter(ns + "Parameter")}
        assert params["File name"] == "/" + Path(song).name
    else:
        assert not sounds


def check_op2_file(robot: Robot, path: Path, start_page: int, end_s: float) -> None:
    data = path.read_bytes()
    assert len(data) == 131072
    pages = [data[i * 512:(i + 1) * 512] for i in range(256)]
    assert all(sum(p) & 0xFF == 0xFF for p in pages)
    ids = robot.config.extra["export"]["op2"]["ids"]
    lower, upper = margin_bounds(robot, CHECK_MARGIN_RAD)
    chain, page, clock, first = [], start_page, 0, True
    prev = np.array([round(2048 + robot.stand_pose[j] * 2048 / math.pi) for j in range(robot.dof)])
    while page:
        chain.append(page)
        raw = pages[page]
        stepnum, speed, accel, nxt = raw[20], raw[22], raw[24], raw[25]
        assert raw[15] == 1 and raw[16] == 0x0A and speed == 32 and accel == 0 and 1 <= stepnum <= 7
        for k in range(stepnum):
            step = struct.unpack_from("<31HBB", raw, 64 + 64 * k)
            position, pause, time = np.array(step[:31]), step[31], step[32]
            assert pause == 0 and 1 <= time <= 255
            used = np.array([ids[n] for n in robot.joint_names])
            unused = np.setdiff1d(np.arange(31), used)
            assert np.all(position[unused] == 0x4000)
            values = position[used]
            angles = (values - 2048) * math.pi / 2048
            assert np.all(angles >= lower - 1e-3) and np.all(angles <= upper + 1e-3)
            hold = 2 if first else 3
            gap = (hold + time) * 0.008
            # nominal speed from key to key; the move itself (time ticks) within the servo's top speed
            chord = np.abs(values - prev) * math.pi / 2048 / gap
            assert np.all(chord <= robot.velocity_limit * (1 + SPEED_TOL) + SPEED_TOL)
            move = np.abs(values - prev) * math.pi / 2048 / (time * 0.008)
            assert np.all(move <= op2fmt.move_speed_limit(robot) * (1 + SPEED_TOL) + SPEED_TOL)
            assert hold + time >= (op2fmt.MIN_STEP_TICKS if not first else 3)
            clock += hold + time
            prev, first = values, False
        page = nxt
        assert page not in chain
    assert chain == list(range(start_page, start_page + len(chain)))
    assert clock * 0.008 >= end_s - 1e-9  # the chain covers the whole dance
    for i in range(1, 256):
        if i not in chain:
            assert pages[i][20] == 0  # an empty page


def bag_messages(path: Path) -> dict[str, list[tuple[str, int, object]]]:
    """Every message of a bag by topic, ``(type, bag time ns, message)``, read with rosbags' own Reader."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list[tuple[str, int, object]]] = {}
    with Reader(path) as reader:
        for connection, stamp, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                (connection.msgtype, stamp, store.deserialize_cdr(raw, connection.msgtype)))
    return out


def grid_table(fmt: str, path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Joint names, times and angles of a csv, ros, ros-goal or rosbag file, parsed without choreo."""
    if fmt == "csv":
        lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
        header = lines[0].split(",")
        table = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
        assert header[0] == "time_s"
        return header[1:], table[:, 0], table[:, 1:]
    if fmt == "rosbag":
        ((_, _, message),) = bag_messages(path)["/joint_trajectory"]
        times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in message.points])
        return list(message.joint_names), times, np.array([p.positions for p in message.points])
    doc = yaml.safe_load(path.read_text())
    if fmt == "ros-goal":
        assert doc["path_tolerance"] == [] and doc["goal_tolerance"] == []
        assert doc["goal_time_tolerance"] == {"sec": 0, "nanosec": 0}
        doc = doc["trajectory"]
    names = doc["joint_names"]
    times = np.array([p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in doc["points"]])
    assert all(len(p["velocities"]) == len(names) for p in doc["points"])
    assert isinstance(doc["header"]["stamp"]["sec"], int)
    return names, times, np.array([p["positions"] for p in doc["points"]])


def check_grid_file(robot: Robot, fmt: str, path: Path) -> None:
    names, times, angles = grid_table(fmt, path)
    period = robot.config.control_period_s
    assert np.allclose(times / period, np.round(times / period), atol=1e-6)
    for i, name in enumerate(names):
        assert_keys_ok(robot, name, times, angles[:, i], period)
    for c in robot.config.coupled:
        assert np.array_equal(angles[:, names.index(c.name)], angles[:, names.index(c.source)])


def check_file(robot: Robot, fmt: str, path: Path, result, song: str | None = META["song_file"]) -> None:
    if fmt == "naoqi":
        check_naoqi_file(robot, path)
    elif fmt == "choregraphe":
        check_xar_file(robot, path, song)
    elif fmt == "op2":
        check_op2_file(robot, path, result.details["start_page"], result.plan.dense.duration_s)
    elif fmt in ("csv", "ros", "ros-goal", "rosbag"):
        check_grid_file(robot, fmt, path)
    else:
        back = Trajectory.load(path)
        assert check_safe(robot, back) == []


def check_round_trip(robot: Robot, fmt: str, path: Path, result) -> Trajectory:
    back = read_dance(path, robot)
    played = result.played
    assert back.joint_names == robot.joint_names
    assert np.allclose(back.times, played.times, atol=1e-9, rtol=0)
    assert np.max(np.abs(back.angles - played.angles)) < 1e-7
    limit = op2fmt.move_speed_limit(robot) if fmt == "op2" else None
    assert check_safe(robot, back, acceleration=fmt == "choreo", velocity_limit=limit) == []
    return back


# --- property tests: every format, every kind of generator output -----------------------------------
@SETTINGS
@given(fmt=st.sampled_from(NAO_FORMATS), kind=st.sampled_from(KINDS), frames=st.integers(1, 300),
       seed=st.integers(0, 2**32 - 1), scale=st.floats(0.0, 2.0))
def test_nao_exports_are_safe_and_round_trip(nao: Robot, fmt: str, kind: str, frames: int, seed: int,
                                             scale: float) -> None:
    dense = make_safe(nao, raw_output(nao, kind, frames, seed, scale))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"dance{ext(fmt)}"
        result = write_dance(path, nao, dense, metadata=META)
        assert result.format == fmt and path.is_file()
        check_file(nao, fmt, path, result)
        check_round_trip(nao, fmt, path, result)


@SETTINGS
@given(fmt=st.sampled_from(OP2_FORMATS), kind=st.sampled_from(KINDS), frames=st.integers(1, 300),
       seed=st.integers(0, 2**32 - 1), scale=st.floats(0.0, 2.0))
def test_op2_exports_are_safe_and_round_trip(op2: Robot, fmt: str, kind: str, frames: int, seed: int,
                                             scale: float) -> None:
    dense = make_safe(op2, raw_output(op2, kind, frames, seed, scale))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"dance{ext(fmt)}"
        result = write_dance(path, op2, dense, metadata=META)
        check_file(op2, fmt, path, result)
        check_round_trip(op2, fmt, path, result)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), amplitude=st.floats(0.0, 0.4), frequency=st.floats(0.1, 1.5))
def test_fit_error_within_tolerance_on_smooth_dances(nao: Robot, seed: int, amplitude: float,
                                                     frequency: float) -> None:
    dense = smooth_dance(nao, 8.0, seed, amplitude, frequency)
    for fmt in ("naoqi", "choregraphe"):
        plan = plan_export(nao, dense, fmt)
        assert plan.fit_error_rad <= DEFAULT_TOLERANCE_RAD + 2e-5, fmt
        assert fit_error(plan.details.get("linear_keyframes", plan.keyframes), dense) <= DEFAULT_TOLERANCE_RAD + 2e-5
    # the 20 ms grid of CSV/ROS: linear resampling errs at most a_max h^2 / 8 (~0.11 deg for NAO)
    bound = acceleration_limit(nao).max() * nao.config.control_period_s ** 2 / 8
    assert plan_export(nao, dense, "csv").fit_error_rad <= bound + 1e-9


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), amplitude=st.floats(0.0, 0.15), frequency=st.floats(0.05, 0.4))
def test_op2_fit_error_within_tolerance_on_slow_smooth_dances(op2: Robot, seed: int, amplitude: float,
                                                              frequency: float) -> None:
    """Slow moves (<= 0.4 rad/s): the 3-tick hold before each OP2 move costs under 0.5 deg."""
    dense = smooth_dance(op2, 8.0, seed, amplitude, frequency)
    plan = plan_export(op2, dense, "op2")
    assert plan.fit_error_rad <= DEFAULT_TOLERANCE_RAD + 2e-3  # + quantisation (0.0015 rad)


def _split_by_split(dense: Trajectory, period_s: float, tol: float, min_gap: int, max_gap: int | None,
                    shared: bool) -> list[np.ndarray]:
    """Douglas-Peucker one segment at a time, as its definition reads: the key times per joint."""
    grid = key_grid(dense.duration_s, period_s)
    values = dense.sample(grid)
    t, v = dense.times, dense.angles
    groups = [list(range(v.shape[1]))] if shared else [[j] for j in range(v.shape[1])]
    out = [None] * v.shape[1]
    for cols in groups:
        keep = {0, grid.size - 1}

        def split(i: int, j: int) -> None:
            if j - i < 2 * min_gap:
                return
            if max_gap is not None and j - i > max_gap:
                k = i + (j - i) // 2
            else:
                inside = (t > grid[i]) & (t < grid[j])
                if not inside.any():
                    return
                w = ((t[inside] - grid[i]) / (grid[j] - grid[i]))[:, None]
                err = np.abs(v[inside][:, cols] - (values[i, cols] * (1 - w) + values[j, cols] * w)).max(axis=1)
                if err.max() <= tol:
                    return
                k = min(max(int(np.rint((t[inside][np.argmax(err)] - grid[0]) / period_s)), i + min_gap), j - min_gap)
            keep.add(k)
            split(i, k)
            split(k, j)

        split(0, grid.size - 1)
        for c in cols:
            out[c] = grid[sorted(keep)]
    return out


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(2, 400), joints=st.integers(1, 4),
       period=st.sampled_from([0.01, 0.02, 0.04]), tol=st.sampled_from([1e-3, 1e-2, 5e-2]),
       min_gap=st.integers(1, 3), max_gap=st.sampled_from([None, 8, 30]), shared=st.booleans())
def test_key_fitting_matches_segment_by_segment_douglas_peucker(seed: int, frames: int, joints: int, period: float,
                                                                tol: float, min_gap: int, max_gap: int | None,
                                                                shared: bool) -> None:
    """The fitter tests every open segment of every joint at once; the keys are those of the recursion."""
    angles = np.cumsum(np.random.default_rng(seed).normal(0.0, 0.05, (frames, joints)), axis=0)
    dense = Trajectory.from_fps([f"j{i}" for i in range(joints)], angles)
    max_gap = None if max_gap is None else max(max_gap, 2 * min_gap)
    keys = fit_keyframes(dense, angles[0], period_s=period, tolerance_rad=tol, min_gap_s=min_gap * period,
                         max_gap_s=None if max_gap is None else max_gap * period, shared_times=shared)
    expected = _split_by_split(dense, period, tol, min_gap, max_gap, shared)
    for got, want in zip(keys.times, expected):
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_keys_are_sparse_and_fit_a_long_dance(nao: Robot, op2: Robot) -> None:
    dense = smooth_dance(nao, 60.0, 3, 0.4, 1.0)
    plan = plan_export(nao, dense, "naoqi")
    keys_per_joint_per_s = plan.key_count / nao.dof / dense.duration_s
    assert keys_per_joint_per_s < 25  # well below one key per 20 ms cycle (50 per s)
    assert plan.fit_error_rad <= DEFAULT_TOLERANCE_RAD + 2e-5
    plan = plan_export(op2, smooth_dance(op2, 60.0, 3, 0.4, 1.0), "op2")
    assert plan.details["pages"][0] == 100 and len(plan.details["pages"]) <= 156
    assert plan.fit_error_rad < math.radians(2.5)  # fast sines: the hold before each move lags


# --- behaviour -------------------------------------------------------------------------------------
def test_never_overwrites_without_force(nao: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(nao, 2.0, 1, 0.2, 0.5)
    for fmt in NAO_FORMATS:
        path = tmp_path / f"d{ext(fmt)}"
        path.write_text("keep me")
        with pytest.raises(OutputExistsError):
            write_dance(path, nao, dense)
        assert path.read_text() == "keep me"
        write_dance(path, nao, dense, force=True)
        assert path.read_bytes() != b"keep me"


def test_a_ctrl_c_as_the_temporary_file_is_made_leaves_nothing(tmp_path: Path, monkeypatch) -> None:
    """A real SIGINT the instant ``mkstemp`` has made the temporary file (before the write began):
    the interrupt still comes, and no temporary file is left beside the output."""
    import signal

    from choreo import fileio

    made = tempfile.mkstemp

    def interrupted(*args, **kwargs):
        result = made(*args, **kwargs)
        signal.raise_signal(signal.SIGINT)  # Python's handler raises KeyboardInterrupt when it runs
        return result

    monkeypatch.setattr(fileio.tempfile, "mkstemp", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fileio.write_bytes_atomic(tmp_path / "dance.json", b"{}")
    assert list(tmp_path.iterdir()) == []


def test_refuses_unsafe_dance_and_writes_nothing(nao: Robot, op2: Robot, tmp_path: Path) -> None:
    for robot, formats in ((nao, NAO_FORMATS), (op2, OP2_FORMATS)):
        raw = Trajectory.from_fps(robot.joint_names, raw_output(robot, "noise", 200, 1, 1.5))
        for fmt in formats:
            path = tmp_path / f"{robot.name}{ext(fmt)}"
            with pytest.raises(SafetyError):
                write_dance(path, robot, raw)
            assert not path.exists()
            assert list(tmp_path.iterdir()) == []


def test_format_choice(nao: Robot, tmp_path: Path) -> None:
    assert format_for(Path("a.JSON")) == "naoqi" and format_for(Path("a.yml")) == "ros"
    assert format_for(Path("a.goal.yaml")) == "ros-goal" and format_for(Path("a.Goal.YAML")) == "ros-goal"
    assert format_for(Path("goal.yaml")) == "ros" and format_for(Path("a.MCAP")) == "rosbag"
    assert format_for(Path("a.txt"), "mcap") == "rosbag" and format_for(Path("a.yaml"), "goal") == "ros-goal"
    assert format_for(Path("a.txt"), "xar") == "choregraphe"
    with pytest.raises(ChoreoError, match="supported: naoqi"):
        format_for(Path("dance.mp4"))
    with pytest.raises(ExportError, match="unknown format"):
        format_for(Path("a.json"), "bvh")
    dense = smooth_dance(nao, 2.0, 1, 0.2, 0.5)
    result = write_dance(tmp_path / "dance.txt", nao, dense, format="csv")
    assert result.format == "csv"
    assert read_dance(tmp_path / "dance.txt", nao, format="csv").frames == result.played.frames
    with pytest.raises(TrajectoryError):
        read_dance(tmp_path / "dance.txt", nao)


def test_the_format_table_names_each_format_once_and_every_entry_round_trips(nao: Robot, op2: Robot,
                                                                             tmp_path: Path) -> None:
    """choreo.export.formats.TABLE: names, aliases and extensions unique; every entry plans, writes and
    reads back by its name alone (a neutral extension), the robot taken from the file where it needs one."""
    names = [alias for entry in TABLE for alias in (entry.name, *entry.aliases)]
    extensions = [x for entry in TABLE for x in entry.extensions]
    assert len(set(names)) == len(names) and len(set(extensions)) == len(extensions)
    assert all(x.startswith(".") and x == x.lower() for x in extensions)
    assert FORMATS == {entry.name: entry.extensions for entry in TABLE}
    assert set(NAO_FORMATS) | set(OP2_FORMATS) | set(OWN_TESTS) == set(FORMATS)  # the tests reach every entry
    for entry in TABLE:
        assert all(format_for(Path(f"d{x.upper()}")) == entry.name for x in entry.extensions)
        assert all(format_for(Path("d.txt"), alias) == entry.name for alias in (entry.name, *entry.aliases))
        robot = op2 if entry.name == "op2" else nao
        plan = plan_export(robot, smooth_dance(robot, 2.0, 1, 0.2, 0.5), entry.name)
        path = tmp_path / f"{entry.name}.dance"
        if entry.name in NAMED_BY_EXTENSION:  # refused under a neutral name; read back by its name alone
            with pytest.raises(ExportError, match=f"give a name ending in {NAMED_BY_EXTENSION[entry.name]}"):
                write_dance(path, robot, plan, format=entry.name)
            assert not path.exists()
            path = tmp_path / f"{entry.name}.dance{NAMED_BY_EXTENSION[entry.name]}"
        result = write_dance(path, robot, plan, format=entry.name, metadata=META)
        assert result.format == entry.name and result.plan is plan
        back = read_dance(path, None, format=entry.name)
        assert back.joint_names == robot.joint_names and back.metadata["robot"] == robot.name, entry.name
        assert np.allclose(back.times, plan.played.times, atol=1e-9, rtol=0), entry.name
        assert np.max(np.abs(back.angles - plan.played.angles)) < 1e-7, entry.name


def test_metadata_is_stored_in_every_format(nao: Robot, op2: Robot, tmp_path: Path) -> None:
    for robot, formats in ((nao, NAO_FORMATS), (op2, OP2_FORMATS)):
        dense = smooth_dance(robot, 2.0, 1, 0.2, 0.5)
        for fmt in formats:
            path = tmp_path / f"{robot.name}{ext(fmt)}"
            write_dance(path, robot, dense, metadata=META)
            meta = read_dance(path, robot).metadata
            for key, value in META.items():
                assert meta[key] == value, (fmt, key)
            assert meta["robot"] == robot.name and meta["choreo_version"]
            assert "fit_error_deg" in meta and "safety" in meta


def test_plan_is_bound_to_its_format_and_robot(nao: Robot, op2: Robot, tmp_path: Path) -> None:
    plan = plan_export(nao, smooth_dance(nao, 2.0, 1, 0.2, 0.5), "naoqi")
    with pytest.raises(ExportError):
        write_dance(tmp_path / "d.xar", nao, plan)
    with pytest.raises(ExportError):
        write_dance(tmp_path / "d.json", op2, plan)
    assert not list(tmp_path.iterdir())


def test_read_dance_without_robot_uses_the_file(nao: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(nao, 2.0, 1, 0.2, 0.5)
    for fmt in ("naoqi", "choregraphe", "csv", "ros", "ros-goal", "rosbag"):
        path = tmp_path / f"d{ext(fmt)}"
        result = write_dance(path, nao, dense)
        assert np.allclose(read_dance(path).angles, result.played.angles, atol=1e-7)


def test_naoqi_linear_variant(nao: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(nao, 4.0, 2, 0.3, 1.0)
    path = tmp_path / "d.json"
    plan = plan_export(nao, dense, "naoqi")
    write_dance(path, nao, plan)
    linear = read_naoqi(path, nao, variant="linear")
    expected = keyframes_to_trajectory(plan.details["linear_keyframes"])
    assert np.allclose(linear.angles, expected.angles, atol=1e-9)
    assert check_safe(nao, linear, acceleration=False) == []


def test_choregraphe_without_song_and_foreign_file(nao: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(nao, 2.0, 1, 0.2, 0.5)
    path = tmp_path / "plain.xar"
    write_dance(path, nao, dense, metadata={"seed": 1})
    check_xar_file(nao, path, song=None)
    # a hand-written timeline without tangents, with a hand curve and a missing joint
    foreign = tmp_path / "foreign.xar"
    foreign.write_text(
        '<?xml version="1.0" encoding="UTF-8" ?>\n'
        '<ChoregrapheProject xmlns="http://www.ald.softbankrobotics.com/schema/choregraphe/project.xsd" xar_version="3">'
        '<Box name="root" id="-1"><Timeline enable="1" fps="25" start_frame="1" end_frame="76" size="76">'
        '<ActuatorList model=""><ActuatorCurve name="value" actuator="HeadYaw" mute="0" unit="0">'
        '<Key frame="26" value="10" /><Key frame="51" value="-10" /><Key frame="76" value="0" /></ActuatorCurve>'
        '<ActuatorCurve name="value" actuator="LHand" mute="0" unit="1"><Key frame="26" value="0.5" /></ActuatorCurve>'
        '</ActuatorList></Timeline></Box></ChoregrapheProject>\n')
    back = read_dance(foreign, nao)
    j = nao.joint_names.index("HeadYaw")
    for t, deg in ((1.0, 10.0), (2.0, -10.0), (3.0, 0.0)):
        assert back.angles[np.argmin(np.abs(back.times - t)), j] == pytest.approx(math.radians(deg), abs=1e-9)
    assert np.all(back.angles[:, j] <= math.radians(10) + 1e-9)  # no overshoot between keys
    assert back.metadata["ignored_joints"] == ["LHand"]
    k = nao.joint_names.index("LKneePitch")
    assert np.allclose(back.angles[:, k], nao.stand_pose[k])


def test_op2_start_page_sidecar_and_reader(op2: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(op2, 6.0, 4, 0.3, 0.8)
    path = tmp_path / "motion_4096.bin"
    result = write_dance(path, op2, dense, start_page=150, metadata=META)
    assert result.details["start_page"] == 150 and result.extra_paths[0].name == "motion_4096.bin.json"
    sidecar = json.loads(result.extra_paths[0].read_text())
    assert sidecar["start_page"] == 150 and sidecar["choreo"]["seed"] == 11
    check_op2_file(op2, path, 150, dense.duration_s)
    with_sidecar = read_dance(path, op2)
    result.extra_paths[0].unlink()  # without the sidecar the reader finds the first choreo page
    without = read_dance(path, op2)
    assert np.array_equal(with_sidecar.angles, without.angles)
    assert op2fmt.read_op2(path, op2, start_page=150).frames == without.frames
    with pytest.raises(TrajectoryError, match="empty"):
        op2fmt.read_op2(path, op2, start_page=20)


def test_op2_keeps_base_pages(op2: Robot, tmp_path: Path) -> None:
    servos = op2fmt.ServoMap.for_robot(op2)
    position = np.full(31, op2fmt.INVALID)
    position[servos.ids] = servos.to_values(op2.stand_pose)
    pages = [op2fmt.build_page()] + [op2fmt.build_page(f"stock{i}", [(position, 0, 50)]) for i in range(1, 92)]
    pages += [op2fmt.build_page() for _ in range(92, 256)]
    base = tmp_path / "base.bin"
    base.write_bytes(b"\0" * 512 + b"".join(pages[1:]))  # page 0 all zeros, as in the stock file
    dense = smooth_dance(op2, 3.0, 1, 0.2, 0.5)
    out = tmp_path / "merged.bin"
    write_dance(out, op2, dense, base=base)
    data = out.read_bytes()
    assert data[512:92 * 512] == base.read_bytes()[512:92 * 512]  # pages 1-91 byte for byte
    assert all(sum(data[i * 512:(i + 1) * 512]) & 0xFF == 0xFF for i in range(256))
    clash = tmp_path / "clash.bin"
    with pytest.raises(ExportError, match="page 50"):
        write_dance(clash, op2, dense, base=base, start_page=50)
    assert not clash.exists()


def test_op2_too_long_and_missing_ids(op2: Robot, tmp_path: Path) -> None:
    dense = smooth_dance(op2, 30.0, 1, 0.3, 1.0)
    with pytest.raises(ExportError, match="OP2 steps"):
        plan_export(op2, dense, "op2", start_page=255)  # 7 steps cannot hold 30 s (<= 2 s per step)
    data = {"name": "bot", "mjcf": "x.xml", "control_period_s": 0.008, "timestep_s": 0.004,
            "joints": [{"name": "knee", "lower": -1, "upper": 1, "velocity": 2, "effort": 1}]}
    bot = Robot(parse_config(data, tmp_path))
    with pytest.raises(ExportError, match="servo ID"):
        plan_export(bot, make_safe(bot, np.zeros((50, 1))), "op2")


def test_op2_step_playback_model(op2: Robot) -> None:
    """Two steps: hold 2 ticks then move; then hold 3 ticks then move (Action::Process sections)."""
    ticks = np.array([10, 25])
    values = np.tile(op2fmt.ServoMap.for_robot(op2).to_values(op2.stand_pose), (2, 1))
    values[0, 0] += 100
    servos = op2fmt.ServoMap.for_robot(op2)
    keys = op2fmt.op2_keyframes(op2, ticks, values, servos, op2.stand_pose)
    q = evaluate_keyframes(keys, np.array([0.0, 0.016, 0.048, 0.080, 0.104, 0.144, 0.200]) )[:, 0]
    start, peak = servos.to_angles(values[1, 0]), servos.to_angles(values[0, 0])
    assert q[0] == pytest.approx(start) and q[1] == pytest.approx(start)          # held 2 ticks
    assert q[2] == pytest.approx(start + (peak - start) * 4 / 8)                  # linear over 8 ticks
    assert q[3] == pytest.approx(peak) and q[4] == pytest.approx(peak)            # held 3 ticks
    assert q[5] == pytest.approx(peak + (start - peak) * 5 / 12)
    assert q[6] == pytest.approx(start)


def test_bezier_playback_matches_hermite_and_general_handles() -> None:
    t = np.array([0.2, 0.5, 1.1])
    q = np.array([0.1, 0.4, -0.2])
    m = np.array([0.0, 0.3, 0.0])
    gaps = np.diff(t)
    h = np.zeros((3, 2, 2))
    h[:-1, 1] = np.column_stack([gaps / 3, m[:-1] * gaps / 3])
    h[1:, 0] = np.column_stack([-gaps / 3, -m[1:] * gaps / 3])
    keys = Keyframes(("j",), (t,), (q,), "bezier", np.array([0.1]), 0.02, handles=(h,))
    x = np.linspace(0.2, 1.1, 91)
    expected = CubicHermiteSpline(t, q, m)(x)
    assert np.allclose(evaluate_keyframes(keys, x)[:, 0], expected, atol=1e-12)
    # handles away from the thirds: the curve still passes the keys and stays monotone in time
    h2 = h.copy()
    h2[0, 1, 0] = 0.05
    h2[1, 0, 0] = -0.25
    keys2 = Keyframes(("j",), (t,), (q,), "bezier", np.array([0.1]), 0.02, handles=(h2,))
    y = evaluate_keyframes(keys2, np.concatenate([t, [0.35]]))[:, 0]
    assert np.allclose(y[:3], q, atol=1e-9) and 0.1 < y[3] < 0.4


def test_exported_stand_dance_is_simulated_without_a_fall(nao: Robot, tmp_path: Path) -> None:
    """choreo simulate FILE: each format's played motion runs in MuJoCo; standing still does not fall."""
    from choreo.motion.simulation import simulate

    dense = make_safe(nao, np.tile(nao.stand_pose, (100, 1)))
    for fmt in ("naoqi", "choregraphe"):
        path = tmp_path / f"stand{ext(fmt)}"
        write_dance(path, nao, dense)
        result = simulate(nao, read_dance(path, nao))
        assert not result.fell, (fmt, result.fall_reason)
        assert result.completion_ratio == 1.0
