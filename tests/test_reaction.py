"""The reaction limit (choreo.body.reaction): a twist the planted feet cannot hold turns a robot on
the floor in MuJoCo, the limit predicts it and holds the arms back only where it is needed; its bounds
come from the model (mass, soles, floor friction). Real MuJoCo, the tiny biped with heavy arms of
tests/test_new_robot_training.py."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from test_new_robot_training import _biped_with_arms

from choreo.body.balance import DanceStabilizer
from choreo.body.reaction import GRAVITY, TWIST_SHARE, ReactionLimit
from choreo.motion.simulation import Simulator
from choreo.robot.geometry import support_polygon


@pytest.fixture(scope="module")
def heavy(tmp_path_factory):
    return _biped_with_arms(tmp_path_factory.mktemp("robots") / "heavy_arms", hand_kg=0.6)


def _counter_swing(robot, amplitude: float, seconds: float = 8.0) -> np.ndarray:
    """(T, J): the arms swinging in opposition at 1.5 Hz (a twist about the vertical), faded in over 1 s."""
    t = np.arange(int(seconds * 100)) / 100.0
    angles = np.tile(robot.stand_pose, (len(t), 1))
    swing = amplitude * np.sin(2 * np.pi * 1.5 * t) * np.clip(t, 0.0, 1.0)
    names = list(robot.joint_names)
    angles[:, names.index("l_shoulder")] += swing
    angles[:, names.index("r_shoulder")] -= swing
    return np.clip(angles, robot.lower, robot.upper)


def _turn_deg(robot, angles: np.ndarray) -> float:
    """How far (deg) the robot's root turns about the vertical while MuJoCo plays ``angles``."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    with Simulator(robot, nthread=1) as sim:
        mujoco.mj_setState(m, d, sim.initial_state(angles[0]), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    yaw = []
    for ctrl in robot.ctrl_from_angles(angles):
        d.ctrl[:] = ctrl
        for _ in range(robot.config.substeps):
            mujoco.mj_step(m, d)
        w, x, y, z = d.qpos[3:7]
        yaw.append(np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
    return float(np.abs(np.array(yaw) - yaw[0]).max())


def test_a_twist_the_feet_cannot_hold_turns_the_robot_and_the_limit_holds_the_arms_back(heavy):
    dance = _counter_swing(heavy, 1.5)
    plain = DanceStabilizer(heavy, heavy.stand_pose).apply(dance)
    limit = ReactionLimit(heavy, heavy.stand_pose)
    assert np.abs(limit.demand(plain)[:, 2]).max() > 2.0  # predicted: more twist than the bound
    assert _turn_deg(heavy, plain) > 10.0  # MuJoCo: the feet turn on the floor
    stabilizer = DanceStabilizer(heavy, heavy.stand_pose, limit=True)
    held = stabilizer.apply(dance)
    assert _turn_deg(heavy, held) < 1.0
    assert np.linalg.norm(limit.demand(held), axis=1).max() < 1.3
    assert 0.1 < stabilizer.last_share.mean() < 0.6  # held back, not frozen


def test_a_dance_within_the_bounds_is_left_as_it_is(heavy):
    dance = _counter_swing(heavy, 0.3)
    plain = DanceStabilizer(heavy, heavy.stand_pose).apply(dance)
    assert np.linalg.norm(ReactionLimit(heavy, heavy.stand_pose).demand(plain), axis=1).max() < 1.0
    stabilizer = DanceStabilizer(heavy, heavy.stand_pose, limit=True)
    np.testing.assert_allclose(stabilizer.apply(dance), plain, rtol=0, atol=1e-12)
    assert stabilizer.last_share.min() == 1.0


def test_the_bounds_come_from_the_soles_the_mass_and_the_floor(heavy):
    limit = ReactionLimit(heavy, heavy.stand_pose)
    stand = heavy.stand_data
    polygon = support_polygon(heavy.mj_model, stand, [heavy.mj_model.body(f).id for f in ("l_foot", "r_foot")])
    low, high = polygon.min(axis=0), polygon.max(axis=0)
    assert np.all(limit.centre - limit.half_extent > low) and np.all(limit.centre + limit.half_extent < high)
    mass = float(heavy.mj_model.body_subtreemass[0])
    assert limit.twist_nm == pytest.approx(TWIST_SHARE * 1.0 * mass * GRAVITY * 0.5 * (high[1] - low[1]))
    friction = heavy.mj_model.geom_friction.copy()
    try:
        heavy.mj_model.geom_friction[:, 0] *= 2.0  # a grippier floor holds twice the twist
        assert ReactionLimit(heavy, heavy.stand_pose).twist_nm == pytest.approx(2.0 * limit.twist_nm)
    finally:
        heavy.mj_model.geom_friction[:] = friction


def test_the_soles_are_found_at_a_base_whose_feet_are_not_flat(heavy):
    bent = heavy.stand_pose.copy()
    bent[heavy.joint_names.index("l_hip")] += 0.2  # the left leg swung: its sole tilts off the floor
    limit = ReactionLimit(heavy, bent)
    assert limit.twist_nm > 0.5 * ReactionLimit(heavy, heavy.stand_pose).twist_nm  # both feet still count
    assert np.all(np.isfinite(limit.demand(np.repeat(bent[None], 50, axis=0))))


def test_the_factor_is_the_largest_within_bounds_held_around_the_peak(heavy):
    limit = ReactionLimit(heavy, heavy.stand_pose)
    T = 400
    at_zero = np.zeros((T, 3))
    at_share = np.zeros((T, 3))
    at_share[:, 2] = 0.5
    at_share[200, 2] = 4.0  # one frame asks four times the bound
    share = limit.shares(at_share, at_zero, np.ones(T))
    assert 0.2 < share[200] < 0.3  # about a quarter of the motion brings it within the bound (the
    # smoothing lifts the held factor by a few hundredths; the stabilizer's next round takes them off)
    assert share[:100].min() == pytest.approx(1.0) and share[300:].min() == pytest.approx(1.0)
    assert share[200 - 10] < 0.5  # eased off before the peak (held over HOLD_S)
    legs_alone = at_zero.copy()
    legs_alone[:, 0] = 2.0  # the legs alone ask too much: no factor helps, the upper body keeps its motion
    assert limit.shares(at_zero + legs_alone, legs_alone, np.ones(T)).min() == pytest.approx(1.0)


def _whole_dance_rounds(stabilizer, angles):
    """The reaction limit's rounds as they were first written: every pass over the whole dance."""
    limit, out = stabilizer.limit, stabilizer._stages(angles, 100.0)
    share, at_share = np.ones(len(out)), limit.demand(out)
    at_zero = limit.demand(stabilizer._stages(limit.scaled(angles, np.zeros(len(out))), 100.0))
    for _ in range(stabilizer.limit_rounds):
        new = limit.shares(at_share, at_zero, share)
        if np.array_equal(new, share):
            break
        share = new
        out = stabilizer._stages(limit.scaled(angles, share), 100.0)
        at_share = limit.demand(out)
    return out, share


def test_the_rounds_recompute_only_the_stretches_they_change_and_give_the_whole_dances_result(heavy):
    """Three short bursts of swing in 24 s: the limit holds the arms back around each, and the
    stretches it recomputes give the dance (and the factor) that passes over the whole dance give."""
    t = np.arange(2400) / 100.0
    burst = sum(np.exp(-0.5 * ((t - c) / 0.15) ** 2) for c in (3.0, 11.0, 19.0))
    dance = heavy.stand_pose + (_counter_swing(heavy, 1.5, 24.0) - heavy.stand_pose) * burst[:, None]
    stabilizer = DanceStabilizer(heavy, heavy.stand_pose, limit=True)
    passes = []
    whole = stabilizer._whole
    stabilizer._whole = lambda angles, fps: (passes.append(len(angles)), whole(angles, fps))[1]
    held = stabilizer.apply(dance)
    stabilizer._whole = whole
    expected, share = _whole_dance_rounds(stabilizer, dance)
    assert stabilizer.last_share.min() < 0.5 and (stabilizer.last_share == 1.0).mean() > 0.6  # held back in places
    assert len(passes) == 6 and max(passes) < 0.25 * len(dance)  # the upper body at 0, then one round: 3 stretches each
    np.testing.assert_array_equal(held, expected)
    np.testing.assert_array_equal(stabilizer.last_share, share)
