"""Finding robots by name: the user's imported robots first, then the built-in ones."""

from __future__ import annotations

import re
from pathlib import Path

from choreo.errors import ChoreoError, RobotNotFoundError
from choreo.paths import builtin_robots_dir, user_robots_dir
from choreo.robot.model import Robot

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def validate_robot_name(name: str) -> str:
    """Return ``name`` if it is a safe folder name (letters, digits, ``_.-``), else raise."""
    if not _NAME.match(name) or name in {".", ".."} or ".." in name:
        raise ChoreoError(
            f"robot name {name!r} is not allowed; use letters, digits, '_', '-' or '.' (no path characters)"
        )
    return name


def robot_dirs() -> list[tuple[Path, bool]]:
    """(folder, builtin) for every robot, user robots first."""
    found: list[tuple[Path, bool]] = []
    for base, builtin in ((user_robots_dir(), False), (builtin_robots_dir(), True)):
        if base.is_dir():
            found.extend((p, builtin) for p in sorted(base.iterdir())
                         if not p.name.startswith(".") and (p / "robot.toml").is_file())
    return found


def robot_names() -> list[str]:
    seen: list[str] = []
    for path, _ in robot_dirs():
        if path.name not in seen:
            seen.append(path.name)
    return seen


_CACHE: dict[Path, Robot] = {}


def load_robot(name: str) -> Robot:
    """The robot called ``name`` (user robots shadow built-in ones)."""
    validate_robot_name(name)
    for base, builtin in ((user_robots_dir(), False), (builtin_robots_dir(), True)):
        path = base / name
        if (path / "robot.toml").is_file():
            key = path.resolve()
            mtime = (path / "robot.toml").stat().st_mtime_ns
            cached = _CACHE.get(key)
            if cached is None or getattr(cached, "_mtime", None) != mtime:
                cached = Robot.from_dir(path, builtin=builtin)
                cached._mtime = mtime  # type: ignore[attr-defined]
                _CACHE[key] = cached
            return cached
    known = ", ".join(robot_names()) or "none"
    raise RobotNotFoundError(f"unknown robot {name!r} (known: {known}); see 'choreo robots' or import it with 'choreo add-robot'")


def list_robots() -> list[Robot]:
    """Every robot, once per name (user robots shadow built-in ones)."""
    return [load_robot(n) for n in robot_names()]
