"""Double support: leg motions that keep both soles flat on the floor and the centre of mass over them.

A robot played open-loop stands only while both feet stay flat where they are and its centre of
mass (CoM) stays over them. Most human leg motion does neither (steps, weight shifts onto one
foot), so played as is it topples the robot within a second. Yet much of it -- knee bends, hip
sway, torso pitch -- can be done on two planted feet. This module gives, about a pose, the
linear map that keeps the part of a leg motion that does not move the feet relative to each other
or the CoM sideways:

- :func:`flatten_feet` moves the leg joints of a pose so that both soles lie in one plane (the
  right foot's height, roll and pitch relative to the left foot are zero).
- :func:`support_projector` (J, J): identity on the joints outside the legs; on the legs, the
  projector onto the null space of the 8 x L Jacobian of (the right foot's pose in the left foot's
  frame, 6; the CoM's horizontal position relative to the feet, 2). A leg deviation ``d`` from the
  pose becomes ``P d``: to first order the feet keep their relative pose and the CoM its place.

Angles are the robot's J independent joints (``robot.joint_names`` order), rad; coupled joints
follow their source. Forward kinematics is MuJoCo's (``mj_kinematics``, ``mj_comPos``) with the
root fixed, rotation errors Pinocchio's ``log3``, and Jacobians are central finite differences. The arms' effect on the CoM is left
out on purpose: compensating it with the legs made the projected dances fall far more often
(docs/training.md, *Double support*).
"""

from __future__ import annotations

import mujoco
import numpy as np

from choreo.errors import RobotConfigError
from choreo.robot.model import Robot

LEG_CHAINS = ("left_leg", "right_leg")
_STEP = 1e-5  # rad, finite differences
_FLAT_TOLERANCE = 1e-7


class _FootFrames:
    """Relative foot pose and CoM of ``robot`` at given joint angles."""

    def __init__(self, robot: Robot) -> None:
        config = robot.config
        if not config.left_foot or not config.right_foot:
            raise RobotConfigError(f"robot {robot.name} names no feet ([feet] left/right in robot.toml)")
        self.robot = robot
        self.model = robot.mj_model
        self.data = mujoco.MjData(self.model)
        self.left = self.model.body(config.left_foot).id
        self.right = self.model.body(config.right_foot).id
        self.qpos_index = robot.qpos_index

    def measure(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right foot position (3,) m and rotation (3, 3) in the left foot's frame, CoM (3,) m in the
        left foot's orientation relative to the midpoint of the feet)."""
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0
        d.qpos[self.qpos_index] = self.robot.ctrl_from_angles(angles)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        p_left, p_right = d.xpos[self.left], d.xpos[self.right]
        r_left = d.xmat[self.left].reshape(3, 3)
        r_right = d.xmat[self.right].reshape(3, 3)
        com = d.subtree_com[0] - 0.5 * (p_left + p_right)
        return r_left.T @ (p_right - p_left), r_left.T @ r_right, r_left.T @ com


def leg_mask(robot: Robot) -> np.ndarray:
    """(J,) True for the joints of the robot's leg chains (:data:`LEG_CHAINS`)."""
    legs = {n for c in LEG_CHAINS for n in robot.chains.get(c, ())}
    return np.array([n in legs for n in robot.joint_names], dtype=bool)


def _jacobian(residual, pose: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Central differences of ``residual`` (R,) with respect to ``pose[joints]``: (R, len(joints))."""
    columns = []
    for j in joints:
        up, down = pose.copy(), pose.copy()
        up[j] += _STEP
        down[j] -= _STEP
        columns.append((residual(up) - residual(down)) / (2 * _STEP))
    return np.stack(columns, axis=1)


def flatten_feet(robot: Robot, pose: np.ndarray, iterations: int = 20) -> np.ndarray:
    """``pose`` (J,) with its leg joints moved (least change, Gauss-Newton) so that the right sole
    lies in the left sole's plane: zero relative height, roll and pitch. Stays inside the limits."""
    import pinocchio as pin  # imported where used, as elsewhere in choreo (start-up time)

    frames = _FootFrames(robot)
    legs = np.flatnonzero(leg_mask(robot))
    pose = np.clip(np.asarray(pose, dtype=np.float64).copy(), robot.lower, robot.upper)
    if legs.size == 0:
        return pose

    def residual(a: np.ndarray) -> np.ndarray:
        position, rotation, _ = frames.measure(a)
        log = pin.log3(rotation)
        return np.array([position[2], log[0], log[1]])

    for _ in range(iterations):
        r = residual(pose)
        if np.abs(r).max() < _FLAT_TOLERANCE:
            break
        step = np.linalg.lstsq(_jacobian(residual, pose, legs), r, rcond=None)[0]
        pose[legs] = np.clip(pose[legs] - step, robot.lower[legs], robot.upper[legs])
    return pose


def support_jacobians(robot: Robot, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians at ``pose`` (J,) with respect to the leg joints (``leg_mask`` order): of the right
    foot's pose in the left foot's frame (6, L; m and rad per rad) and of the CoM's horizontal place
    relative to the feet (2, L; m per rad)."""
    import pinocchio as pin

    frames = _FootFrames(robot)
    legs = np.flatnonzero(leg_mask(robot))
    pose = np.asarray(pose, dtype=np.float64)
    position0, rotation0, com0 = frames.measure(pose)  # new arrays, not views into MjData

    def residual(a: np.ndarray) -> np.ndarray:
        position, rotation, com = frames.measure(a)
        return np.concatenate([position - position0, pin.log3(rotation0.T @ rotation), com[:2] - com0[:2]])

    jacobian = _jacobian(residual, pose, legs)
    return jacobian[:6], jacobian[6:]


def support_projector(robot: Robot, pose: np.ndarray) -> np.ndarray:
    """The (J, J) map of joint deviations from ``pose`` that keeps, to first order, the right foot's
    pose relative to the left foot and the CoM's horizontal place (see the module docstring).

    Rows and columns outside the legs are the identity; the map is a projector (``P @ P == P``).
    """
    legs = np.flatnonzero(leg_mask(robot))
    projector = np.eye(robot.dof)
    if legs.size == 0:
        return projector
    jacobian = np.concatenate(support_jacobians(robot, pose), axis=0)
    null = np.eye(legs.size) - np.linalg.pinv(jacobian, rcond=1e-6) @ jacobian
    projector[np.ix_(legs, legs)] = null
    return projector
