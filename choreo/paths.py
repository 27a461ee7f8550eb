"""Where choreo finds its data: built-in robots and checkpoints, the user directory, the cache, shared data.

- Imported robots and trained checkpoints: :func:`choreo_home` (``$CHOREO_HOME``, else
  ``$XDG_DATA_HOME/choreo``, ``~/.local/share/choreo``), in ``robots/`` and ``checkpoints/``.
- The cache (music features, prepared datasets): :func:`cache_dir`, ``$CHOREO_CACHE``, else
  ``$CHOREO_HOME/cache`` when ``CHOREO_HOME`` is set, else the user cache folder of :mod:`platformdirs`
  (``$XDG_CACHE_HOME/choreo``, ``~/.cache/choreo`` on Linux; ``~/Library/Caches/choreo`` on macOS).
- The shared data (reference dances and robots): :func:`shared_dir`, ``$CHOREO_SHARED``.

``CHOREO_HOME`` moves everything choreo writes, the cache too, so one variable isolates a test run or a
second installation; ``CHOREO_CACHE`` moves the cache alone. The cache used to live in
``$XDG_DATA_HOME/choreo/cache``: one left there is not read (it is only a cache: what it held is
computed again when needed) and may be deleted.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
_REPO_DIR = _PACKAGE_DIR.parent


def _packaged_or_repo(name: str) -> Path:
    """A data folder inside the installed wheel (``choreo/_data/NAME``), else the source checkout's."""
    packaged = _PACKAGE_DIR / "_data" / name
    if packaged.is_dir():
        return packaged
    return _REPO_DIR / name


def builtin_robots_dir() -> Path:
    """Folder holding the built-in robots (``nao``, ``op2``)."""
    return _packaged_or_repo("robots")


def builtin_checkpoints_dir() -> Path:
    """Folder holding the shipped checkpoints, one sub-folder per robot."""
    return _packaged_or_repo("checkpoints")


def choreo_home() -> Path:
    """The user's choreo directory: ``$CHOREO_HOME``, else ``$XDG_DATA_HOME/choreo`` (``~/.local/share/choreo``)."""
    env = os.environ.get("CHOREO_HOME")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".local" / "share"
    return base / "choreo"


def user_robots_dir() -> Path:
    """Folder where ``choreo add-robot`` writes imported robots."""
    return choreo_home() / "robots"


def user_checkpoints_dir() -> Path:
    """Folder where ``choreo train`` writes checkpoints unless ``--out`` says otherwise."""
    return choreo_home() / "checkpoints"


def cache_dir() -> Path:
    """Cache folder (music features, prepared datasets): ``$CHOREO_CACHE``, else ``$CHOREO_HOME/cache``
    when ``CHOREO_HOME`` is set, else ``platformdirs.user_cache_dir("choreo")`` (``$XDG_CACHE_HOME/choreo``,
    ``~/.cache/choreo`` on Linux)."""
    env = os.environ.get("CHOREO_CACHE")
    if env:
        return Path(env).expanduser()
    if os.environ.get("CHOREO_HOME"):
        return choreo_home() / "cache"
    import platformdirs

    return Path(platformdirs.user_cache_dir("choreo", appauthor=False))


def shared_dir() -> Path:
    """The read-only shared data (``$CHOREO_SHARED``, else ``../shared`` from the repository root)."""
    env = os.environ.get("CHOREO_SHARED")
    if env:
        return Path(env).expanduser()
    return _REPO_DIR.parent / "shared"
