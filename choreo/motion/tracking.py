"""The speed- and acceleration-limited tracking filter of :func:`choreo.motion.safety.make_safe`.

:func:`track` follows a reference dance causally with every bound kept exactly; :func:`track_both_ways`
runs it forwards and backwards and averages the two (the bounds are convex, so the average keeps
them): ``make_safe``'s filter. :func:`retrack_between` gives the same for a dance that differs from
an already tracked one only between two frames, tracking just that stretch and a settling margin
around it (a repair's candidates, :mod:`choreo.dance.repair`).

Angles are (T, J) rad at ``dt`` s a frame; the bounds (any object with them, e.g.
:class:`~choreo.motion.safety.SafetyLimits`) are (J,): ``lower``, ``upper`` rad, ``velocity`` rad/s,
``acceleration`` rad/s^2.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Bounds(Protocol):
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


SEAM_RAD = 1e-9
""":func:`retrack_between` accepts its stretch only if both runs end within this (rad) of the tracked dance."""


def track(ref: np.ndarray, dt: float, bounds: Bounds, start_velocity: np.ndarray | None = None) -> np.ndarray:
    """A causal tracker of ``ref`` (T, J) whose output obeys every bound exactly.

    State: position ``q`` and velocity ``v`` (start: ``ref[0]``, at ``start_velocity``, default at
    rest). Each frame the wanted velocity is the reference's own velocity plus a correction that
    closes the error ``e`` in one frame when that is gentle (``|e| / dt``), else along a braking curve
    ``sqrt(2 a |e|)`` with half the acceleration limit; it is clipped to the velocity limit and to the
    speed from which the joint can still stop before a position bound. The velocity then moves
    towards it by at most ``a_max * dt``. So ``|dq| <= v_max dt`` and ``|d^2 q| <= a_max dt^2`` hold by
    construction, and a reference that already obeys the bounds is reproduced exactly.
    """
    T, J = ref.shape
    vmax, amax = bounds.velocity, bounds.acceleration
    lo, hi = bounds.lower, bounds.upper
    soft = 0.5 * amax
    ref_velocity = np.clip(np.diff(ref, axis=0) / dt, -vmax, vmax)
    out = np.empty_like(ref)
    q = ref[0].copy()
    v = np.zeros(J) if start_velocity is None else np.asarray(start_velocity, dtype=np.float64).copy()
    out[0] = q
    step = amax * dt
    braking = 2.0 * soft  # the correction's braking curve sqrt(2 soft |e|)
    limits = np.concatenate([hi, -lo])  # stopping distances are limits - [q, -q]
    decel2 = np.tile(soft, 2)
    sign = np.concatenate([np.ones(J), -np.ones(J)])
    for k in range(T - 1):  # the fewest numpy calls per frame: this loop is the filter's cost
        e = ref[k] - q
        mag = np.abs(e)
        wanted = ref_velocity[k] + np.copysign(np.minimum(mag / dt, np.sqrt(braking * mag)), e)
        room = _stopping_speed(limits - sign * np.concatenate([q, q]), dt, decel2)
        wanted = np.minimum(np.maximum(wanted, np.maximum(-vmax, -room[J:])), np.minimum(vmax, room[:J]))
        v = v + np.clip(wanted - v, -step, step)
        q = q + v * dt
        out[k + 1] = q
    return out


def _stopping_speed(distance: np.ndarray, dt: float, decel: np.ndarray) -> np.ndarray:
    """Largest speed s >= 0 with ``s dt + s^2 / (2 decel) <= distance``: one more frame, then braking."""
    d = np.maximum(distance, 0.0)
    return decel * (np.sqrt(dt * dt + 2.0 * d / decel) - dt)


class _Doubled:
    """``bounds`` for the forward and backward runs side by side (2J,)."""

    def __init__(self, bounds: Bounds) -> None:
        self.lower, self.upper = np.tile(bounds.lower, 2), np.tile(bounds.upper, 2)
        self.velocity, self.acceleration = np.tile(bounds.velocity, 2), np.tile(bounds.acceleration, 2)


def track_both_ways(ref: np.ndarray, dt: float, bounds: Bounds, start_velocity: np.ndarray | None = None,
                    end_velocity: np.ndarray | None = None) -> np.ndarray:
    """``ref`` (T, J) tracked forwards (from ``start_velocity``) and backwards (from the last frame,
    moving at ``end_velocity`` as the dance goes; both default at rest), the two runs averaged and
    clipped to the position bounds."""
    if ref.shape[0] < 2:
        return ref.copy()
    J = ref.shape[1]
    start = np.zeros(J) if start_velocity is None else start_velocity
    end = np.zeros(J) if end_velocity is None else -np.asarray(end_velocity)  # backwards in time
    tracked = track(np.concatenate([ref, ref[::-1]], axis=1), dt, _Doubled(bounds),
                    np.concatenate([start, end]))  # the two runs side by side: one loop
    forward, backward = tracked[:, :J], tracked[::-1, J:]
    return np.clip(0.5 * (forward + backward), bounds.lower, bounds.upper)


def retrack_between(tracked: np.ndarray, changed: np.ndarray, first: int, last: int, dt: float, bounds: Bounds,
                    settle_frames: int) -> np.ndarray | None:
    """:func:`track_both_ways` of ``changed`` (T, J), a reference equal to the already tracked (and
    so bounded) ``tracked`` (T, J) outside frames ``first``..``last``: ``tracked`` with the stretch
    from ``settle_frames`` before ``first`` to ``settle_frames`` after ``last`` tracked again, each run
    starting from ``tracked``'s own position and speed there. None if the runs have not settled back
    onto ``tracked`` (within :data:`SEAM_RAD`) at the stretch's far ends: then track the whole dance."""
    T = tracked.shape[0]
    lo, hi = max(0, first - settle_frames), min(T - 1, last + settle_frames)
    start_v = (tracked[lo] - tracked[lo - 1]) / dt if lo > 0 else None
    end_v = (tracked[hi + 1] - tracked[hi]) / dt if hi < T - 1 else None
    ref = changed[lo:hi + 1].copy()
    ref[0], ref[-1] = tracked[lo], tracked[hi]
    stretch = track_both_ways(ref, dt, bounds, start_v, end_v)
    if np.abs(stretch[0] - tracked[lo]).max() > SEAM_RAD or np.abs(stretch[-1] - tracked[hi]).max() > SEAM_RAD:
        return None
    out = tracked.copy()
    out[lo + 1:hi] = stretch[1:-1]
    return out
