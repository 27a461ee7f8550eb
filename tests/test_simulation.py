"""The simulation core on a tiny biped: standing, falling at the right time, limit reports, batches."""

import numpy as np
import pytest

from choreo.simulation import Simulator, limit_violations, simulate
from choreo.trajectory import Trajectory


def _hold(robot, seconds, angles=None):
    n = int(seconds * 100) + 1
    pose = robot.stand_pose if angles is None else np.asarray(angles)
    return Trajectory.from_fps(robot.joint_names, np.tile(pose, (n, 1)))


def test_stands_still(tiny_robot):
    result = simulate(tiny_robot, _hold(tiny_robot, 5.0))
    assert not result.fell
    assert result.completion_ratio == 1.0
    assert not result.fallen.any()
    assert result.violations == ()


def test_fall_detected_after_the_push(tiny_robot):
    angles = np.zeros((300, 3))
    angles[100:, 1:] = 1.4  # both hips snap forward at 1.0 s: the torso tips backwards
    result = simulate(tiny_robot, Trajectory.from_fps(tiny_robot.joint_names, angles))
    assert result.fell
    assert 1.0 < result.fall_time_s < 1.6
    assert result.completion_ratio == pytest.approx(result.fall_time_s / result.duration_s)
    # F_t is the unit step of Eq. 2
    first = int(np.argmax(result.fallen))
    assert not result.fallen[:first].any() and result.fallen[first:].all()
    assert result.times[first] >= result.fall_time_s - 1e-9


def test_limit_violations_reported(tiny_robot):
    angles = np.zeros((100, 3))
    angles[50:, 0] = 1.2  # neck beyond its 1.0 rad limit, and a 120 rad/s jump
    violations = limit_violations(tiny_robot, Trajectory.from_fps(tiny_robot.joint_names, angles))
    kinds = {(v.joint, v.kind) for v in violations}
    assert ("neck", "position") in kinds and ("neck", "velocity") in kinds
    pos = next(v for v in violations if v.kind == "position")
    assert pos.time_s == pytest.approx(0.5) and pos.count == 50 and pos.limit == 1.0


def test_batch_matches_single_and_stops_early(tiny_robot):
    stand = np.zeros((400, 3))
    fall = np.zeros((400, 3))
    fall[50:, 1:] = 1.4
    with Simulator(tiny_robot, nthread=2) as sim:
        batch = sim.play_angles(np.stack([stand, fall, stand]))
    single = simulate(tiny_robot, Trajectory.from_fps(tiny_robot.joint_names, fall))
    assert [r.fell for r in batch] == [False, True, False]
    assert batch[1].fall_time_s == pytest.approx(single.fall_time_s)
    assert batch[1].simulated_s < 2.0  # stopped within a chunk of its fall, not played to 4 s
    assert batch[0].simulated_s == pytest.approx(4.0, abs=0.02)


def test_joint_mismatch_is_an_error(tiny_robot):
    from choreo.errors import TrajectoryError

    with pytest.raises(TrajectoryError, match="do not match"):
        simulate(tiny_robot, Trajectory.from_fps(("neck", "l_hip"), np.zeros((10, 2))))
