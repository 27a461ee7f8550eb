"""Making a dense dance safe for a real robot, and checking that it is.

:func:`make_safe` turns any generator output (NaN, spikes, out-of-range angles, jumps) into a
uniformly sampled :class:`~choreo.motion.trajectory.Trajectory` that

- has only finite angles, held from the last valid frame (or the stand pose before the first one);
- stays ``margin_rad`` inside every joint limit;
- moves no joint faster than ``velocity_fraction`` of its nominal limit ``robot.velocity_limit``;
- accelerates no joint faster than its nominal acceleration limit
  ``robot.velocity_limit / acceleration_time_s`` (see :data:`DEFAULT_ACCELERATION_TIME_S`);
- starts in the stand pose and ends in it (:func:`add_ramps`), with the first frame at or after
  :data:`FIRST_KEY_TIME_S` and strictly increasing times.

Only independent joints are stored; coupled joints (NAO's RHipYawPitch) are derived from their
source by the exporters (:func:`coupled_angles`).

:func:`check_safe` is the invariant checker used by the tests and by every exporter before it
writes a file: it returns a list of problems, empty when the dance is safe.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import median_filter

from choreo.errors import SafetyError, TrajectoryError
from choreo.motion.tracking import retrack_between, track_both_ways
from choreo.motion.trajectory import FPS, Trajectory
from choreo.robot.model import Robot

#: Angles stay this far (rad, ~1.15 deg) inside the joint limits after :func:`make_safe`.
DEFAULT_MARGIN_RAD = 0.02
#: :func:`check_safe` accepts angles this far (rad) inside the limits: half the planning margin,
#: so that quantisation (OP2: 0.0015 rad per step) never turns a safe dance into a rejected file.
CHECK_MARGIN_RAD = 0.01
#: :func:`make_safe` plans at most this fraction of ``robot.velocity_limit``; the rest is headroom
#: for keyframe fitting and quantisation. :func:`check_safe` allows the full limit.
DEFAULT_VELOCITY_FRACTION = 0.9
#: Nominal acceleration limit: a joint needs at least this long (s) to go from rest to its nominal
#: speed, i.e. ``a_max = velocity_limit / 0.1 s``. For OP2 (2.88 rad/s) that is 28.8 rad/s^2, about
#: half the 55 rad/s^2 of Webots' OP2 motor model (docs/export-formats.md, robot-formats.md 3.2).
DEFAULT_ACCELERATION_TIME_S = 0.1
#: The first frame or key of an exported dance is at or after one NAOqi cycle (robot-formats.md 1.2).
FIRST_KEY_TIME_S = 0.02
#: Ramps move at most this fraction of the nominal velocity limit.
RAMP_SPEED_FRACTION = 0.5
MIN_RAMP_S = 0.5
MAX_RAMP_S = 3.0
#: After the ramp out the stand pose is held this long (s).
HOLD_S = 0.2

# Smootherstep s(u) = 6u^5 - 15u^4 + 10u^3 has zero slope and curvature at both ends; max slope 15/8.
_SMOOTHERSTEP_MAX_SLOPE = 1.875
_TIME_EPS = 1e-9


@dataclass(frozen=True)
class SafetyLimits:
    """The limits :func:`make_safe` plans with, per joint (J,) in rad, rad/s and rad/s^2."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    margin_rad: float
    velocity_fraction: float

    @classmethod
    def for_robot(cls, robot: Robot, margin_rad: float | None = None, velocity_fraction: float | None = None,
                  acceleration_time_s: float | None = None) -> SafetyLimits:
        """Limits of ``robot``; arguments left ``None`` come from robot.toml ``[safety]``, else the defaults."""
        table = robot.config.extra.get("safety", {}) if isinstance(robot.config.extra.get("safety"), dict) else {}
        margin = float(table.get("margin_rad", DEFAULT_MARGIN_RAD) if margin_rad is None else margin_rad)
        fraction = float(table.get("velocity_fraction", DEFAULT_VELOCITY_FRACTION)
                         if velocity_fraction is None else velocity_fraction)
        accel_time = acceleration_time_s if acceleration_time_s is not None else table.get(
            "acceleration_time_s", DEFAULT_ACCELERATION_TIME_S)
        accel_time = float(accel_time)
        if not (margin >= 0 and 0 < fraction <= 1 and accel_time > 0):
            raise SafetyError("need margin_rad >= 0, 0 < velocity_fraction <= 1 and acceleration_time_s > 0")
        narrow = [n for n, lo, hi in zip(robot.joint_names, robot.lower, robot.upper) if hi - lo <= 2 * margin]
        if narrow:
            raise SafetyError(f"joints {narrow} have a range narrower than twice the margin {margin} rad; "
                              "use a smaller margin_rad")
        lower, upper = margin_bounds(robot, margin)
        return cls(
            lower=lower,
            upper=upper,
            velocity=robot.velocity_limit * fraction,
            acceleration=acceleration_limit(robot, accel_time),
            margin_rad=margin,
            velocity_fraction=fraction,
        )


