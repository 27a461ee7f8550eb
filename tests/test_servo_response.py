"""The servo loop model against MuJoCo's own servos: real NAO and OP2 scenes, no stand-ins."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from choreo.motion.servo_response import ServoResponse, design_response
from choreo.motion.servos import servo_ensemble


def _mujoco_angles(robot, commands: np.ndarray, fps: float = 100.0) -> np.ndarray:
    """The joint angles (T, J) MuJoCo's servos reach for commands (T, J) at ``fps``, each held for a
    control period, the robot standing on the floor."""
    m = robot.mj_model
    d = robot.data_at(commands[0])
    steps = robot.config.substeps
    period = robot.config.control_period_s
    t = np.arange(len(commands)) / fps
    out = np.empty_like(commands)
    address = np.array([m.jnt_qposadr[m.joint(n).id] for n in robot.joint_names])
    k = 0
    for tick in range(int(np.ceil(t[-1] / period)) + 1):
        u = np.array([np.interp(tick * period, t, commands[:, j]) for j in range(robot.dof)])
        d.ctrl[:] = robot.ctrl_from_angles(u)
        for _ in range(steps):
            while k < len(t) and t[k] <= d.time + 1e-9:
                out[k] = d.qpos[address]
                k += 1
            mujoco.mj_step(m, d)
    return out


@pytest.mark.parametrize("which", ["nao", "op2"])
def test_the_model_follows_mujocos_servos(which, nao, op2):
    """Arm and head joints swinging at 1.5 Hz: the model's angles are at least 4x nearer MuJoCo's
    than the commands are (the commands lead by the servos' lag)."""
    robot = {"nao": nao, "op2": op2}[which]
    t = np.arange(200) / 100.0
    arms = np.array(["Shoulder" in n or "sho" in n or "Head" in n or "head" in n for n in robot.joint_names])
    assert arms.any()
    commands = np.tile(robot.stand_pose, (len(t), 1))
    commands[:, arms] += 0.2 * np.sin(2 * np.pi * 1.5 * t)[:, None] * np.minimum(1.0, t / 0.3)[:, None]
    commands = np.clip(commands, robot.lower, robot.upper)
    actual = _mujoco_angles(robot, commands)
    model = ServoResponse(robot).response(commands)
    def error(angles):  # rms, each joint's mean offset (gravity's droop, outside the model) removed
        gap = angles[50:, arms] - actual[50:, arms]
        return float(np.sqrt(np.mean((gap - gap.mean(axis=0)) ** 2)))

    lag_error, model_error = error(commands), error(model)
    assert lag_error > 0.005, lag_error  # the servos trail visibly
    assert model_error < 0.25 * lag_error, (model_error, lag_error)


def test_a_slow_ramp_trails_by_the_stated_delay(nao):
    servo = ServoResponse(nao)
    t = np.arange(300) / 100.0
    ramp = nao.stand_pose + 0.05 * t[:, None]  # 0.05 rad/s on every joint
    lag_s = (ramp[250] - servo.response(ramp)[250]) / 0.05
    np.testing.assert_allclose(lag_s, servo.delay_s, atol=0.005)  # within half a frame


def test_the_design_servos_are_the_ensembles_median_lag(nao):
    members = [float(np.median(ServoResponse(nao, variant=v).delay_s)) for v in servo_ensemble(nao)]
    design = float(np.median(design_response(nao).delay_s))
    assert min(members) < design < max(members) and design == sorted(members)[(len(members) - 1) // 2]
