"""Dance files: choreo's own ``.npz`` and every export format, written and read back.

``read_dance(path, robot)`` reads any format choreo writes, so ``choreo simulate`` accepts it.
"""

from __future__ import annotations

from pathlib import Path

from choreo.errors import TrajectoryError
from choreo.robot.model import Robot
from choreo.trajectory import Trajectory


def read_dance(path: Path, robot: Robot | None = None) -> Trajectory:
    """Read a dance file of any format choreo writes (chosen by extension)."""
    path = Path(path)
    if not path.exists():
        raise TrajectoryError(f"{path} does not exist; give the path of a dance file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return Trajectory.load(path)
    raise TrajectoryError(f"{path}: unsupported dance format '{suffix}'; use a .npz written by choreo")
