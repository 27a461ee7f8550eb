"""``choreo play`` against stand-in NAOqi services in a real qi session on loopback.

No mock of qi: the test process runs a standalone qi session (its own service directory on
127.0.0.1) that serves plain Python stand-ins for ALMotion, ALRobotPosture, ALAutonomousLife,
ALAudioPlayer and ALMemory. They record every call in one log and answer with the real NAO's
body names and limits (robots/nao/robot.toml). choreo connects to it over TCP as it would to a
robot. The dance is a real NAOqi .json written by choreo's exporter.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

qi = pytest.importorskip("qi")

from choreo.cli.main import main  # noqa: E402
from choreo.errors import PlaybackError  # noqa: E402
from choreo.export.naoqi import write_naoqi  # noqa: E402
from choreo.play import JointLimit, check_dance, load_naoqi_dance, play_dance  # noqa: E402
from choreo.robot import load_robot  # noqa: E402
from choreo.safety import make_safe  # noqa: E402
from choreo.trajectory import Trajectory  # noqa: E402

from conftest import run_cli  # noqa: E402

qi.logging.setLevel(qi.logging.ERROR)

#: NAOqi's "Body" order on NAO V6 (26 names, hands included).
BODY_NAMES = ["HeadYaw", "HeadPitch", "LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw",
              "LHand", "LHipYawPitch", "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll",
              "RHipYawPitch", "RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll", "RShoulderPitch",
              "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw", "RHand"]
#: Joints choreo's NAO model leaves out: [min, max, maxVelocity, maxTorque] from robot-formats.md 2.1 (URDF).
EXTRA_LIMITS = {"LWristYaw": [-1.8239, 1.8239, 24.623, 0.407], "RWristYaw": [-1.8239, 1.8239, 24.623, 0.407],
                "LHand": [0.0, 1.0, 8.33, 0.292], "RHand": [0.0, 1.0, 8.33, 0.292]}
MOTION_CALLS = {"ALAutonomousLife.setState", "ALMotion.wakeUp", "ALRobotPosture.goToPosture",
                "ALMotion.setBreathEnabled", "ALMotion.angleInterpolationWithSpeed",
                "ALMotion.angleInterpolationBezier", "ALMotion.angleInterpolation", "ALMotion.rest",
                "ALMotion.killAll", "ALAudioPlayer.play"}


def nao_limits() -> dict[str, list[float]]:
    """The real NAO's getLimits rows from choreo's robot.toml (top speed = [velocity_max])."""
    robot = load_robot("nao")
    top = robot.config.extra["velocity_max"]
    rows = {n: [float(lo), float(hi), float(top[n]), float(tau)]
            for n, lo, hi, tau in zip(robot.joint_names, robot.lower, robot.upper, robot.effort_limit)}
    rows["RHipYawPitch"] = list(rows["LHipYawPitch"])
    rows.update({n: list(v) for n, v in EXTRA_LIMITS.items()})
    return rows


def stand_init() -> dict[str, float]:
    robot = load_robot("nao")
    pose = {n: 0.0 for n in BODY_NAMES}
    pose.update({n: float(q) for n, q in zip(robot.joint_names, robot.stand_pose)})
    return pose


# --- stand-in NAOqi services -----------------------------------------------------------------------
class CallLog:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple]] = []
        self._lock = threading.Lock()

    def __call__(self, name: str, *args) -> None:
        with self._lock:
            self.calls.append((name, args))

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def index(self, name: str, *args, start: int = 0) -> int:
        for i, (n, a) in enumerate(self.calls[start:], start):
            if n == name and a[:len(args)] == args:
                return i
        raise AssertionError(f"{name}{args} not called after #{start}: {self.names()}")

    def moved(self) -> list[str]:
        return [n for n in self.names() if n in MOTION_CALLS]


class Subscriber:
    def __init__(self) -> None:
        self.signal = qi.Signal()


@qi.multiThreaded()
class Memory:
    def __init__(self, log: CallLog) -> None:
        self.log, self.subscribers = log, {}

    def subscriber(self, key):
        self.log("ALMemory.subscriber", key)
        sub = Subscriber()
        self.subscribers.setdefault(key, []).append(sub)
        return sub

    def raise_event(self, key: str, value) -> None:
        for sub in self.subscribers.get(key, []):
            sub.signal(value)


@qi.multiThreaded()
class Motion:
    """ALMotion: keeps the commanded angles; the dance call lasts its duration or until killAll."""

    def __init__(self, log: CallLog, memory: Memory, body_names: list[str], limits: dict[str, list[float]]) -> None:
        self.log, self.memory, self.body_names, self.limits = log, memory, body_names, limits
        self.angles = {n: 0.0 for n in BODY_NAMES}
        self.awake = False
        self.killed = threading.Event()
        self.fall_after_s: float | None = None
        self.fail_dance: str | None = None

    def getBodyNames(self, name):
        self.log("ALMotion.getBodyNames", name)
        return list(self.body_names)

    def getLimits(self, name):
        self.log("ALMotion.getLimits", name)
        if name not in self.limits:
            raise RuntimeError(f"ALMotion.getLimits: unknown joint {name}")
        return [list(self.limits[name])]

    def robotIsWakeUp(self):
        return self.awake

    def getFallManagerEnabled(self):
        return True

    def wakeUp(self):
        self.log("ALMotion.wakeUp")
        self.awake = True

    def rest(self):
        self.log("ALMotion.rest")
        self.awake = False

    def setBreathEnabled(self, chain, enabled):
        self.log("ALMotion.setBreathEnabled", chain, enabled)

    def getAngles(self, names, use_sensors):
        return [self.angles[n] for n in names]

    def angleInterpolationWithSpeed(self, names, targets, fraction):
        self.log("ALMotion.angleInterpolationWithSpeed", names, targets, fraction)
        self.angles.update(zip(names, targets))

    def angleInterpolationBezier(self, names, times, points):
        self.log("ALMotion.angleInterpolationBezier", names, times, points)
        if self.fail_dance:
            raise RuntimeError(self.fail_dance)
        duration = max(t[-1] for t in times)
        if self.fall_after_s is not None:
            time.sleep(self.fall_after_s)
            self.memory.raise_event("robotHasFallen", 1)
            self.killed.wait(10.0)  # the fall manager and killAll end the task
            return
        if not self.killed.wait(duration):
            self.angles.update({n: row[-1][0] for n, row in zip(names, points)})

    def killAll(self):
        self.log("ALMotion.killAll")
        self.killed.set()


@qi.multiThreaded()
class Posture:
    def __init__(self, log: CallLog, motion: Motion, stand: dict[str, float]) -> None:
        self.log, self.motion, self.stand = log, motion, stand

    def goToPosture(self, name, speed):
        self.log("ALRobotPosture.goToPosture", name, speed)
        self.motion.angles.update(self.stand)
        return True

    def getPostureFamily(self):
        return "Crouching"


class Life:
    def __init__(self, log: CallLog) -> None:
        self.log, self.state = log, "solitary"

    def getState(self):
        return self.state

    def setState(self, state):
        self.log("ALAutonomousLife.setState", state)
        self.state = state


@qi.multiThreaded()
class AudioPlayer:
    def __init__(self, log: CallLog, files: set[str]) -> None:
        self.log, self.files, self.loaded = log, files, {}
        self.stopped = threading.Event()

    def loadFile(self, path):
        self.log("ALAudioPlayer.loadFile", path)
        if path not in self.files:
            raise RuntimeError(f"ALAudioPlayer::loadFile: file not found: {path}")
        self.loaded[len(self.loaded) + 1] = path
        return len(self.loaded)

    def play(self, file_id):
        self.log("ALAudioPlayer.play", file_id)
        self.stopped.wait(2.0)

    def stopAll(self):
        self.log("ALAudioPlayer.stopAll")
        self.stopped.set()

    def unloadFile(self, file_id):
        self.log("ALAudioPlayer.unloadFile", file_id)
        self.loaded.pop(file_id, None)


class StandInNao:
    """A qi service directory on loopback serving the stand-ins; ``url`` to connect to."""

    SONG = "/home/nao/song.wav"

    def __init__(self, body_names: list[str] | None = None, limits: dict[str, list[float]] | None = None,
                 stand: dict[str, float] | None = None) -> None:
        self.log = CallLog()
        self.memory = Memory(self.log)
        self.motion = Motion(self.log, self.memory, body_names or BODY_NAMES, limits or nao_limits())
        self.posture = Posture(self.log, self.motion, stand or stand_init())
        self.life = Life(self.log)
        self.audio = AudioPlayer(self.log, {self.SONG})
        self.session = qi.Session()
        self.session.listenStandalone("tcp://127.0.0.1:0")
        for name, obj in (("ALMemory", self.memory), ("ALMotion", self.motion), ("ALRobotPosture", self.posture),
                          ("ALAutonomousLife", self.life), ("ALAudioPlayer", self.audio)):
            self.session.registerService(name, obj)
        self.url = self.session.endpoints()[0]

    def close(self) -> None:
        self.motion.killed.set()
        self.audio.stopped.set()
        self.session.close()


@pytest.fixture
def nao():
    made: list[StandInNao] = []

    def make(**kwargs) -> StandInNao:
        made.append(StandInNao(**kwargs))
        return made[-1]

    yield make
    for robot in made:
        robot.close()


@pytest.fixture(scope="module")
def dance_file(tmp_path_factory) -> Path:
    """A short NAOqi .json exported by choreo: head and left arm swing, about 1.4 s."""
    robot = load_robot("nao")
    t = np.arange(40) / 100.0
    angles = np.repeat(robot.stand_pose[None], t.size, axis=0)
    angles[:, robot.joint_names.index("HeadYaw")] += 0.3 * np.sin(2 * np.pi * t / 0.4)
    angles[:, robot.joint_names.index("LShoulderPitch")] -= 0.4 * np.sin(np.pi * t / 0.4)
    safe = make_safe(robot, Trajectory.from_fps(robot.joint_names, angles, 100))
    path = tmp_path_factory.mktemp("play") / "dance.json"
    write_naoqi(path, robot, safe)
    return path


def bezier_block(path: Path) -> dict:
    return json.loads(path.read_text())["angleInterpolationBezier"]


# --- tests ----------------------------------------------------------------------------------------------
def test_plays_in_the_safe_order_with_the_files_keys(nao, dance_file):
    robot = nao()
    steps: list[str] = []
    result = play_dance(dance_file, robot.url, audio=StandInNao.SONG, on_step=steps.append)
    assert result.played and not result.fell
    log = robot.log
    life = log.index("ALAutonomousLife.setState", "disabled")
    wake = log.index("ALMotion.wakeUp", start=life)
    stand = log.index("ALRobotPosture.goToPosture", "StandInit", 0.5, start=wake)
    breath = log.index("ALMotion.setBreathEnabled", "Body", False, start=stand)
    song = log.index("ALAudioPlayer.play", 1, start=breath)
    move = log.index("ALMotion.angleInterpolationBezier", start=song)
    stand_again = log.index("ALRobotPosture.goToPosture", "StandInit", start=move + 1)
    log.index("ALMotion.rest", start=stand_again)
    assert "ALMotion.killAll" not in log.names()
    assert "ALMotion.angleInterpolationWithSpeed" not in log.names()  # StandInit == the first keys
    # every check ran before the first motion call
    assert max(i for i, n in enumerate(log.names()) if n == "ALMotion.getLimits") < life
    assert log.index("ALAudioPlayer.loadFile", StandInNao.SONG) < life
    block = bezier_block(dance_file)
    names, times, points = log.calls[move][1]
    assert list(names) == block["names"] and "RHipYawPitch" in names
    assert [list(t) for t in times] == block["times"]
    assert json.loads(json.dumps(points)) == block["controlPoints"]
    assert {c.name for c in result.checks} >= {"joints", "angles", "speeds", "audio"}
    assert all(c.ok for c in result.checks)
    assert result.duration_s >= result.planned_s - 0.05  # the stand-in plays the whole dance
    assert robot.motion.awake is False and any("rest" in s for s in steps)
    assert {"ALMemory.subscriber"} <= set(log.names())


@pytest.mark.parametrize("case", ["missing_joint", "angle_limit", "speed_limit", "audio_missing"])
def test_a_robot_that_cannot_play_it_refuses_before_moving(nao, dance_file, case):
    limits = nao_limits()
    body = list(BODY_NAMES)
    keys = load_naoqi_dance(dance_file)
    peak = float(keys.angles[keys.names.index("LShoulderPitch")].max())
    audio = None
    if case == "missing_joint":
        body.remove("LAnkleRoll")
        expected = "LAnkleRoll"
    elif case == "angle_limit":
        limits["LShoulderPitch"][1] = peak - 0.05
        expected = "LShoulderPitch: key"
    elif case == "speed_limit":
        limits["HeadYaw"][2] = 0.05
        expected = "HeadYaw: "
    else:
        audio = "/home/nao/other.wav"
        expected = "scp"
    robot = nao(body_names=body, limits=limits)
    with pytest.raises(PlaybackError, match=expected) as info:
        play_dance(dance_file, robot.url, audio=audio)
    assert "nothing moved" in str(info.value)
    assert robot.log.moved() == []
    if case == "speed_limit":
        assert "rad/s" in str(info.value)


def test_a_fall_stops_the_dance_and_rests_the_robot(nao, dance_file):
    robot = nao()
    robot.motion.fall_after_s = 0.1
    result = play_dance(dance_file, robot.url, audio=StandInNao.SONG)
    assert result.fell and not result.played
    assert result.fall_event == "robotHasFallen"
    assert 0.05 < result.fall_time_s < result.planned_s
    log = robot.log
    move = log.index("ALMotion.angleInterpolationBezier")
    kill = log.index("ALMotion.killAll", start=move)
    log.index("ALAudioPlayer.stopAll", start=move)
    log.index("ALMotion.rest", start=kill)
    # no attempt to stand a fallen robot up: StandInit only before the dance
    assert [i for i, n in enumerate(log.names()) if n == "ALRobotPosture.goToPosture"] < [move]


def test_a_fall_through_the_cli_exits_3_with_a_json_result(nao, dance_file, capsys):
    robot = nao()
    robot.motion.fall_after_s = 0.1
    host, port = robot.url.removeprefix("tcp://").rsplit(":", 1)
    code = main(["play", str(dance_file), "--ip", host, "--port", port, "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 3
    assert out["fell"] is True and out["played"] is False and out["fall_event"] == "robotHasFallen"
    assert "ALMotion.rest" in robot.log.names()


def test_dry_run_checks_everything_and_moves_nothing(nao, dance_file, capsys):
    robot = nao()
    host, port = robot.url.removeprefix("tcp://").rsplit(":", 1)
    code = main(["play", str(dance_file), "--ip", host, "--port", port, "--audio", StandInNao.SONG,
                 "--dry-run", "--json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert code == 0
    assert out["dry_run"] is True and out["played"] is False and out["fell"] is False
    assert {c["name"] for c in out["checks"]} >= {"joints", "angles", "speeds", "audio"}
    assert any("angleInterpolationBezier" in step for step in out["plan"])
    assert out["robot_state"]["autonomous_life"] == "solitary"
    assert robot.log.moved() == []
    assert "ALMotion.getLimits" in robot.log.names()
    robot.log.index("ALAudioPlayer.unloadFile", 1)  # the dry run leaves nothing loaded
    assert "nothing moved" in captured.err


def test_a_standinit_away_from_the_first_keys_gets_a_slow_transition(nao, dance_file):
    stand = stand_init()
    stand["LShoulderPitch"] += 0.3
    robot = nao(stand=stand)
    result = play_dance(dance_file, robot.url)
    assert result.played
    log = robot.log
    stand_at = log.index("ALRobotPosture.goToPosture", "StandInit")
    move_at = log.index("ALMotion.angleInterpolationWithSpeed", start=stand_at)
    assert move_at < log.index("ALMotion.angleInterpolationBezier")
    names, targets, fraction = log.calls[move_at][1]
    dance = load_naoqi_dance(dance_file)
    assert list(names) == list(dance.names) and 0 < fraction <= 0.5
    assert np.allclose(targets, dance.first_keys)


def test_ctrl_c_stops_motion_then_standinit_and_rest(nao, dance_file):
    robot = nao()

    def interrupt(elapsed: float, total: float) -> None:
        if elapsed > 0.1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        play_dance(dance_file, robot.url, on_progress=interrupt)
    log = robot.log
    kill = log.index("ALMotion.killAll", start=log.index("ALMotion.angleInterpolationBezier"))
    stand = log.index("ALRobotPosture.goToPosture", "StandInit", start=kill)
    log.index("ALMotion.rest", start=stand)


def test_a_failed_dance_call_still_ends_in_standinit_and_rest(nao, dance_file):
    robot = nao()
    robot.motion.fail_dance = "ALMotion::angleInterpolationBezier: invalid time list"
    with pytest.raises(PlaybackError, match="invalid time list"):
        play_dance(dance_file, robot.url)
    log = robot.log
    move = log.index("ALMotion.angleInterpolationBezier")
    log.index("ALMotion.rest", start=log.index("ALRobotPosture.goToPosture", "StandInit", start=move))


def test_check_dance_names_the_joint_and_the_key(dance_file):
    dance = load_naoqi_dance(dance_file)
    limits = {n: JointLimit(*row) for n, row in nao_limits().items()}
    assert all(c.ok for c in check_dance(dance, BODY_NAMES, limits))
    limits["HeadYaw"] = JointLimit(-0.1, 0.1, 8.0, 1.5)
    angles = {c.name: c for c in check_dance(dance, BODY_NAMES, limits)}["angles"]
    assert not angles.ok and angles.problems[0].startswith("HeadYaw: key")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connection_refused_is_a_one_line_error(dance_file):
    proc = run_cli("play", str(dance_file), "--ip", "127.0.0.1", "--port", str(_free_port()))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Connection refused" in lines[0] and "Traceback" not in proc.stderr


def test_without_qi_the_command_says_how_to_install_it(dance_file, tmp_path):
    blocker = tmp_path / "qi"
    blocker.mkdir()
    (blocker / "__init__.py").write_text('raise ImportError("qi is not installed")\n')
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = run_cli("play", str(dance_file), "--ip", "127.0.0.1", env=env)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error:") and 'pip install "choreo[play]"' in proc.stderr


def test_a_file_that_is_not_a_naoqi_dance_is_refused_before_connecting(tmp_path, capsys):
    bad = tmp_path / "dance.json"
    bad.write_text('{"hello": 1}')
    code = main(["play", str(bad), "--ip", "127.0.0.1", "--port", str(_free_port())])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and "not a NAOqi dance" in err
    assert "connect" not in err
