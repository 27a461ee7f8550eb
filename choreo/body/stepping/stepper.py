"""The stepping stage: :class:`Stepper` turns a dance (T, J) rad into one whose feet step where
the dance's go (:mod:`choreo.body.stepping`, steps 3 and 4), and :func:`knee_joints`, the knees its
guard keeps off their limits. Angles are in ``robot.joint_names`` order at ``fps`` frames/s; foot
poses (..., 4) x, y, z m and yaw rad; ZMPs and CoM paths (T, 2) m in the world.
"""

from __future__ import annotations

import mujoco
import numpy as np

from choreo.body.balance import _zmp, _zmp_many
from choreo.body.reaction import GRAVITY
from choreo.body.stepping.config import StepConfig
from choreo.body.stepping.feedforward import servo_feedforward
from choreo.body.stepping.feet import FootGeometry, relative_feet
from choreo.body.stepping.plan import DOUBLE, LEFT_STANDS, RIGHT_STANDS, StepPlan, _smooth_step, plan_steps
from choreo.body.stepping.pose import _into_frame, _rz
from choreo.body.stepping.resolve import _changed_frames, _grown, _patched, _widen
from choreo.body.support import MAX_STEP_RAD, _PlantedFeet, leg_mask, solve_support
from choreo.motion.safety import limit_dynamics
from choreo.motion.trajectory import FPS
from choreo.robot.kinematics import Kinematics, Placement
from choreo.robot.model import Robot
from choreo.signal import exponential_smoother, gaussian_low_pass

_ZMP_DIFFERENCE_FRAMES = 4  # how far the ZMP's finite differences reach (frames, each side)


