"""The floor reaction a dance asks of two planted feet, and the upper body held back where they cannot give it.

Two planted feet keep a robot up only while the floor can push back as the dance asks:

- **tip**: the zero-moment point (ZMP, :func:`zmp_of`; the formula is in :mod:`choreo.body.balance`)
  must stay inside the soles' support polygon, else the robot rolls over a sole's edge;
- **twist**: the vertical moment about the CoM, ``tau_z = dL_z/dt`` (N m, ``L`` the angular momentum
  about the CoM), must stay within what friction gives, about ``mu m g r`` for friction coefficient
  ``mu``, weight ``m g`` and feet ``r`` from the middle between them; beyond it the feet turn on the floor.

The balance filter keeps the ZMP with the legs, but the legs' reach is bounded and nothing they do
on planted feet takes a twist off. Heavy, fast arms and a turning waist ask for more than both: on
Unitree G1 (34 kg) the dancer's full motion outside the legs asks for up to 38 N m of twist (95th
percentile, DANCE_C_4) where friction (``mu = 1``) gives about 52 N m and, with the legs frozen, its
feet turned 20-30 deg and it fell 6-17 s into 8 of 8 training dances (measured 2026-12-24).

:class:`ReactionLimit` measures, per frame, the *demand*: the ZMP's offset from the reference's
over the allowed half-extents (``TIP_SHARE`` of the room to the polygon's edge, per axis) and the
twist over the allowed twist (``TWIST_SHARE`` of ``mu m g r``), as a (T, 3) array whose norm is at
most 1 where the feet can hold the frame. :meth:`ReactionLimit.shares` gives the factor ``k(t)`` in
[0, 1] on the deviation of the joints outside the legs from the base pose that brings each frame
within bounds (linear in ``k`` between the dance and its upper body at the base), held over
``HOLD_S`` either side and smoothed, so the arms slow down around the moments the feet cannot
hold instead of the whole dance being scaled down. :class:`choreo.body.balance.DanceStabilizer`
iterates it with the planted feet and the balance filter.

Every bound comes from the model: the soles' polygon (:func:`placed_soles`: the flat soles of the
stand pose where the reference pose puts the feet), the robot's mass, the floor's friction. Angles
are the robot's J joints (``robot.joint_names`` order), rad, at ``fps`` frames/s; positions in m in
the frame of ``robot.data_at(reference)``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.ndimage import minimum_filter1d

from choreo.body.support import leg_mask
from choreo.motion.trajectory import FPS
from choreo.robot.geometry import convex_hull, sole_points
from choreo.robot.kinematics import Kinematics
from choreo.robot.model import Robot
from choreo.robot.scene import FLOOR_NAME
from choreo.signal import gaussian_low_pass

GRAVITY = 9.81  # m/s^2


def zmp_of(kin: Kinematics, com: np.ndarray, momentum: np.ndarray, fps: float) -> np.ndarray:
    """The ZMP (T, 2) m of a CoM path (T, 3) m and the angular momentum about it (T, 3) kg m^2/s
    (``kin`` gives the total mass), floor at z = 0."""
    if len(com) < 3:
        return com[:, :2].copy()
    dt = 1.0 / fps
    acceleration = np.gradient(np.gradient(com, dt, axis=0), dt, axis=0)
    torque = np.gradient(momentum, dt, axis=0)
    mass = kin.mass.sum()
    support = acceleration[:, 2] + GRAVITY
    x = com[:, 0] - com[:, 2] * acceleration[:, 0] / support - torque[:, 1] / (mass * support)
    y = com[:, 1] - com[:, 2] * acceleration[:, 1] / support + torque[:, 0] / (mass * support)
    return np.stack([x, y], axis=1)


TIP_SHARE = 0.6
"""The ZMP may use this share of the room from the reference's ZMP to the support polygon's edge (per axis)."""
TWIST_SHARE = 0.25
"""The twist may reach this share of ``mu m g r``: the feet's friction couple shrinks as the weight
moves onto one foot, and a foot that has begun to turn holds less (on G1 0.25 kept 8 of 8 training
dances standing at the dancer's full motion, 0.35 kept 6)."""
SERVO_SMOOTHING_S = 0.03
"""s, the Gaussian sigma the demand's motion is low-passed by: position servos do not follow the kinks of
a command (G's output is linear between its 25 fps frames, and each kink asks for an impulse of
acceleration); on a G1 dance of G's the kinks doubled the demand (twist 95th percentile 7.3 of the
bound against 3.0 low-passed by 20 ms)."""
HOLD_S = 0.15
"""A held-back frame holds its factor this long either side (s), so the arms ease off before the peak."""
SMOOTH_S = 0.08
"""The factor's Gaussian smoothing (sigma, s)."""


ZMP_REACH = 2
"""Frames either side of a frame that its ZMP (:func:`zmp_of`) reads: the CoM's second difference of
central differences, the momentum's central difference of central differences of the bodies."""
MAX_DEMAND = 1e3
"""The largest demand a frame is given (where the ZMP is undefined, it would be infinite)."""


def placed_soles(robot: Robot, reference: np.ndarray) -> np.ndarray:
    """The support polygon (K, 2) m of both soles as the stand pose has them (flat, :func:`sole_points`),
    carried by each foot to where ``reference`` (J,) puts it (``robot.data_at``: the robot upright on
    the floor, the frame of the ZMP). At a base pose whose feet are not both flat, the lowest points
    alone would be one foot's edge."""
    m, stand, placed = robot.mj_model, robot.stand_data, robot.data_at(reference)
    points = []
    for name in (robot.config.left_foot, robot.config.right_foot):
        body = m.body(name).id
        local = (sole_points(m, stand, [body]) - stand.xpos[body]) @ stand.xmat[body].reshape(3, 3)
        points.append((local @ placed.xmat[body].reshape(3, 3).T + placed.xpos[body])[:, :2])
    return convex_hull(np.vstack(points))


def _floor_friction(robot: Robot) -> float:
    """The floor's sliding friction coefficient (MuJoCo takes the larger of two geoms', so the least a contact has)."""
    m = robot.mj_model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_NAME)
    return float(m.geom_friction[floor, 0]) if floor >= 0 else 1.0


