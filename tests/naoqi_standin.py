"""Stand-in NAOqi services in their own process, for tests/test_play.py.

``python tests/naoqi_standin.py`` runs a standalone qi session on 127.0.0.1 (its own service
directory) serving plain Python stand-ins for ALMotion, ALRobotPosture, ALAutonomousLife,
ALAudioPlayer and ALMemory. They record every call in one log. libqi runs only in that process
(and in choreo's player process), so nothing libqi does can abort the test process.

Control channel: JSON lines. The first line on stdin is the configuration (``body_names``,
``limits`` ``{name: [min, max, maxVelocity, maxTorque]}``, ``stand`` ``{name: rad}``, ``songs``);
the process answers ``{"url": "tcp://127.0.0.1:PORT"}`` on its stdout, then one answer per
request: ``{"op": "log"}`` -> ``{"calls": [[name, args], ...]}``; ``{"op": "set", "values": {...}}``
(``fall_after_s``, ``fail_dance``, ``hold_dance_s``) -> ``{"ok": true}``; ``{"op": "state"}`` ->
``{"awake": bool}``; ``{"op": "close"}`` -> ``{"ok": true}`` and exit. :class:`StandInNao` is the
test's side of it.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

#: Seconds to wait for the stand-in's first answer (Python and qi start-up on a busy machine), then any other.
START_TIMEOUT_S = 60.0
REPLY_TIMEOUT_S = 20.0


# --- the test's side ---------------------------------------------------------------------------------
class CallLog:
    """The stand-ins' calls, in order: ``calls[i] = (name, args)``."""

    def __init__(self, calls: list[tuple[str, tuple]]) -> None:
        self.calls = calls

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def index(self, name: str, *args, start: int = 0) -> int:
        """The first call ``name`` at or after ``start`` whose first arguments are ``args``."""
        for i, (n, a) in enumerate(self.calls[start:], start):
            if n == name and a[:len(args)] == args:
                return i
        raise AssertionError(f"{name}{args} not called after #{start}: {self.names()}")


