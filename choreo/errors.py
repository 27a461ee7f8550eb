"""Exceptions raised by choreo.

Every error a user can cause derives from :class:`ChoreoError`. The CLI turns it into a
one-line ``error: ...`` message and exit code 2 (3 for :class:`VerificationError`).
"""

from __future__ import annotations


class ChoreoError(Exception):
    """Bad input or a request choreo cannot fulfil. The message says what to do."""

    exit_code = 2


class RobotNotFoundError(ChoreoError):
    """No robot of that name in the user or built-in robot directories."""


class RobotConfigError(ChoreoError):
    """A ``robot.toml`` or robot model that is missing fields or does not compile."""


class RobotImportError(ChoreoError):
    """A URDF/MJCF that cannot be imported as a robot."""


class TrajectoryError(ChoreoError):
    """A dance file that cannot be read or does not match the robot."""


class AudioError(ChoreoError):
    """An audio file that cannot be decoded or is unsuitable (silent, too short)."""


class MotionError(ChoreoError):
    """A human motion file (Tang JSON, BVH) that cannot be read."""


class OutputExistsError(ChoreoError):
    """The output path exists and ``--force`` was not given."""


class CheckpointError(ChoreoError):
    """A model checkpoint that is missing, corrupt or for another robot."""


class RenderError(ChoreoError):
    """Off-screen rendering is not available."""


class VerificationError(ChoreoError):
    """A dance that still falls in simulation after repair; nothing was exported."""

    exit_code = 3


class SafetyError(ChoreoError):
    """A dance that breaks the robot's limits (angles, speeds, timing); nothing was written."""


class ExportError(ChoreoError):
    """A dance that cannot be written in the requested format (unsupported, too long, no servo IDs)."""


class PlaybackError(ChoreoError):
    """A robot that cannot play the dance: unreachable, missing joints, live limits tighter than a key."""


class RobotFellError(PlaybackError):
    """The robot fell while playing; it was stopped and rested."""

    exit_code = 3


class DiskFullError(ChoreoError, OSError):
    """The disk (or the user's quota) filled up while an output was written; nothing was written.

    Also an ``OSError``, so that code which treats a failed write as skippable (a cache) still does."""


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived (the CLI raises it in the main thread, as Python does KeyboardInterrupt
    for SIGINT), so that every ``finally`` removes its temporaries; the CLI exits 128 + the signal number.

    A ``BaseException``, like KeyboardInterrupt: ``except Exception`` does not swallow it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum
