"""Atomic writes: nothing is ever left half-written, and nothing is overwritten without ``force``.

Every output is written to a temporary file (or folder) beside it and published only when complete.
Without ``force`` it is published with a no-replace primitive (``renameat2(RENAME_NOREPLACE)`` on
Linux, else a hard link, else an exclusive create), so that the rule holds at the final rename too:
of two runs racing to one new path exactly one wins, the other gets :class:`OutputExistsError`.
SIGINT, SIGTERM and SIGHUP are held while a temporary is made, published or removed, so that no
signal leaves one behind (the CLI turns SIGTERM and SIGHUP into :class:`~choreo.errors.Terminated`).
A full disk (``ENOSPC``, ``EDQUOT``) while writing is a :class:`~choreo.errors.DiskFullError`.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from choreo.errors import ChoreoError, DiskFullError, OutputExistsError

#: errno values that mean "the disk (or the user's quota) is full".
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})
#: Signals held while a temporary file is made, published or removed.
DEFERRED_SIGNALS = frozenset(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                             if hasattr(signal, name))
_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
#: os.link errors of filesystems without hard links (FAT, some FUSE and network filesystems).
_NO_HARD_LINKS = frozenset({errno.EPERM, errno.EMLINK, errno.EXDEV, errno.ENOSYS, errno.ENOTSUP,
                            getattr(errno, "EOPNOTSUPP", errno.ENOTSUP)})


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
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP during the block; one that came meanwhile is handled as it ends.

    Only signals that Python handles (Ctrl-C's KeyboardInterrupt, the CLI's Terminated), and only in
    the main thread, where Python runs signal handlers: their handlers are swapped for one that
    notes the signal. (Masking the signal would not do: another thread would take it for Python.)
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    held = {signum: handler for signum in DEFERRED_SIGNALS if callable(handler := signal.getsignal(signum))}
    for signum in held:
        signal.signal(signum, lambda number, _frame: pending.append(number))
    try:
        yield
    finally:
        for signum, handler in held.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(pending):
            held[signum](signum, None)  # KeyboardInterrupt, Terminated, ... are raised here


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str | None = None, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; publish it as ``path`` only if the block succeeds.

    ``force`` false (the default): ``path`` must still not exist when the block ends, else
    :class:`OutputExistsError` and nothing is changed. ``force``: ``path`` is replaced atomically.
    ``suffix``: the temporary file's extension (default: ``path``'s), for writers that go by it.
    """
    path = Path(path)
    suffix = path.suffix if suffix is None else suffix
    tmp_path: Path | None = None
    try:
        with deferred_signals():  # a signal here is raised as the block ends: inside the try
            tmp_path = _make_temporary_file(path, suffix)
        yield tmp_path
        with deferred_signals():
            _publish(tmp_path, path, force, _link_or_claim)
    except OSError as exc:
        _raise_if_disk_full(exc, path)
        raise
    finally:
        with deferred_signals():
            if tmp_path is not None:
                with contextlib.suppress(FileNotFoundError):
                    tmp_path.unlink()


def _make_temporary_file(path: Path, suffix: str) -> Path:
    """An empty file ``.NAME.XXXX.tmpSUFFIX`` beside ``path``, with the usual permissions."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent or ".")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600 files; the output gets the usual permissions
    except BaseException:
        os.unlink(tmp)
        raise
    finally:
        os.close(fd)
    return Path(tmp)


def _publish(tmp: Path, path: Path, force: bool, fallback: Callable[[Path, Path], None]) -> None:
    """Move ``tmp`` onto ``path``: replacing it if ``force``, else only if ``path`` does not exist."""
    if force:
        os.replace(tmp, path)
        return
    try:
        if not _rename_noreplace(tmp, path):
            fallback(tmp, path)
    except FileExistsError:
        raise OutputExistsError(f"{path} already exists (it appeared while choreo was writing it); "
                                "pass --force to overwrite it") from None


@functools.lru_cache(maxsize=1)
def _renameat2() -> Callable[..., int] | None:
    """glibc's ``renameat2`` (Linux 3.15+, glibc 2.28+), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


