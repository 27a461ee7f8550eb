"""A song's features analysed in the background while the caller does other work.

``choreo dance`` needs the music's features and, before it can use them, torch and the model
(2-3 s on a laptop CPU; a cold analysis of a 3-minute song takes 3-4 s). :class:`FeaturePrefetch`
runs :func:`~choreo.music.features.features_for_file` in a forked child process meanwhile and hands
its features back through a pipe. Nothing of the result depends on where it was computed: the child
runs the same function (cache included) on the same file.

The child is only a head start. Wherever it cannot help, or fails for any reason (the file is not
audio, the fork is refused, the child dies), :meth:`FeaturePrefetch.result` analyses the song in the
caller's own process, so its errors are raised there as one call of ``features_for_file`` raises them
(with their tracebacks under ``--debug``). Nothing runs in the background where ``fork`` is not the
platform's way (only Linux forks here) or the caller has other threads running (a fork copies only
the calling thread, and a lock another thread held would stay locked in the child).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType

from choreo.music.features import MusicFeatures, features_for_file


def _analyse(path: Path, cache: bool, conn: Connection) -> None:
    """The child: send ``("ok", features)``, or ``("failed", None)`` and leave the error to the parent."""
    for signum in (signal.SIGINT, signal.SIGTERM):  # the parent's handlers raise in its own main thread
        signal.signal(signum, signal.SIG_DFL)
    try:
        conn.send(("ok", features_for_file(path, cache=cache)))
    except BaseException:  # noqa: BLE001  (the parent analyses again and raises the error itself)
        conn.send(("failed", None))
    finally:
        conn.close()


def can_fork() -> bool:
    """Whether a background analysis may start here: Linux, and no thread besides the calling one."""
    return sys.platform.startswith("linux") and threading.active_count() == 1


class FeaturePrefetch:
    """``with FeaturePrefetch(song) as music: ...; features = music.result()``: the features of
    ``song`` (:class:`~choreo.music.features.MusicFeatures`), analysed in a child process from the
    moment the ``with`` block starts. Leaving the block stops a child still running."""

    def __init__(self, path: str | os.PathLike, cache: bool = True) -> None:
        self.path, self.cache = Path(path), cache
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None

    def __enter__(self) -> FeaturePrefetch:
        if not can_fork():
            return self
        context = multiprocessing.get_context("fork")
        try:
            self._conn, child = context.Pipe(duplex=False)
        except OSError:  # no descriptors left: the caller's own analysis only
            return self
        try:
            self._process = context.Process(target=_analyse, args=(self.path, self.cache, child), daemon=True)
            self._process.start()
        except OSError:  # no fork (process limit, memory): the caller's own analysis only
            self._process = None
            self._stop()
        finally:
            child.close()
        return self

    @property
    def running(self) -> bool:
        """Whether a child was started (and not yet collected)."""
        return self._process is not None

    def result(self) -> MusicFeatures:
        """The song's features: the child's, else analysed here (raising the analysis' own errors)."""
        if self._conn is not None:
            try:
                status, features = self._conn.recv()
            except (EOFError, OSError):  # the child died before it sent anything
                status, features = "failed", None
            self._stop()
            if status == "ok":
                return features
        return features_for_file(self.path, cache=self.cache)

    def _stop(self) -> None:
        if self._process is not None:
            if self._process.is_alive():
                self._process.terminate()
            self._process.join()
            self._process.close()
        if self._conn is not None:
            self._conn.close()
        self._process, self._conn = None, None

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop()
