"""What the servos make of a commanded dance: a linear model of each joint's position loop.

choreo's servos (:mod:`choreo.motion.servos`) are MuJoCo position actuators on hinges. Around a
reference pose, each joint ``j`` follows its command ``u_j`` as the second-order system

    I_j q_j'' = kp_j (u_j(t - latency) - q_j) - b_j q_j'

with ``I_j`` the joint's diagonal of the mass matrix at the reference pose (the link's inertia with
the other joints held, the rotor's ``armature`` included), ``kp_j`` the position gain and ``b_j``
the actuator's velocity gain plus the joint's passive damping. The command is held for each of the
robot's control periods (NAO 20 ms, OP2 8 ms) and reaches the servo ``latency`` s late (a
:class:`~choreo.motion.servos.ServoVariant`'s). Torque limits, friction and the coupling between
joints are left out: the model is of the loop's lag, which is what a balance filter has to lead.

At low frequencies the joint trails its command by ``b / kp + latency + period / 2`` s
(:attr:`ServoResponse.delay_s`): on NAO's nominal model 6-25 ms plus 10 ms, on OP2's 37 + 4 ms.

Angles are (T, J) rad at ``fps`` frames/s in ``robot.joint_names`` order; coupled joints are
ignored (each independent joint is modelled by its own actuator).
"""

from __future__ import annotations

import mujoco
import numpy as np

from choreo.motion.servos import ServoVariant, servo_model
from choreo.motion.trajectory import FPS
from choreo.robot.model import Robot


class ServoResponse:
    """The servo loop of every joint of ``robot`` at pose ``reference`` (J,) rad, on the robot's
    own servo figures or those of ``variant`` (module docstring).

    Attributes:
        inertia: (J,) kg m^2, ``I_j``.
        kp: (J,) N m/rad; ``damping``: (J,) N m s/rad, ``b_j``.
        latency_s: the command latency, s; ``period_s``: the control period, s.
        delay_s: (J,) s, how far each joint trails a slow command.
    """

    def __init__(self, robot: Robot, reference: np.ndarray | None = None, variant: ServoVariant | None = None) -> None:
        self.robot = robot
        m = robot.mj_model if variant is None or variant.nominal else servo_model(robot, variant)
        d = mujoco.MjData(m)
        pose = robot.stand_pose if reference is None else np.asarray(reference, dtype=np.float64)
        d.qpos[:] = robot.data_at(pose).qpos
        mujoco.mj_forward(m, d)
        mass = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, mass)
        drives = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        J = robot.dof
        self.inertia, self.kp, self.damping = np.ones(J), np.zeros(J), np.zeros(J)
        for i, name in enumerate(robot.joint_names):
            joint = m.joint(name).id
            dof = int(m.jnt_dofadr[joint])
            self.inertia[i] = max(float(mass[dof, dof]), 1e-9)
            if joint in drives:
                a = drives[joint]
                self.kp[i] = float(m.actuator_gainprm[a, 0])
                self.damping[i] = float(-m.actuator_biasprm[a, 2]) + float(m.dof_damping[dof])
        self.latency_s = 0.0 if variant is None else float(variant.latency_s)
        self.period_s = float(robot.config.control_period_s)
        self.delay_s = np.where(self.kp > 0, self.damping / np.maximum(self.kp, 1e-12), 0.0) + self.latency_s \
            + self.period_s / 2

    def _step(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact discrete step over ``h`` s with the command held: (J, 2, 2) and (J, 2)."""
        from scipy.linalg import expm

        J = self.robot.dof
        a, b = np.zeros((J, 2, 2)), np.zeros((J, 2))
        for j in range(J):
            w2, c = self.kp[j] / self.inertia[j], self.damping[j] / self.inertia[j]
            system = np.zeros((3, 3))  # [[A, B], [0, 0]]: its exponential holds both discrete matrices
            system[0, 1], system[1, 0], system[1, 1], system[1, 2] = 1.0, -w2, -c, w2
            both = expm(system * h)
            a[j], b[j] = both[:2, :2], both[:2, 2]
        return a, b

    def response(self, angles: np.ndarray, fps: float = FPS) -> np.ndarray:
        """The angles (T, J) rad the servos reach for commands ``angles`` (T, J) rad at ``fps``,
        starting at rest at the first command. Joints without an actuator follow their command."""
        u = np.asarray(angles, dtype=np.float64)
        T = len(u)
        if T == 0:
            return u.copy()
        t = np.arange(T) / fps
        ticks = np.floor(np.maximum(t - self.latency_s, 0.0) / self.period_s) * self.period_s  # the command in force
        held = np.stack([np.interp(ticks, t, u[:, j]) for j in range(u.shape[1])], axis=1)
        a, b = self._step(1.0 / fps)
        q, v = u[0].copy(), np.zeros(u.shape[1])
        out = np.empty_like(u)
        for k in range(T):
            out[k] = q
            q, v = a[:, 0, 0] * q + a[:, 0, 1] * v + b[:, 0] * held[k], a[:, 1, 0] * q + a[:, 1, 1] * v + b[:, 1] * held[k]
        free = self.kp <= 0
        out[:, free] = u[:, free]
        return out


def design_response(robot: Robot, reference: np.ndarray | None = None) -> ServoResponse:
    """The servo response a dance is shaped for: that of the member of
    :func:`choreo.motion.servos.servo_ensemble` (the one ``choreo dance`` verifies on) whose median
    joint delay is the ensemble's median, so the lead it gives errs by at most half the ensemble's
    spread of lags either way (NAO: 22 ms nominal to 110 ms on the sluggish corner)."""
    from choreo.motion.servos import servo_ensemble

    members = [ServoResponse(robot, reference, v) for v in servo_ensemble(robot)]
    delays = np.array([float(np.median(r.delay_s)) for r in members])
    return members[int(np.argsort(delays)[(len(delays) - 1) // 2])]