def _rename_noreplace(src: Path, dst: Path) -> bool:
    """Rename ``src`` to ``dst`` unless ``dst`` exists (FileExistsError); False if unsupported here."""
    function = _renameat2()
    if function is None:
        return False
    if function(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), _RENAME_NOREPLACE) == 0:
        return True
    code = ctypes.get_errno()
    if code == errno.EEXIST:
        raise FileExistsError(code, os.strerror(code), str(dst))
    if code in (errno.EINVAL, errno.ENOSYS) or code in _NO_HARD_LINKS:  # filesystem without the flag
        return False
    raise OSError(code, os.strerror(code), str(dst))


def _link_or_claim(tmp: Path, path: Path) -> None:
    """Publish file ``tmp`` as ``path`` without replacing: a hard link, else an exclusive create."""
    try:
        os.link(tmp, path)  # FileExistsError if path exists, even as a dangling link
    except FileExistsError:
        raise
    except OSError as exc:
        if exc.errno not in _NO_HARD_LINKS:
            raise
        _claim_and_replace(tmp, path)
        return
    os.unlink(tmp)


def _claim_and_replace(tmp: Path, path: Path) -> None:
    """Create ``path`` exclusively (only one writer can), then replace that placeholder with ``tmp``."""
    os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    try:
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise


def _rename_new_folder(tmp: Path, path: Path) -> None:
    """Publish folder ``tmp`` as ``path`` where renameat2 is missing (rename refuses a non-empty folder)."""
    if path.exists() or path.is_symlink():
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(path))
    try:
        os.rename(tmp, path)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(path)) from None
        raise


def _raise_if_disk_full(exc: OSError, path: Path) -> None:
    """Raise a :class:`DiskFullError` naming ``path`` if ``exc`` means the disk or quota is full."""
    if exc.errno not in DISK_FULL_ERRNOS:
        return
    what = "disk quota exceeded" if exc.errno != errno.ENOSPC else "no space left on device"
    raise DiskFullError(f"{what} writing {path}; free some space or choose another output folder "
                        "(nothing was written)") from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: Path, data: bytes, *, force: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file; replaces an existing ``path`` only if ``force``."""
    with atomic_path(path, force=force) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: Path, text: str, *, force: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` as :func:`write_bytes_atomic` does."""
    write_bytes_atomic(path, text.encode("utf-8"), force=force)


@contextlib.contextmanager
def atomic_dir(path: Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it becomes ``path`` only if the block succeeds.

    Without ``force``, ``path`` must not exist at the start nor when the block ends
    (:class:`OutputExistsError`); with ``force`` an existing ``path`` is replaced.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} already exists; pass --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp: Path | None = None
    try:
        with deferred_signals():
            tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
            os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700 folders
        yield tmp
        with deferred_signals():
            if force and (path.exists() or path.is_symlink()):
                _swap_folder(tmp, path)
            else:
                _publish(tmp, path, False, _rename_new_folder)
    except OSError as exc:
        _raise_if_disk_full(exc, path)
        raise
    finally:
        with deferred_signals():
            if tmp is not None and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def scratch_dir(path: Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path`` (same filesystem, so its files can be renamed
    onto ``path``); it is removed with whatever it holds as the block ends, however it ends."""
    path = Path(path)
    tmp: Path | None = None
    try:
        with deferred_signals():
            tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or "."))
        yield tmp
    finally:
        with deferred_signals():
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)


def _swap_folder(tmp: Path, path: Path) -> None:
    """Replace the existing ``path`` (a folder or a file) with folder ``tmp``."""
    old = path.with_name(f".{path.name}.old")
    _remove(old)
    os.replace(path, old)
    os.replace(tmp, path)
    _remove(old)


def _remove(path: Path) -> None:
    """Delete a file or folder if it exists."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