def margin_bounds(robot: Robot, margin_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Limits (J,) less ``margin_rad``, widened to include the robot's own stand pose.

    A stand pose closer to a limit than the margin stays reachable (dances start and end in it),
    as long as it is inside the hard limits.
    """
    stand = np.clip(robot.stand_pose, robot.lower, robot.upper)
    return np.minimum(robot.lower + margin_rad, stand), np.maximum(robot.upper - margin_rad, stand)


def acceleration_limit(robot: Robot, acceleration_time_s: float | None = None) -> np.ndarray:
    """Nominal acceleration limits (J,) in rad/s^2: ``velocity_limit / acceleration_time_s``."""
    if acceleration_time_s is None:
        table = robot.config.extra.get("safety", {})
        acceleration_time_s = float(table.get("acceleration_time_s", DEFAULT_ACCELERATION_TIME_S)) \
            if isinstance(table, dict) else DEFAULT_ACCELERATION_TIME_S
    return robot.velocity_limit / float(acceleration_time_s)


# --- coupled joints ----------------------------------------------------------------------------
def coupled_angles(robot: Robot, names: tuple[str, ...] | list[str], angles: np.ndarray) -> dict[str, np.ndarray]:
    """Angles of every coupled joint (``q = multiplier * q_source + offset``) from ``angles`` (..., J).

    ``names`` are the columns of ``angles``. Returns ``{coupled joint name: array (...,)}``.
    """
    index = {n: i for i, n in enumerate(names)}
    out = {}
    for c in robot.config.coupled:
        if c.source in index:
            out[c.name] = c.multiplier * np.asarray(angles)[..., index[c.source]] + c.offset
    return out


def coupled_source(robot: Robot) -> dict[str, tuple[str, float, float]]:
    """``{coupled joint: (source joint, multiplier, offset)}``."""
    return {c.name: (c.source, c.multiplier, c.offset) for c in robot.config.coupled}


# --- make_safe ---------------------------------------------------------------------------------
def make_safe(
    robot: Robot,
    trajectory: Trajectory | np.ndarray,
    *,
    fps: float = FPS,
    margin_rad: float | None = None,
    velocity_fraction: float | None = None,
    acceleration_time_s: float | None = None,
    ramps: bool = True,
    first_time_s: float = FIRST_KEY_TIME_S,
) -> Trajectory:
    """A safe, uniformly sampled (``fps``) version of ``trajectory``.

    ``trajectory`` is a :class:`Trajectory` (any joint order; coupled joint columns are dropped, the
    source wins) or a raw array (T, J) of angles in rad at ``fps`` in ``robot.joint_names`` order,
    which may hold NaN or inf. Steps, in order: invalid values held, angles clipped ``margin_rad``
    inside the limits, isolated spikes (faster than the velocity limit allows) replaced by the
    local median, ramps from and back to the stand pose (:func:`add_ramps`, if ``ramps``), then a
    velocity- and acceleration-limited tracking filter run forwards and backwards and averaged
    (position, velocity and acceleration bounds are convex, so the average keeps them). Frames
    before ``first_time_s`` are dropped; music timing is kept (the ramp in blends into the first
    seconds of the dance rather than delaying it; the ramp out is appended).

    Returns a Trajectory with ``metadata["safety"]`` reporting what was changed.
    """
    limits = SafetyLimits.for_robot(robot, margin_rad, velocity_fraction, acceleration_time_s)
    if not fps > 0:
        raise SafetyError(f"fps must be positive, got {fps}")
    dt = 1.0 / fps
    times, angles, metadata = _as_arrays(robot, trajectory, fps)
    angles, invalid = _hold_invalid(angles, robot.stand_pose)
    grid_times, grid = _uniform(times, angles, fps)

    clipped = int(np.count_nonzero((grid < limits.lower) | (grid > limits.upper)))
    grid = np.clip(grid, limits.lower, limits.upper)
    grid, spikes = _despike(grid, limits.velocity * dt)

    report: dict[str, Any] = {"invalid_values": invalid, "clipped_values": clipped, "spikes_removed": spikes,
                              "margin_rad": limits.margin_rad, "velocity_fraction": limits.velocity_fraction,
                              "fps": fps}
    base = Trajectory(robot.joint_names, grid_times, grid, {})
    if ramps:
        ramped = add_ramps(robot, base)
        report.update(ramped.metadata.get("ramps", {}))
        grid_times, grid = ramped.times, ramped.angles

    limited = track_both_ways(grid, dt, limits)
    report["max_change_rad"] = float(np.max(np.abs(limited - grid))) if grid.size else 0.0
    keep = grid_times >= first_time_s - _TIME_EPS
    if not keep.any():  # a dance shorter than the first key time: one frame at first_time_s
        keep[-1] = True
        grid_times = grid_times.copy()
        grid_times[-1] = first_time_s
    out = Trajectory(robot.joint_names, grid_times[keep], limited[keep],
                     {**metadata, "safety": report})
    problems = check_safe(robot, out, margin_rad=min(CHECK_MARGIN_RAD, limits.margin_rad),
                          acceleration_time_s=acceleration_time_s, from_stand=ramps)
    if problems:  # a bug, not bad input: the filter is built to satisfy every bound
        raise SafetyError(f"make_safe could not make the dance safe ({problems[0]}); report this")
    return out


def add_ramps(robot: Robot, trajectory: Trajectory, *, speed_fraction: float = RAMP_SPEED_FRACTION,
              min_ramp_s: float = MIN_RAMP_S, max_ramp_s: float = MAX_RAMP_S, hold_s: float = HOLD_S) -> Trajectory:
    """Blend in from the stand pose and append a ramp back to it, sized by the velocity limits.

    ``trajectory`` must be uniformly sampled, starting at 0 s (as :func:`make_safe` builds it).
    Ramp in: over the first ``R_in`` s the angles are ``stand + s(t/R_in) (q(t) - stand)`` with
    the smootherstep ``s`` (zero speed and acceleration at both ends), so the dance keeps its
    timing. Ramp out: appended after the last frame, from the last pose to the stand pose in
    ``R_out`` s, then ``hold_s`` of stand. Each ramp lasts ``1.875 * max_j |delta_j| /
    (speed_fraction * v_j)`` (the smootherstep's peak slope is 1.875), clipped to
    [``min_ramp_s``, ``max_ramp_s``]. Returns a Trajectory whose ``metadata["ramps"]`` gives both
    durations in s.
    """
    traj = trajectory.reorder(robot.joint_names)
    times, angles = traj.times, traj.angles
    if traj.frames > 1:
        steps = np.diff(times)
        dt = float(steps.mean())
        if np.max(np.abs(steps - dt)) > 1e-6:
            raise SafetyError("add_ramps needs a uniformly sampled trajectory; resample it first")
    else:
        dt = 1.0 / FPS
    stand = robot.stand_pose
    speed = robot.velocity_limit * speed_fraction

    def duration(delta: np.ndarray) -> float:
        need = float(np.max(_SMOOTHERSTEP_MAX_SLOPE * np.abs(delta) / speed)) if delta.size else 0.0
        return float(np.clip(need, min_ramp_s, max_ramp_s))

    window = times <= times[0] + max_ramp_s
    ramp_in = duration(np.max(np.abs(angles[window] - stand), axis=0))
    weight = _smootherstep((times - times[0]) / ramp_in)[:, None]
    blended = stand + weight * (angles - stand)

    last = blended[-1]
    ramp_out = duration(last - stand)
    n_out = max(1, int(math.ceil(ramp_out / dt - 1e-9)))
    n_hold = max(1, int(math.ceil(hold_s / dt - 1e-9)))
    u = np.arange(1, n_out + 1) / n_out
    out_angles = last + _smootherstep(u)[:, None] * (stand - last)
    hold = np.repeat(stand[None, :], n_hold, axis=0)
    extra_times = times[-1] + dt * np.arange(1, n_out + n_hold + 1)
    return Trajectory(
        robot.joint_names,
        np.concatenate([times, extra_times]),
        np.concatenate([blended, out_angles, hold]),
        {**traj.metadata, "ramps": {"ramp_in_s": round(ramp_in, 6), "ramp_out_s": round(ramp_out, 6)}},
    )


# --- check_safe ---------------------------------------------------------------------------------
def check_safe(
    robot: Robot,
    trajectory: Trajectory,
    *,
    margin_rad: float = CHECK_MARGIN_RAD,
    acceleration: bool = True,
    acceleration_time_s: float | None = None,
    from_stand: bool = True,
    first_time_s: float = FIRST_KEY_TIME_S,
    min_spacing_s: float | None = None,
    start_pose: np.ndarray | None = None,
    velocity_limit: np.ndarray | None = None,
) -> list[str]:
    """Problems that make ``trajectory`` unsafe for ``robot``; an empty list means safe.

    Checks: every robot joint present; finite values; first time >= ``first_time_s``; times
    strictly increasing (and at least ``min_spacing_s`` apart, if given); angles at least
    ``margin_rad`` inside the limits (:func:`margin_bounds`: the stand pose is always allowed);
    speed between consecutive frames within ``robot.velocity_limit`` (or ``velocity_limit`` (J,)),
    including the move from the start pose (``start_pose``, default the stand pose) at 0 s to the
    first frame when ``from_stand``; acceleration within :func:`acceleration_limit` if
    ``acceleration``; coupled joint columns, when present, equal to their source. At most one
    message per joint and kind.
    """
    missing = [n for n in robot.joint_names if n not in trajectory.joint_names]
    if missing:
        return [f"joints {missing} are missing"]
    traj = trajectory.reorder(robot.joint_names)
    times, angles = trajectory.times, traj.angles
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(angles))):
        return ["NaN or infinite values"]
    problems = _timing_problems(times, first_time_s, min_spacing_s)
    if not _increasing(times):
        return problems
    problems += _position_problems(robot, times, angles, margin_rad)
    vmax = robot.velocity_limit if velocity_limit is None else np.asarray(velocity_limit, dtype=np.float64)
    start = None
    if from_stand:
        start = robot.stand_pose if start_pose is None else np.asarray(start_pose, dtype=np.float64)
    problems += _speed_problems(robot, times, angles, vmax, start)
    if acceleration:
        problems += _acceleration_problems(robot, times, angles, acceleration_time_s)
    return problems + _coupling_problems(robot, trajectory)


def _increasing(times: np.ndarray) -> bool:
    """Whether ``times`` (T,) s increase strictly (one frame or none always does)."""
    return times.size < 2 or bool(np.all(np.diff(times) > 0))


def _timing_problems(times: np.ndarray, first_time_s: float, min_spacing_s: float | None) -> list[str]:
    """The first frame before ``first_time_s``; times (T,) s not strictly increasing, or (if they are)
    closer than ``min_spacing_s``."""
    problems: list[str] = []
    if times[0] < first_time_s - _TIME_EPS:
        problems.append(f"first frame at {times[0]:.4f} s, before {first_time_s} s")
    if times.size < 2:
        return problems
    gaps = np.diff(times)
    if np.any(gaps <= 0):
        i = int(np.argmax(gaps <= 0))
        problems.append(f"times not strictly increasing at {times[i + 1]:.4f} s")
    elif min_spacing_s is not None and np.any(gaps < min_spacing_s - 1e-6):
        i = int(np.argmax(gaps < min_spacing_s - 1e-6))
        problems.append(f"frames {gaps[i]:.4f} s apart at {times[i + 1]:.4f} s, closer than {min_spacing_s} s")
    return problems


def _position_problems(robot: Robot, times: np.ndarray, angles: np.ndarray, margin_rad: float) -> list[str]:
    """Angles (T, J) rad less than ``margin_rad`` inside the limits (:func:`margin_bounds`): one message
    per joint and side."""
    lower, upper = margin_bounds(robot, margin_rad)
    lower, upper = lower - 1e-9, upper + 1e-9
    problems = []
    for j, name in enumerate(robot.joint_names):
        for mask, side, limit in ((angles[:, j] < lower[j], "below lower", robot.lower[j]),
                                  (angles[:, j] > upper[j], "above upper", robot.upper[j])):
            if mask.any():
                i = int(np.argmax(mask))
                problems.append(f"{name}: {angles[i, j]:.4f} rad at {times[i]:.3f} s is {side} limit {limit:.4f} "
                                f"less margin {margin_rad} ({int(mask.sum())} frames)")
    return problems


def _speed_problems(robot: Robot, times: np.ndarray, angles: np.ndarray, vmax: np.ndarray,
                    start: np.ndarray | None) -> list[str]:
    """Speeds (rad/s) between consecutive frames of ``angles`` (T, J) above ``vmax`` (J,), the move from
    ``start`` (J,) at 0 s to the first frame included when given: one message per joint."""
    pos, t = angles, times
    if start is not None:
        pos = np.vstack([start[None, :], angles])
        t = np.concatenate([[0.0], times])
    if not (t.size > 1 and np.all(np.diff(t) > 0)):
        return []
    speed = np.abs(np.diff(pos, axis=0)) / np.diff(t)[:, None]
    return _per_joint(speed > vmax * (1 + 1e-6) + 1e-6, lambda i, j: (
        f"{robot.joint_names[j]}: speed {speed[i, j]:.3f} rad/s at {t[i + 1]:.3f} s above limit {vmax[j]:.3f}"))


def _acceleration_problems(robot: Robot, times: np.ndarray, angles: np.ndarray,
                           acceleration_time_s: float | None) -> list[str]:
    """Accelerations (rad/s^2, central differences of ``angles`` (T, J)) above
    :func:`acceleration_limit` (J,): one message per joint."""
    if times.size <= 2:
        return []
    amax = acceleration_limit(robot, acceleration_time_s)
    vel = np.diff(angles, axis=0) / np.diff(times)[:, None]
    mid = 0.5 * (times[2:] - times[:-2])
    acc = np.abs(np.diff(vel, axis=0)) / mid[:, None]
    return _per_joint(acc > amax * (1 + 1e-4) + 1e-3, lambda i, j: (
        f"{robot.joint_names[j]}: acceleration {acc[i, j]:.1f} rad/s^2 at {times[i + 1]:.3f} s "
        f"above limit {amax[j]:.1f}"))


def _per_joint(over: np.ndarray, message: Callable[[int, int], str]) -> list[str]:
    """One problem per joint j with a True in ``over`` (N, J): ``message(i, j)`` of its first row i, and
    the count of its rows."""
    return [f"{message(int(np.argmax(over[:, j])), j)} ({int(over[:, j].sum())} frames)"
            for j in np.flatnonzero(over.any(axis=0))]


def _coupling_problems(robot: Robot, trajectory: Trajectory) -> list[str]:
    """Coupled joint columns of ``trajectory``, where present, that do not follow their source."""
    names = trajectory.joint_names
    problems = []
    for cname, (source, mult, offset) in coupled_source(robot).items():
        if cname in names:
            col = trajectory.angles[:, names.index(cname)]
            want = mult * trajectory.angles[:, names.index(source)] + offset
            if np.max(np.abs(col - want)) > 1e-6:
                problems.append(f"{cname} does not follow {source} (coupled joint)")
    return problems


def require_safe(robot: Robot, trajectory: Trajectory, what: str = "the dance", **kwargs: Any) -> None:
    """Raise :class:`SafetyError` listing the problems if :func:`check_safe` finds any."""
    problems = check_safe(robot, trajectory, **kwargs)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise SafetyError(f"{what} is not safe for {robot.name}: {problems[0]}{more}; "
                          "run it through choreo.motion.safety.make_safe first")


# --- internals ----------------------------------------------------------------------------------
def _as_arrays(robot: Robot, trajectory: Trajectory | np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, dict]:
    if isinstance(trajectory, Trajectory):
        robot.check_joint_names(trajectory.joint_names)
        traj = trajectory.reorder(robot.joint_names)
        return traj.times, traj.angles.copy(), dict(traj.metadata)
    angles = np.array(trajectory, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != robot.dof or angles.shape[0] < 1:
        raise TrajectoryError(f"angles must have shape (frames, {robot.dof}) for robot {robot.name}, "
                              f"got {angles.shape}")
    return np.arange(angles.shape[0]) / fps, angles, {}


def _hold_invalid(angles: np.ndarray, stand: np.ndarray) -> tuple[np.ndarray, int]:
    """Replace NaN/inf (T, J) by the last valid value of the joint, or ``stand`` before the first."""
    bad = ~np.isfinite(angles)
    count = int(bad.sum())
    if not count:
        return angles, 0
    out = angles.copy()
    T = angles.shape[0]
    idx = np.where(~bad, np.arange(T)[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    cols = np.broadcast_to(np.arange(angles.shape[1]), angles.shape)
    held = np.where(idx >= 0, angles[np.maximum(idx, 0), cols], stand[None, :])
    out[bad] = held[bad]
    return out, count


def _uniform(times: np.ndarray, angles: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Angles on the grid ``k / fps`` from 0 s to the last time (linear, held outside the samples)."""
    end = max(float(times[-1]), 0.0)
    n = int(math.floor(end * fps + 1e-9)) + 1
    grid = np.arange(n) / fps
    if times.size == 1:
        return grid, np.repeat(angles, n, axis=0)
    if n == times.size and np.allclose(times, grid, atol=1e-9, rtol=0):
        return grid, angles
    out = np.empty((n, angles.shape[1]))
    for j in range(angles.shape[1]):
        out[:, j] = np.interp(grid, times, angles[:, j])
    return grid, out


def _despike(angles: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, int]:
    """Replace samples farther than ``2 * step`` (J,) from their 5-frame median by the median.

    A trajectory within the velocity limit (``step`` = v_max * dt) is never changed: every sample
    of the window lies within ``2 * step`` of the centre sample, so their median does too.
    """
    if angles.shape[0] < 3:
        return angles, 0
    med = median_filter(angles, size=(5, 1), mode="nearest")
    spike = np.abs(angles - med) > 2 * step[None, :] + 1e-12
    if not spike.any():
        return angles, 0
    return np.where(spike, med, angles), int(spike.sum())


def _smootherstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def limit_dynamics(robot: Robot, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
    """``angles`` (T, J) rad (``robot.joint_names`` order, ``fps`` frames/s) tracked inside
    :func:`make_safe`'s default bounds: the joint limits less its margin, the velocity and the
    acceleration bounds. No ramps; the same shape."""
    return track_both_ways(np.asarray(angles, dtype=np.float64), 1.0 / fps, SafetyLimits.for_robot(robot))


#: :func:`resafe_near` tracks this long (s) on either side of a change, for the filter to settle.
SETTLE_S = 0.5


def resafe_near(robot: Robot, base: Trajectory, changed: Trajectory, first: int, last: int) -> Trajectory | None:
    """``make_safe`` (no ramps, the default bounds) of ``changed``, a dance on ``base``'s frames that
    equals the safe ``base`` outside frames ``first``..``last`` (a repair's candidate): ``base`` with
    only that stretch, :data:`SETTLE_S` on either side, clipped and tracked again
    (:func:`choreo.motion.tracking.retrack_between`); the frames outside it stay ``base``'s bit for bit.
    None where that does not settle or is not safe: then use :func:`make_safe`."""
    if not np.array_equal(base.times, changed.times) or base.frames < 3:
        return None
    limits = SafetyLimits.for_robot(robot)
    dt = float(np.median(np.diff(base.times)))
    ref = np.clip(changed.reorder(robot.joint_names).angles, limits.lower, limits.upper)
    angles = retrack_between(base.reorder(robot.joint_names).angles, ref, first, last, dt, limits,
                             max(1, round(SETTLE_S / dt)))
    if angles is None:
        return None
    out = Trajectory(robot.joint_names, base.times, angles, dict(base.metadata))
    problems = check_safe(robot, out, margin_rad=min(CHECK_MARGIN_RAD, limits.margin_rad), from_stand=False)
    return None if problems else out

