"""Finding robots by name: the user's imported robots first, then the built-in ones."""

from __future__ import annotations

import re
import shutil
import tempfile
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


def remove_user_robot(name: str) -> tuple[Path, bool]:
    """Delete the imported robot ``name`` from :func:`~choreo.paths.user_robots_dir`.

    Returns (the folder removed, whether a built-in robot of that name is used again). The folder is
    first renamed to a hidden name (robots are never listed from one), then deleted, so an interrupted
    removal leaves no half-deleted robot. Raises RobotNotFoundError for a built-in robot that no import
    shadows, or an unknown name.
    """
    validate_robot_name(name)
    folder = user_robots_dir() / name
    builtin = (builtin_robots_dir() / name / "robot.toml").is_file()
    if not (folder / "robot.toml").is_file():
        if builtin:
            raise RobotNotFoundError(f"{name!r} is a built-in robot and cannot be removed; "
                                     "only robots imported with 'choreo add-robot' can")
        imported = [p.name for p, is_builtin in robot_dirs() if not is_builtin]
        raise RobotNotFoundError(f"no imported robot {name!r} (imported: {', '.join(imported) or 'none'}; "
                                 f"built-in: {', '.join(p.name for p, b in robot_dirs() if b) or 'none'}); "
                                 "see 'choreo robots'")
    _CACHE.pop(folder.resolve(), None)
    doomed = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".removed", dir=folder.parent))
    try:
        folder.rename(doomed / name)
    except OSError as exc:
        doomed.rmdir()
        raise ChoreoError(f"cannot remove {folder} ({exc}); check its permissions") from None
    shutil.rmtree(doomed, ignore_errors=True)
    return folder, builtin
