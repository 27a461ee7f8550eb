"""Balance: a zero-moment-point (ZMP) filter that keeps a dance's ground reaction under the feet.

The support map (:mod:`choreo.body.support`) keeps G's leg motion on two planted feet with the centre of
mass (CoM) fixed over them, to first order and *statically*. A robot that moves its arms and legs
fast also pushes on the floor: the point where the floor's reaction has no horizontal moment (the
ZMP) leaves the CoM's vertical, and where it nears a sole's edge the robot rocks and topples. This
module measures the ZMP of a joint trajectory and moves the CoM against it:

- :func:`centroidal_motion` gives, for angles (T, J), the CoM (T, 3) and the angular momentum
  about it (T, 3), with the left foot held where it is at a reference pose on the floor.
- :func:`zero_moment_point` (T, 2): where the ZMP falls on the floor, from the multibody
  formula (total mass m, CoM c, angular momentum L about it, floor at z = 0)::

      p_x = c_x - c_z c''_x / (c''_z + g) - L'_y / (m (c''_z + g))
      p_y = c_y - c_z c''_y / (c''_z + g) + L'_x / (m (c''_z + g))

- :class:`BalanceFilter` shifts the CoM horizontally by ``dc(t)`` through the two leg directions
  that move the CoM while the feet keep their relative pose. On the cart-table model a shift ``dc``
  moves the ZMP by ``dc - tau^2 dc''`` (``tau^2 = c_z / g``), so cancelling a ZMP error ``e`` needs
  ``dc - tau^2 dc'' = -e``, whose bounded solution is ``e`` convolved with the two-sided exponential
  ``exp(-|t| / tau) / (2 tau)`` (the whole dance is known in advance, so the filter may look ahead).
  It repeats this ``iterations`` times on the corrected dance.

  The map from a CoM shift to leg angles is the singularity-robust inverse of the CoM's Jacobian
  within those directions (:func:`choreo.body.support.robust_pinv`), damped below
  :data:`choreo.body.support.COM_REGION` times the CoM's height: a robot whose legs can hardly move the CoM one way
  (straight knees and no ankle roll: 0.005 m/rad against 0.55 the other way, 190 rad per m undamped)
  gives up that direction instead of throwing its legs; the map's gain is at most ``1 / (COM_REGION
  c_z)`` rad per m. Robots whose legs move the CoM well (NAO, OP2: every direction above 0.28 c_z
  per rad) get the plain inverse.

Angles are the robot's J independent joints (``robot.joint_names`` order), rad, at ``fps`` frames/s;
positions in m in the world frame of ``robot.data_at(reference)`` (z up, floor at 0). The CoM and the
momentum come from :class:`choreo.robot.kinematics.Kinematics` (:meth:`~choreo.robot.kinematics.Kinematics.centroidal`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.ndimage import maximum_filter1d

from choreo.body.reaction import GRAVITY, ZMP_REACH, ReactionLimit, zmp_of
from choreo.body.support import COM_REGION, leg_mask, plant_feet, robust_pinv, support_jacobians
from choreo.motion.servo_response import ServoResponse
from choreo.motion.trajectory import FPS
from choreo.robot.kinematics import Kinematics, Placement
from choreo.robot.model import Robot
from choreo.signal import exponential_smoother


def _zmp_many(kin: Kinematics, angles: np.ndarray, fps: float,
              placements: Sequence[Placement | None]) -> list[np.ndarray]:
    """The ZMP (T, 2) of ``angles`` (T, J) under each of ``placements`` (one kinematics pass)."""
    return [zmp_of(kin, com, momentum, fps) for com, momentum in kin.centroidal(angles, fps, placements)]


def _zmp(kin: Kinematics, angles: np.ndarray, fps: float, placement: Placement | None = None) -> np.ndarray:
    return _zmp_many(kin, angles, fps, [placement])[0]


def centroidal_motion(robot: Robot, angles: np.ndarray, reference: np.ndarray | None = None,
                      fps: float = FPS) -> tuple[np.ndarray, np.ndarray]:
    """CoM (T, 3) m and angular momentum about the CoM (T, 3) kg m^2/s of angles (T, J) at ``fps``,
    the left foot held where it is in ``reference`` (J,) (default: the stand pose) on the floor.
    Velocities are central differences; long songs are done in chunks (same result)."""
    kin = Kinematics(robot, reference)
    return kin.centroidal(np.asarray(angles, dtype=np.float64), fps)[0]


def zero_moment_point(robot: Robot, angles: np.ndarray, reference: np.ndarray | None = None,
                      fps: float = FPS) -> np.ndarray:
    """The ZMP (T, 2) m on the floor for angles (T, J) played with both soles planted (module
    docstring; the left foot as in :func:`centroidal_motion`)."""
    return _zmp(Kinematics(robot, reference), np.asarray(angles, dtype=np.float64), fps)


class BalanceFilter:
    """Moves the CoM of a dance so that its ZMP stays where the reference pose's is.

    Args:
        robot: the robot (its feet named in ``robot.toml``).
        reference: (J,) rad, the pose the dance moves about (G's base pose): its soles flat and
            coplanar, its ZMP the target, its Jacobians the map from CoM shifts to leg angles.
        iterations: correction passes (each measures the ZMP of the dance corrected so far).
        servo: the servos' response (:class:`choreo.motion.servo_response.ServoResponse`): if
            given, the filter measures the ZMP of the motion the servos make of the dance, not of
            the commands, and commands each CoM shift the servos' leg delay early. None: the
            commanded motion, as the filter did before (the shipped models).

    Attributes:
        com_to_legs: (L, 2) rad per m of horizontal CoM shift, the leg joints' change (module docstring).
        com_singular_values: (2,) m/rad, how far the legs' best and worst directions move the CoM per rad.
        com_height_m: the CoM's height at ``reference``.
        max_gain: rad per m, the largest gain of :attr:`com_to_legs` (at most ``1 / (COM_REGION c_z)``).
        max_error_m: the ZMP error a correction acts on is clipped to this length (m; the robot's
            height). Where a motion's vertical acceleration nears -g the ZMP is undefined, and
            measured it spikes by metres: smoothed, one such frame moved NAO's CoM by half a metre
            and its legs by a radian.
    """

    def __init__(self, robot: Robot, reference: np.ndarray, iterations: int = 1,
                 servo: ServoResponse | None = None) -> None:
        self.robot = robot
        self.reference = np.asarray(reference, dtype=np.float64).copy()
        self.iterations = int(iterations)
        self.legs = np.flatnonzero(leg_mask(robot))
        self.servo = servo
        self.lead_s = float(np.median(servo.delay_s[self.legs])) if servo is not None and self.legs.size else 0.0
        self._kinematics = Kinematics(robot, self.reference)
        still = np.repeat(self.reference[None], 5, axis=0)
        self.target = _zmp(self._kinematics, still, FPS)[2]
        com, _ = self._kinematics.centroidal(still, FPS)[0]
        self.com_height_m = float(com[2, 2])
        self.tau_s = float(np.sqrt(self.com_height_m / GRAVITY))
        self.com_to_legs, self.com_singular_values = self._com_to_legs()
        self.max_gain = float(np.linalg.norm(self.com_to_legs, 2)) if self.com_to_legs.size else 0.0
        self.max_error_m = robot.height_m

    def _com_to_legs(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, 2) rad per m: the leg motion that keeps the feet's relative pose and shifts the CoM,
        damped below ``COM_REGION`` of the CoM's height; and (2,) m/rad the CoM map's singular values."""
        if self.legs.size == 0:
            return np.zeros((0, 2)), np.zeros(2)
        feet, com = support_jacobians(self.robot, self.reference)
        _, singular, vt = np.linalg.svd(feet)
        null = vt[int((singular > 1e-6 * max(1.0, singular.max(initial=0.0))).sum()):].T  # (L, k)
        shift = com @ null  # (2, k) m per rad
        values = np.linalg.svd(shift, compute_uv=False)
        return null @ robust_pinv(shift, COM_REGION * self.com_height_m), values

    def reach_frames(self, fps: float = FPS) -> int | None:
        """How many frames either side of a frame its :meth:`apply` reads (the ZMP's differences,
        then the smoother's 6 tau, per iteration); None when that is unbounded (the servos' response)."""
        if self.servo is not None:
            return None
        return self.iterations * (ZMP_REACH + int(np.ceil(6.0 * self.tau_s * fps)))

    def zmp(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """The ZMP (T, 2) m of ``angles`` (T, J) (:func:`zero_moment_point`)."""
        return _zmp(self._kinematics, np.asarray(angles, dtype=np.float64), fps)

    def apply(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """``angles`` (T, J) rad with the leg joints moved so that the ZMP stays at the reference's
        (the feet's relative pose kept to first order); clipped to the joint limits."""
        out = np.array(angles, dtype=np.float64)
        if self.legs.size == 0 or len(out) < 3:
            return out
        lead = int(round(self.lead_s * fps))
        for _ in range(self.iterations):
            played = out if self.servo is None else self.servo.response(out, fps)
            error = self.zmp(played, fps) - self.target
            size = np.linalg.norm(error, axis=1, keepdims=True)
            error *= np.minimum(1.0, self.max_error_m / np.maximum(size, 1e-12))
            shift = exponential_smoother(-error, self.tau_s * fps)  # (T, 2) m
            if lead:  # commanded that early, the servos make the shift when the error comes
                shift = np.concatenate([shift[lead:], np.repeat(shift[-1:], min(lead, len(shift)), axis=0)])
            out[:, self.legs] += shift @ self.com_to_legs.T
            np.clip(out, self.robot.lower, self.robot.upper, out=out)
        return out


class DanceStabilizer:
    """The stages a generated dance passes outside G, in order: :func:`choreo.body.support.plant_feet`
    (both soles exactly where ``reference`` has them, the CoM over them) and the
    :class:`BalanceFilter` (the ZMP kept there while the dance moves); with ``limit``, both are
    repeated with the upper body held back where the feet cannot give the floor reaction the
    dance asks for (:class:`choreo.body.reaction.ReactionLimit`).

    Args:
        robot: the robot (its feet named in ``robot.toml``).
        reference: (J,) rad, G's base pose.
        plant: whether to plant the feet exactly.
        balance: whether to run the ZMP filter.
        plant_stride: frames between the solved ones (``plant_feet``'s ``stride``; 4 matches G's
            25 fps internal rate: the feet stay within 0.2 mm and 0.03 deg of exact on its dances).
        limit: whether to hold the upper body back where the tip or twist bounds are exceeded.
        limit_rounds: with ``limit``, how often the factor is refined on the dance it gives.
        servo: the balance filter's servo response (:class:`BalanceFilter`; None: the commands).

    Attributes:
        last_share: with ``limit``, the upper body's factor (T,) in [0, 1] on the last dance applied.
        last_over: with ``limit``, how many of its frames asked more than the bounds before it was held
            back: (tip, twist) (:class:`choreo.body.reaction.ReactionLimit`).
    """

    def __init__(self, robot: Robot, reference: np.ndarray, plant: bool = True, balance: bool = True,
                 plant_stride: int = 4, limit: bool = False, limit_rounds: int = 2,
                 servo: ServoResponse | None = None) -> None:
        self.robot = robot
        self.reference = np.asarray(reference, dtype=np.float64).copy()
        self.plant = plant
        self.plant_stride = int(plant_stride)
        self.balance = BalanceFilter(robot, self.reference, servo=servo) if balance else None
        self.limit = ReactionLimit(robot, self.reference) if limit and leg_mask(robot).any() else None
        self.limit_rounds = int(limit_rounds)
        self.last_share: np.ndarray | None = None
        self.last_over = (0, 0)

    def _stages(self, angles: np.ndarray, fps: float) -> np.ndarray:
        out = np.asarray(angles, dtype=np.float64)
        if self.plant:
            out = plant_feet(self.robot, out, self.reference, stride=self.plant_stride)
        return self.balance.apply(out, fps) if self.balance is not None else out

    def reach_frames(self, fps: float = FPS) -> int | None:
        """How many frames either side of a frame the stages and the reaction limit's demand read
        (the planted feet's key frames, the balance filter, the demand; None: unbounded)."""
        balance = 0 if self.balance is None else self.balance.reach_frames(fps)
        if balance is None or self.limit is None:
            return None
        return (self.plant_stride if self.plant else 0) + balance + self.limit.reach_frames(fps) + 2

    def _redo(self, angles: np.ndarray, frames: np.ndarray, out: np.ndarray, demand: np.ndarray,
              fps: float) -> None:
        """Write into ``out`` (T, J) and ``demand`` (T, 3) the stages' dance and its demand at the
        ``frames`` (T,) bool of ``angles`` (T, J), each stretch computed with :meth:`reach_frames`
        of its neighbours around it: the same values as the whole dance gives there, at the cost of
        the stretches alone."""
        reach, T = self.reach_frames(fps), len(angles)
        if reach is None or frames.mean() > 0.6:
            out[:], demand[:] = self._whole(angles, fps)
            return
        edges = np.flatnonzero(np.diff(np.r_[0, frames.astype(np.int8), 0]))
        stretches: list[list[int]] = []
        for a, b in zip(edges[::2], edges[1::2]):
            if stretches and a - stretches[-1][1] <= 2 * reach:  # their neighbourhoods overlap
                stretches[-1][1] = b
            else:
                stretches.append([a, b])
        stride = self.plant_stride if self.plant else 1
        for a, b in stretches:
            lo, hi = max(0, a - reach), min(T, b + reach)
            lo -= lo % max(stride, 1)  # the planted feet's key frames stay those of the whole dance
            part, part_demand = self._whole(angles[lo:hi], fps)
            out[a:b], demand[a:b] = part[a - lo:b - lo], part_demand[a - lo:b - lo]

    def _whole(self, angles: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
        out = self._stages(angles, fps)
        return out, self.limit.demand(out, fps)

    def apply(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """``angles`` (T, J) rad after the stages, inside the joint limits.

        With ``limit``, both stages run on the dance with its upper body at factor 1, at 0 and at
        each refined factor (planting the feet again each time: the CoM they keep moves with the
        arms; planted once, G1 fell on 2 of 8 training dances that stood this way). The upper body at
        0 is needed only where a frame is beyond the bounds, and a refined factor changes only some
        frames: those passes recompute the stretches they change (:meth:`_redo`)."""
        out = self._stages(angles, fps)
        if self.limit is None or len(out) < 3:
            return out
        limit = self.limit
        share = np.ones(len(out))
        self.last_share = share
        at_share = limit.demand(out, fps)
        self.last_over = (int((np.linalg.norm(at_share[:, :2], axis=1) > 1).sum()),
                          int((np.abs(at_share[:, 2]) > 1).sum()))
        if not any(self.last_over):  # within the bounds: nothing to hold back
            return out
        at_zero, known = at_share.copy(), np.zeros(len(out), dtype=bool)  # filled where a factor needs it
        reach = self.reach_frames(fps) or len(out)
        for _ in range(self.limit_rounds):
            needed = ((at_share ** 2).sum(1) > 1.0) & ~known
            if needed.any():
                self._redo(limit.scaled(angles, np.zeros(len(out))), needed, np.empty_like(out), at_zero, fps)
                known |= needed
            new = limit.shares(at_share, at_zero, share, fps)
            if np.array_equal(new, share):
                break
            changed = maximum_filter1d((new != share).astype(np.uint8), 2 * reach + 1) > 0  # what sees a change
            share = new
            self._redo(limit.scaled(angles, share), changed, out, at_share, fps)
        self.last_share = share
        return out
