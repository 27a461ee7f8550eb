"""Atomic writes: nothing is ever left half-written, and nothing is overwritten without ``force``."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from choreo.errors import ChoreoError, OutputExistsError


def check_output_path(path: Path, force: bool) -> Path:
    """Validate an output file path before any work is done.

    Raises :class:`OutputExistsError` if it exists and ``force`` is false, and
    :class:`ChoreoError` if its folder does not exist or is not writable.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} already exists; pass --force to overwrite it")
    if path.is_dir():
        raise ChoreoError(f"{path} is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ChoreoError(f"folder {parent} does not exist; create it first or choose another output path")
    if not os.access(parent, os.W_OK):
        raise ChoreoError(f"folder {parent} is not writable; choose another output path")
    return path


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    A Ctrl-C (SIGINT) that arrives while the temporary file is made waits until its removal is
    armed, so that no interrupt leaves it behind."""
    path = Path(path)
    suffix = path.suffix if suffix is None else suffix
    tmp_path: Path | None = None
    deferred = _defer_sigint()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent or ".")
        tmp_path = Path(tmp)
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600 files; the output gets the usual permissions
        os.close(fd)
        deferred = _restore_signals(deferred)  # a pending Ctrl-C is raised here, inside the try
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        _restore_signals(deferred)
        if tmp_path is not None and tmp_path.exists():
            tmp_path.unlink()


def _defer_sigint() -> set[int] | None:
    """Block SIGINT in the main thread (where Python handles it); the previous mask, or None."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


def _restore_signals(previous: set[int] | None) -> None:
    """Undo :func:`_defer_sigint` (a SIGINT that came meanwhile is handled now); returns None."""
    if previous is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename."""
    write_bytes_atomic(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path: Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} already exists; pass --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700 folders
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