def knee_joints(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The knees: per leg chain, the joint that moves the shin (``robot.toml`` ``[mapping]``
    ``left_shin``/``right_shin``, whose first body or site it turns).

    Returns:
        (K,) int joint indices and (K,) float the limit (rad) each knee bends towards: the one
        farther from 0 (a knee bends one way only). Empty when the mapping names no shin.
    """
    m = robot.mj_model
    names = robot.joint_names
    knees, limits = [], []
    for side, chain in (("left", "left_leg"), ("right", "right_leg")):
        segment = robot.config.mapping.get(f"{side}_shin")
        if segment is None:
            continue
        start = segment[0]
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, start) >= 0:
            body = m.body(start).id
        elif mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, start) >= 0:
            body = int(m.site(start).bodyid[0])
        else:
            continue
        for name in robot.chains.get(chain, ()):
            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) >= 0 and m.joint(name).bodyid[0] == body:
                j = names.index(name)
                lower, upper = robot.lower[j], robot.upper[j]
                knees.append(j)
                limits.append(upper if abs(upper) >= abs(lower) else lower)
                break
    return np.array(knees, dtype=int), np.array(limits, dtype=np.float64)



class Stepper:
    """Turns a dance into one that steps where its feet go (:mod:`choreo.body.stepping`).

    Args:
        robot: the robot (feet named in ``robot.toml``).
        base: (J,) rad, G's base pose (soles flat and coplanar): the robot starts on it.
        config: the :class:`StepConfig`.
        iterations: ZMP correction passes after the first solve.
        stride: frames between the solved ones (:func:`choreo.body.support.solve_support`).
        solver_iterations: Gauss-Newton iterations of each solve.
        feedforward: add :func:`servo_feedforward` around the swings.

    Attributes:
        last_plan: the :class:`StepPlan` of the last :meth:`apply` (None before).
        zmp_guard_m: m, the ZMP guard's threshold (``zmp_guard_ratio`` of the sole's width; 0: no guard).
        guard_rounds: how many times the last :meth:`apply` solved again (:attr:`zmp_guard_m`).
        last_zmp_error: (T,) m, :meth:`zmp_error` of the last :meth:`apply`'s final solve (None
            without the guard).
    """

    def __init__(self, robot: Robot, base: np.ndarray, config: StepConfig = StepConfig(), iterations: int = 2,
                 stride: int = 4, solver_iterations: int = 6, feedforward: bool = True) -> None:
        self.robot = robot
        self.feedforward = feedforward
        self.last_plan: StepPlan | None = None
        self.base = np.asarray(base, dtype=np.float64).copy()
        self.config = config
        self.iterations = int(iterations)
        self.stride = int(stride)
        self.solver_iterations = int(solver_iterations)
        self.legs = np.flatnonzero(leg_mask(robot))
        self.knees, self.knee_limits = knee_joints(robot)
        self.guard_rounds = 0
        self.last_zmp_error: np.ndarray | None = None
        self.geometry = FootGeometry(robot, self.base)
        self.zmp_guard_m = config.zmp_guard_ratio * self.geometry.sole_width
        self._kinematics = Kinematics(robot, self.base)
        still = np.repeat(self.base[None], 5, axis=0)
        g = self.geometry
        rest_zmp = _zmp(self._kinematics, still, FPS)[2]
        middle = 0.5 * (g.sole_centre_world(g.left[None], 0) + g.sole_centre_world(g.right[None], 1))[0]
        self.zmp_offset = _into_frame(rest_zmp - middle, g.left[3])
        com, _ = self._kinematics.centroidal(still, FPS)[0]
        self.tau_s = float(np.sqrt(com[2, 2] / GRAVITY))

    def plan(self, angles: np.ndarray, fps: float = FPS) -> StepPlan:
        """The :class:`StepPlan` for ``angles`` (T, J)."""
        angles = np.asarray(angles, dtype=np.float64)
        keys = np.arange(0, len(angles), self.config.grid)
        desired = relative_feet(self.robot, angles[keys])
        return plan_steps(self.geometry, desired, len(angles), self.config, fps, self.zmp_offset)

    def _constraint(self, plan: StepPlan, com: np.ndarray) -> _PlantedFeet:
        """The per-frame targets of :func:`solve_support` for ``plan`` and a CoM path (T, 2) in the world."""
        g = self.geometry
        offset_left, offset_right = g.level_offset
        relative = plan.relative()
        position = relative[:, :3] @ offset_left.T
        rotation = offset_left @ _rz(relative[:, 3]) @ offset_right.T
        middle = 0.5 * (plan.left[:, :2] + plan.right[:, :2])
        com_left = _into_frame(com - middle, plan.left[:, 3])
        constraint = _PlantedFeet(self.robot, self.base, com=True, com_frame=offset_left)
        constraint.set_targets(position, rotation, com_left)
        return constraint

    def placement(self, plan: StepPlan, foot: int | None = None) -> Placement:
        """Per frame, the foot that places the robot in the world and its pose there: ``foot`` 0
        (left) or 1 (right) throughout, or by default the standing one (the left in double support)."""
        g = self.geometry
        right = plan.support == RIGHT_STANDS if foot is None else np.full(len(plan.support), foot == 1)
        ids = np.where(right, g.right_body, g.left_body)
        pose = np.where(right[:, None], plan.right, plan.left)
        offsets = np.where(right[:, None, None], g.level_offset[1], g.level_offset[0])
        rotation = _rz(pose[:, 3]) @ np.swapaxes(offsets, -1, -2)
        return ids, rotation, pose[:, :3].copy()

    def zmp(self, angles: np.ndarray, plan: StepPlan, fps: float = FPS) -> np.ndarray:
        """The ZMP (T, 2) m of ``angles`` (T, J) played with the feet where ``plan`` has them: the
        robot placed by each foot in turn, the two blended by the share of the weight each carries
        (no jump where the standing foot changes, should the feet be a little off the plan)."""
        angles = np.asarray(angles, dtype=np.float64)
        share = self.right_share(plan)[:, None]
        if not (share > 0).any():
            return _zmp(self._kinematics, angles, fps, self.placement(plan, 0))
        by_left, by_right = _zmp_many(self._kinematics, angles, fps, [self.placement(plan, 0), self.placement(plan, 1)])
        return (1.0 - share) * by_left + share * by_right

    def apply(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """``angles`` (T, J) rad with the legs stepping: inside the joint limits."""
        angles = np.asarray(angles, dtype=np.float64)
        if self.legs.size == 0 or len(angles) < 3:
            return np.clip(angles, self.robot.lower, self.robot.upper)
        source = self.cap_knees(angles)
        plan = self.plan(source, fps)
        out, plan = self._guarded(source, plan, self._solve(source, plan, fps), fps)
        self.last_plan = plan
        return self._finished(out, plan, fps)

    def _guarded(self, source: np.ndarray, plan: StepPlan, out: np.ndarray, fps: float) -> tuple[np.ndarray, StepPlan]:
        """The ZMP guard (:attr:`zmp_guard_m`) on ``out`` (T, J), the solve of ``source`` (T, J) and
        ``plan``: where the solve's ZMP strays, the legs calmed and solved again (the frames the change
        reaches only), up to ``zmp_guard_rounds`` times. Returns the result and its plan; sets
        :attr:`guard_rounds` and :attr:`last_zmp_error`."""
        config = self.config
        self.guard_rounds = 0
        guarded = self.zmp_guard_m > 0
        self.last_zmp_error = self.zmp_error(out, plan, fps) if guarded else None
        solve_reach = self._solve_reach(fps)
        error_reach = _ZMP_DIFFERENCE_FRAMES + int(np.ceil(3.0 * config.zmp_guard_sigma_s * fps))  # + the low-pass
        for _ in range(config.zmp_guard_rounds if guarded else 0):
            over = self.last_zmp_error > self.zmp_guard_m
            if not over.any():
                break
            calmed = self._calmed(source, over, fps)
            new_plan = self.plan(calmed, fps)
            # only what the change can reach is solved again; elsewhere the result would be the same
            changed = _changed_frames(source, calmed, plan, new_plan)
            out = _patched(out, changed, solve_reach, self.stride,
                           lambda a, b: self._solve(calmed[a:b], new_plan.frames(a, b), fps))
            self.last_zmp_error = _patched(self.last_zmp_error, _grown(changed, solve_reach), error_reach, 1,
                                           lambda a, b: self.zmp_error(out[a:b], new_plan.frames(a, b), fps))
            source, plan = calmed, new_plan
            self.guard_rounds += 1
        return out, plan

    def _calmed(self, source: np.ndarray, over: np.ndarray, fps: float) -> np.ndarray:
        """A copy of ``source`` (T, J) with the legs drawn ``zmp_guard_share`` of the way to the base
        pose around the frames ``over`` (T,) bool (widened by ``zmp_guard_widen_s``, edges low-passed)."""
        config = self.config
        weight = config.zmp_guard_share * _widen(over, round(config.zmp_guard_widen_s * fps), 4 * config.zmp_guard_sigma_s * fps)
        base = self.base[self.legs]
        calmed, drawn = source.copy(), np.flatnonzero(weight > 0)
        calmed[np.ix_(drawn, self.legs)] = base + (1.0 - weight[drawn, None]) * (source[np.ix_(drawn, self.legs)] - base)
        return calmed

    def _finished(self, out: np.ndarray, plan: StepPlan, fps: float) -> np.ndarray:
        """``out`` (T, J), the solve that follows ``plan``, with its legs low-passed, the servo
        feedforward added around the swings and the legs kept inside the exporter's speed limits."""
        config = self.config
        out[:, self.legs] = gaussian_low_pass(out[:, self.legs], config.leg_smoothing_s * fps)
        if self.feedforward:
            weight = self.feedforward_weight(plan, fps)
            sigma = config.feedforward_smoothing_s * fps
            ahead = servo_feedforward(self.robot, gaussian_low_pass(out, sigma), self.placement(plan),
                                      self.right_share(plan), fps, frames=np.flatnonzero(weight > 0))
            out[:, self.legs] += weight[:, None] * gaussian_low_pass(ahead[:, self.legs], sigma)
            np.clip(out, self.robot.lower, self.robot.upper, out=out)
        if config.dynamics_limited:
            out[:, self.legs] = limit_dynamics(self.robot, out, fps)[:, self.legs]
        return out

    def cap_knees(self, angles: np.ndarray) -> np.ndarray:
        """A copy of ``angles`` (T, J) with the knees kept ``knee_margin_rad`` from the limit they bend to."""
        out = np.array(angles, dtype=np.float64)
        margin = self.config.knee_margin_rad
        if margin > 0 and self.knees.size:
            bound = self.knee_limits - np.sign(self.knee_limits) * margin
            bent = np.sign(self.knee_limits) * (out[:, self.knees] - bound) > 0
            out[:, self.knees] = np.where(bent, bound, out[:, self.knees])
        return out

    def zmp_error(self, angles: np.ndarray, plan: StepPlan, fps: float = FPS) -> np.ndarray:
        """(T,) m: how far the multibody ZMP of ``angles`` (T, J) is from ``plan``'s, low-passed
        over ``zmp_guard_sigma_s``."""
        error = gaussian_low_pass(self.zmp(angles, plan, fps) - plan.zmp, self.config.zmp_guard_sigma_s * fps)
        return np.linalg.norm(error, axis=1)

    def _solve_reach(self, fps: float) -> int:
        """Frames over which a change of the input or the plan can move :meth:`_solve`'s result:
        per ZMP pass the CoM smoother's half-width, the solve's stride and the ZMP's differences."""
        smoother = int(np.ceil(6.0 * self.tau_s * fps))
        return (self.iterations + 1) * (smoother + self.stride + _ZMP_DIFFERENCE_FRAMES)

    def _solve(self, angles: np.ndarray, plan: StepPlan, fps: float) -> np.ndarray:
        """The legs of ``angles`` (T, J) that follow ``plan`` (before the low-pass, the feedforward
        and the speed limits)."""
        com = exponential_smoother(plan.zmp, self.tau_s * fps)
        out = solve_support(self.robot, angles, self._constraint(plan, com), self.solver_iterations, self.stride,
                            self.config.limit_margin_rad, max_step=MAX_STEP_RAD)
        for _ in range(self.iterations):
            error = self.zmp(out, plan, fps) - plan.zmp
            com = com + exponential_smoother(-error, self.tau_s * fps)
            out = solve_support(self.robot, angles, self._constraint(plan, com), self.solver_iterations, self.stride,
                                self.config.limit_margin_rad, max_step=MAX_STEP_RAD)
        return out

    def feedforward_weight(self, plan: StepPlan, fps: float = FPS) -> np.ndarray:
        """(T,) in [0, 1]: 1 while a foot swings, rising and falling over ``feedforward_ramp_s``
        around it, 0 in the double support between (where the servos' sag is harmless)."""
        ramp = self.config.feedforward_ramp_s
        swinging = (plan.support != DOUBLE).astype(np.float64)
        if ramp <= 0:
            return np.ones_like(swinging)
        frames = np.arange(len(swinging))
        swing_frames = np.flatnonzero(swinging)
        if swing_frames.size == 0:
            return swinging
        # distance (frames) to the nearest swinging frame
        index = np.searchsorted(swing_frames, frames)
        before = np.abs(frames - swing_frames[np.clip(index - 1, 0, swing_frames.size - 1)])
        after = np.abs(swing_frames[np.clip(index, 0, swing_frames.size - 1)] - frames)
        distance = np.minimum(before, after) / (ramp * fps)
        return _smooth_step(np.clip(1.0 - distance, 0.0, 1.0))

    def right_share(self, plan: StepPlan) -> np.ndarray:
        """(T,) the share of the weight on the right foot: 0 or 1 in a swing; in double support
        where the planned ZMP lies between the soles' centres."""
        g = self.geometry
        on_left, on_right = g.sole_centre_world(plan.left, 0), g.sole_centre_world(plan.right, 1)
        across = on_right - on_left
        share = np.einsum("ti,ti->t", plan.zmp - on_left, across) / np.maximum(np.einsum("ti,ti->t", across, across), 1e-12)
        share = np.clip(share, 0.0, 1.0)
        share[plan.support == LEFT_STANDS] = 0.0
        share[plan.support == RIGHT_STANDS] = 1.0
        return share
