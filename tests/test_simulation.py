"""The simulation core on a tiny biped: standing, falling at the right time, limit reports, batches."""

import numpy as np
import pytest

from choreo.motion.simulation import Simulator, limit_violations, simulate
from choreo.motion.trajectory import Trajectory


def _hold(robot, seconds, angles=None):
    n = int(seconds * 100) + 1
    pose = robot.stand_pose if angles is None else np.asarray(angles)
    return Trajectory.from_fps(robot.joint_names, np.tile(pose, (n, 1)))


def test_stands_still(tiny_robot):
    result = simulate(tiny_robot, _hold(tiny_robot, 5.0))
    assert not result.fell and not result.unstable and result.instability is None
    assert result.completion_ratio == 1.0
    assert not result.fallen.any()
    assert result.violations == ()


def test_fall_detected_after_the_push(tiny_robot):
    angles = np.zeros((300, 3))
    angles[100:, 1:] = 1.4  # both hips snap forward at 1.0 s: the torso tips backwards
    result = simulate(tiny_robot, Trajectory.from_fps(tiny_robot.joint_names, angles))
    assert result.fell and not result.unstable  # an ordinary fall: scored
    assert 1.0 < result.fall_time_s < 1.6
    assert result.fall_reason.startswith("torso")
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


def test_a_batch_asked_only_whether_all_stand_stops_at_its_first_fall(tiny_robot):
    """``stop_batch_at_fall``: the whole batch stops after the chunk of the first fall, whose time is
    the full playback's; :meth:`Simulator.all_stand` answers as playing everything would."""
    stand, fall = np.zeros((1500, 3)), np.zeros((1500, 3))
    fall[50:, 1:] = 1.4  # falls at about 0.6 s
    with Simulator(tiny_robot, nthread=2) as sim:
        trajs = [Trajectory.from_fps(tiny_robot.joint_names, a) for a in (stand, fall, stand)]
        full = sim.play_many(trajs)
        cut = sim.play_many(trajs, stop_batch_at_fall=True)
        assert cut[1].fall_time_s == full[1].fall_time_s and not cut[0].fell and not cut[2].fell
        assert cut[0].simulated_s < 2.5 < full[0].simulated_s  # stopped with the fall, not at 15 s
        assert not sim.all_stand(trajs) and sim.all_stand([trajs[0], trajs[2]])
        assert sim.all_stand([trajs[0]], models=[tiny_robot.mj_model])


def test_a_batch_played_until_a_time_finds_the_falls_before_it_and_cuts_the_rest_there(tiny_robot):
    """``until_s``: a fall before the time is the full playback's, one after it is not played, and a
    dance cut short says so in its ``simulated_s`` (its duration is the whole dance's)."""
    stand, fall = np.zeros((1500, 3)), np.zeros((1500, 3))
    fall[50:, 1:] = 1.4  # falls at about 0.6 s
    with Simulator(tiny_robot, nthread=2) as sim:
        trajs = [Trajectory.from_fps(tiny_robot.joint_names, a) for a in (stand, fall)]
        full = sim.play_many(trajs)
        late = sim.play_many(trajs, until_s=3.3)
        early = sim.play_many(trajs, until_s=0.3)
    assert late[1].fall_time_s == full[1].fall_time_s and 0.4 < full[1].fall_time_s < 1.0
    assert not late[0].fell and late[0].simulated_s == pytest.approx(3.3, abs=0.011)
    assert full[0].simulated_s == pytest.approx(15.0, abs=0.02)
    assert late[0].duration_s == full[0].duration_s
    assert not early[1].fell and early[1].simulated_s == pytest.approx(0.3, abs=0.011)


def test_joint_mismatch_is_an_error(tiny_robot):
    from choreo.errors import TrajectoryError

    with pytest.raises(TrajectoryError, match="do not match"):
        simulate(tiny_robot, Trajectory.from_fps(("neck", "l_hip"), np.zeros((10, 2))))


# A statically balanced deep bow (legs solved by Gauss-Newton for a 55 deg torso pitch with both
# soles flat and the centre of mass where it is in the stand pose; the arms stay in the stand pose).
DEEP_BOWS = {
    "nao": {"LHipPitch": -1.53, "LKneePitch": 0.30, "LAnklePitch": 0.27,
            "RHipPitch": -1.53, "RKneePitch": 0.30, "RAnklePitch": 0.27},
    "op2": {"r_hip_pitch": -1.46, "r_knee": 0.44, "r_ank_pitch": -0.06,
            "l_hip_pitch": 1.46, "l_knee": -0.44, "l_ank_pitch": 0.06},
}


@pytest.mark.parametrize("name", sorted(DEEP_BOWS))
def test_a_slow_deep_bow_on_flat_soles_is_not_a_fall(name):
    import mujoco

    from choreo.robot import load_robot

    robot = load_robot(name)
    stand = robot.stand_pose
    bow = stand.copy()
    for joint, angle in DEEP_BOWS[name].items():
        bow[robot.joint_names.index(joint)] = angle
    m, d = robot.mj_model, mujoco.MjData(robot.mj_model)
    foot = m.body(robot.config.left_foot).id

    def torso_tilt_deg(angles):  # the torso's z axis against the floor normal, the left sole flat
        d.qpos[:] = m.qpos0
        d.qpos[robot.qpos_index] = robot.ctrl_from_angles(angles)
        mujoco.mj_kinematics(m, d)
        floor_up = d.xmat[foot].reshape(3, 3) @ robot.stand_data.xmat[foot].reshape(3, 3).T @ [0, 0, 1]
        return np.degrees(np.arccos(np.clip(floor_up @ d.xmat[1].reshape(3, 3)[:, 2], -1, 1)))

    assert torso_tilt_deg(bow) > 52  # deeper than the 50 deg the fall check once used
    t = np.arange(801) / 100.0
    k = np.clip(np.minimum(t - 0.5, 7.0 - t) / 2.5, 0, 1)  # down in 2.5 s, held 1.5 s, up again
    k = k * k * (3 - 2 * k)
    result = simulate(robot, Trajectory.from_fps(robot.joint_names, stand + k[:, None] * (bow - stand)))
    assert not result.fell, result.fall_reason
