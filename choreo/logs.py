"""What the libraries under choreo say: nothing in a normal run, everything with ``--verbose``.

MuJoCo's default message handler prints ``WARNING: ...`` and appends it to ``MUJOCO_LOG.TXT`` in the
working folder. :func:`route_mujoco_messages` turns that file off and sends MuJoCo's warnings to the
Python logger :data:`MUJOCO_LOGGER` instead (from any thread: rollouts warn from C threads).
:func:`quiet_libraries` is what each command calls first: Python warnings (librosa, numpy,
torch, yourdfpy, ...) and library log records are dropped, or, with ``verbose``,
printed on stderr as ``warning: <source>: <message>`` (also with ``CHOREO_VERBOSE=1``).
"""

from __future__ import annotations

import logging
import os
import sys
import warnings

import mujoco

MUJOCO_LOGGER = "mujoco"
"""The logger MuJoCo's warnings go to (level WARNING)."""

_HANDLER_NAME = "choreo-libraries"


def _mujoco_warning(message: str) -> None:
    logging.getLogger(MUJOCO_LOGGER).warning("%s", " ".join(str(message).split()))


def route_mujoco_messages() -> None:
    """Never write ``MUJOCO_LOG.TXT``; MuJoCo's warnings go to :data:`MUJOCO_LOGGER`.

    A warning handler someone else installed before is kept (it already keeps MuJoCo off the
    console and the log file). Safe to call any number of times.
    """
    config = mujoco.MjLogConfig.get()
    if config.logto_file:
        config.logto_file = False
        config.set()
    current = mujoco.get_mju_user_warning()
    if current is None:
        mujoco.set_mju_user_warning(_mujoco_warning)


class _StderrHandler(logging.StreamHandler):
    """A stream handler on whatever ``sys.stderr`` is when a record comes (tests swap it)."""

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def quiet_libraries(verbose: bool = False) -> None:
    """Configure what a command shows of its libraries' warnings and log records (call it first).

    ``verbose=False``: Python warnings are ignored (choreo reports its own findings as messages, not
    warnings) and log records of every logger go nowhere (a root ``NullHandler`` stops Python's
    last-resort printing). ``verbose=True``, or the environment variable ``CHOREO_VERBOSE`` set (not
    ``0``): warnings are shown once each and log records of level WARNING and above are printed on
    stderr. Calling it again replaces the previous setting.
    """
    verbose = verbose or os.environ.get("CHOREO_VERBOSE", "0") not in ("", "0")
    route_mujoco_messages()
    root = logging.getLogger()
    for handler in [h for h in root.handlers if h.get_name() == _HANDLER_NAME]:
        root.removeHandler(handler)
    if verbose:
        handler: logging.Handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("warning: %(name)s: %(message)s"))
        handler.setLevel(logging.WARNING)
        warnings.simplefilter("default")
    else:
        handler = logging.NullHandler()
        warnings.simplefilter("ignore")
    handler.set_name(_HANDLER_NAME)
    root.addHandler(handler)