class StandInNao:
    """A stand-in NAO in a child process; ``url`` to connect to, ``log`` the calls so far."""

    SONG = "/home/nao/song.wav"

    def __init__(self, body_names: list[str], limits: dict[str, list[float]], stand: dict[str, float],
                 **settings: Any) -> None:
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve())], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        config = {"body_names": body_names, "limits": limits, "stand": stand, "songs": [self.SONG]}
        self.url = self._ask(config, START_TIMEOUT_S)["url"]
        if settings:
            self.set(**settings)

    @property
    def log(self) -> CallLog:
        """The calls up to now."""
        return CallLog([(name, tuple(args)) for name, args in self._ask({"op": "log"})["calls"]])

    def set(self, **values: Any) -> None:
        """Change ``fall_after_s``, ``fail_dance`` or ``hold_dance_s`` of the stand-in ALMotion."""
        self._ask({"op": "set", "values": values})

    def state(self) -> dict[str, Any]:
        return self._ask({"op": "state"})

    def close(self) -> None:
        """End the process (asked first; killed if it does not go)."""
        if self.proc.poll() is None:
            try:
                self._ask({"op": "close"})
                self.proc.wait(REPLY_TIMEOUT_S)
            except (AssertionError, OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        for pipe in (self.proc.stdin, self.proc.stdout):
            pipe.close()

    def _ask(self, request: dict[str, Any], timeout_s: float = REPLY_TIMEOUT_S) -> dict[str, Any]:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            raise AssertionError(f"the stand-in NAOqi process did not answer {request.get('op', 'start')!r} "
                                 f"(exit status {self.proc.poll()})")
        return json.loads(line)


# --- the stand-ins (in the child process) -----------------------------------------------------------------
def _services(qi: Any, config: dict[str, Any]) -> dict[str, Any]:
    """The stand-in services, by NAOqi name, and their shared call log (``"log"``)."""
    calls: list[list[Any]] = []
    lock = threading.Lock()

    def log(name: str, *args: Any) -> None:
        with lock:
            calls.append([name, list(args)])

    class Subscriber:
        def __init__(self) -> None:
            self.signal = qi.Signal()

    @qi.multiThreaded()
    class Memory:
        def __init__(self) -> None:
            self.subscribers: dict[str, list[Subscriber]] = {}

        def subscriber(self, key):
            log("ALMemory.subscriber", key)
            sub = Subscriber()
            self.subscribers.setdefault(key, []).append(sub)
            return sub

        def raise_event(self, key: str, value) -> None:
            for sub in self.subscribers.get(key, []):
                sub.signal(value)

    memory = Memory()

    @qi.multiThreaded()
    class Motion:
        """ALMotion: keeps the commanded angles; the dance call lasts its duration (or ``hold_dance_s``)
        or until killAll; ``fall_after_s`` raises robotHasFallen that long into it."""

        def __init__(self) -> None:
            self.body_names, self.limits = config["body_names"], config["limits"]
            self.angles = dict.fromkeys(list(config["stand"]) + list(self.body_names), 0.0)
            self.awake = False
            self.killed = threading.Event()
            self.fall_after_s: float | None = None
            self.fail_dance: str | None = None
            self.hold_dance_s: float | None = None

        def getBodyNames(self, name):
            log("ALMotion.getBodyNames", name)
            return list(self.body_names)

        def getLimits(self, name):
            log("ALMotion.getLimits", name)
            if name not in self.limits:
                raise RuntimeError(f"ALMotion.getLimits: unknown joint {name}")
            return [list(self.limits[name])]

        def robotIsWakeUp(self):
            return self.awake

        def getFallManagerEnabled(self):
            return True

        def wakeUp(self):
            log("ALMotion.wakeUp")
            self.awake = True

        def rest(self):
            log("ALMotion.rest")
            self.awake = False

        def setBreathEnabled(self, chain, enabled):
            log("ALMotion.setBreathEnabled", chain, enabled)

        def getAngles(self, names, use_sensors):
            return [self.angles[n] for n in names]

        def angleInterpolationWithSpeed(self, names, targets, fraction):
            log("ALMotion.angleInterpolationWithSpeed", names, targets, fraction)
            self.angles.update(zip(names, targets))

        def angleInterpolationBezier(self, names, times, points):
            log("ALMotion.angleInterpolationBezier", names, times, points)
            if self.fail_dance:
                raise RuntimeError(self.fail_dance)
            if self.fall_after_s is not None:
                time.sleep(self.fall_after_s)
                memory.raise_event("robotHasFallen", 1)
                self.killed.wait(10.0)  # the fall manager and killAll end the task
                return
            duration = self.hold_dance_s if self.hold_dance_s is not None else max(t[-1] for t in times)
            if not self.killed.wait(duration):
                self.angles.update({n: row[-1][0] for n, row in zip(names, points)})

        def killAll(self):
            log("ALMotion.killAll")
            self.killed.set()

    motion = Motion()

    @qi.multiThreaded()
    class Posture:
        def goToPosture(self, name, speed):
            log("ALRobotPosture.goToPosture", name, speed)
            motion.angles.update(config["stand"])
            return True

        def getPostureFamily(self):
            return "Crouching"

    class Life:
        def __init__(self) -> None:
            self.state = "solitary"

        def getState(self):
            return self.state

        def setState(self, state):
            log("ALAutonomousLife.setState", state)
            self.state = state

    @qi.multiThreaded()
    class AudioPlayer:
        def __init__(self) -> None:
            self.loaded: dict[int, str] = {}
            self.stopped = threading.Event()

        def loadFile(self, path):
            log("ALAudioPlayer.loadFile", path)
            if path not in config["songs"]:
                raise RuntimeError(f"ALAudioPlayer::loadFile: file not found: {path}")
            self.loaded[len(self.loaded) + 1] = path
            return len(self.loaded)

        def play(self, file_id):
            log("ALAudioPlayer.play", file_id)
            self.stopped.wait(2.0)

        def stopAll(self):
            log("ALAudioPlayer.stopAll")
            self.stopped.set()

        def unloadFile(self, file_id):
            log("ALAudioPlayer.unloadFile", file_id)
            self.loaded.pop(file_id, None)

    return {"ALMemory": memory, "ALMotion": motion, "ALRobotPosture": Posture(), "ALAutonomousLife": Life(),
            "ALAudioPlayer": AudioPlayer(), "log": calls}


def _answer(request: dict[str, Any], services: dict[str, Any]) -> dict[str, Any]:
    """The answer to one control request."""
    motion = services["ALMotion"]
    if request["op"] == "log":
        return {"calls": list(services["log"])}
    if request["op"] == "set":
        for key, value in request["values"].items():
            if key not in ("fall_after_s", "fail_dance", "hold_dance_s"):
                raise KeyError(f"no setting {key}")
            setattr(motion, key, value)
        return {"ok": True}
    if request["op"] == "state":
        return {"awake": motion.awake}
    raise KeyError(f"no request {request['op']}")


def main() -> None:
    """Serve the stand-ins until ``close`` or the end of stdin; exit without libqi's teardown."""
    channel = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # qi's output goes to stderr, never into the channel
    import qi

    qi.logging.setLevel(qi.logging.ERROR)
    config = json.loads(sys.stdin.readline())
    services = _services(qi, config)
    session = qi.Session()
    session.listenStandalone("tcp://127.0.0.1:0")
    for name, service in services.items():
        if name != "log":
            session.registerService(name, service)

    def reply(message: dict[str, Any]) -> None:
        channel.write(json.dumps(message) + "\n")
        channel.flush()

    reply({"url": session.endpoints()[0]})
    for line in sys.stdin:
        request = json.loads(line)
        if request["op"] == "close":
            services["ALMotion"].killed.set()
            services["ALAudioPlayer"].stopped.set()
            reply({"ok": True})
            break
        reply(_answer(request, services))
    os._exit(0)  # the session is not closed: the process ends, and libqi's teardown has aborted before


if __name__ == "__main__":
    main()