class ReactionLimit:
    """What a dance asks of the planted feet, and how far the upper body must be held back.

    Args:
        robot: the robot (its feet named in ``robot.toml``).
        reference: (J,) rad, the base pose the dance moves about, both soles flat on the floor.
        tip_share, twist_share: the bounds' shares of the room (module docstring).
        smoothing_s: s, the low-pass on the motion whose demand is measured (:data:`SERVO_SMOOTHING_S`).

    Attributes:
        centre: (2,) m, the reference's ZMP (the balance filter's target).
        half_extent: (2,) m, how far the ZMP may go from ``centre`` along x and y.
        twist_nm: N m, the twist allowed.
        upper: (J,) bool, the joints it scales (those outside the legs).
    """

    def __init__(self, robot: Robot, reference: np.ndarray, tip_share: float = TIP_SHARE,
                 twist_share: float = TWIST_SHARE, smoothing_s: float = SERVO_SMOOTHING_S) -> None:
        self.robot = robot
        self.smoothing_s = float(smoothing_s)
        self.reference = np.asarray(reference, dtype=np.float64).copy()
        self.upper = ~leg_mask(robot)
        self._kinematics = kin = Kinematics(robot, self.reference)
        polygon = placed_soles(robot, self.reference)
        still = np.repeat(self.reference[None], 5, axis=0)
        com, momentum = kin.centroidal(still, FPS)[0]
        self.centre = zmp_of(kin, com, momentum, FPS)[2]
        low, high = polygon.min(axis=0), polygon.max(axis=0)
        self.half_extent = tip_share * np.maximum(np.minimum(self.centre - low, high - self.centre), 1e-4)
        spread = max(0.5 * float(high[1] - low[1]), 1e-3)  # the feet's distance from the middle between them
        self.twist_nm = twist_share * _floor_friction(robot) * float(kin.mass.sum()) * GRAVITY * spread

    def demand(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """(T, 3): per frame the ZMP's offset from :attr:`centre` over :attr:`half_extent` (x, y) and
        the twist over :attr:`twist_nm`, of the motion low-passed by :data:`SERVO_SMOOTHING_S` as
        the servos make it; the feet hold a frame whose row has norm <= 1."""
        angles = gaussian_low_pass(np.asarray(angles, dtype=np.float64), self.smoothing_s * fps)
        com, momentum = self._kinematics.centroidal(angles, fps)[0]
        tip = (zmp_of(self._kinematics, com, momentum, fps) - self.centre) / self.half_extent
        twist = np.gradient(momentum[:, 2], 1.0 / fps) if len(angles) > 1 else np.zeros(len(angles))
        demand = np.column_stack([tip, twist / self.twist_nm])
        # where the CoM falls at g the ZMP is undefined (infinite): a demand no factor meets, but finite
        return np.nan_to_num(np.clip(demand, -MAX_DEMAND, MAX_DEMAND), nan=MAX_DEMAND)

    def reach_frames(self, fps: float = FPS) -> int:
        """How many frames either side of a frame its :meth:`demand` reads (the low-pass, then the
        CoM's second and the momentum's first central differences)."""
        return int(np.ceil(3.0 * self.smoothing_s * fps)) + ZMP_REACH

    def scaled(self, angles: np.ndarray, share: np.ndarray) -> np.ndarray:
        """``angles`` (T, J) with the upper body's deviation from the reference times ``share`` (T,)."""
        out = np.array(angles, dtype=np.float64)
        deviation = out[:, self.upper] - self.reference[self.upper]
        out[:, self.upper] = self.reference[self.upper] + np.asarray(share)[:, None] * deviation
        return out

    def shares(self, at_share: np.ndarray, at_zero: np.ndarray, share: np.ndarray, fps: float = FPS) -> np.ndarray:
        """The factor (T,) in [0, ``share``] for the upper body, from the demand (T, 3) of the dance
        with its upper body at ``share`` (T,) (``at_share``) and at the reference (``at_zero``):
        taking the demand as linear in the factor between the two, the largest factor that keeps a
        frame within bounds (where even the reference's upper body does not, the factor that comes
        nearest), then held over :data:`HOLD_S` and smoothed over :data:`SMOOTH_S`."""
        share = np.asarray(share, dtype=np.float64)
        slope = (at_share - at_zero) / np.maximum(share, 1e-9)[:, None]  # demand per unit of factor
        a, b, c = (slope ** 2).sum(1), 2 * (slope * at_zero).sum(1), (at_zero ** 2).sum(1) - 1.0
        within = (at_share ** 2).sum(1) <= 1.0
        if within.all():
            return share.copy()
        root = np.where(a > 1e-12, (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / np.maximum(2 * a, 1e-12), share)
        nearest = np.where(a > 1e-12, -b / np.maximum(2 * a, 1e-12), share)  # where no factor is within bounds
        best = np.where(c <= 0.0, root, nearest)
        factor = np.where(within, share, np.clip(best, 0.0, share))
        held = minimum_filter1d(factor, 2 * round(HOLD_S * fps) + 1, mode="nearest")
        smooth = gaussian_low_pass(held[:, None], SMOOTH_S * fps)[:, 0]
        return np.where(smooth > share - 1e-9, share, smooth)  # the filter's rounding is no change
