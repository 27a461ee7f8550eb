"""The fall margin (choreo.motion.margin): the centre of pressure against the edge of the feet, real MuJoCo on NAO."""

from __future__ import annotations

import numpy as np
import pytest

from choreo.motion.margin import Soles, fall_margin, support_margin
from choreo.motion.simulation import simulate
from choreo.motion.trajectory import Trajectory
from choreo.robot.geometry import support_polygon


def _half_extent(polygon: np.ndarray) -> float:
    """Half the smaller side of the polygon's bounding box (m)."""
    return float(np.ptp(polygon, axis=0).min() / 2)


def test_standing_still_has_about_half_the_feet_polygon_as_margin(nao):
    stand = Trajectory.from_fps(nao.joint_names, np.tile(nao.stand_pose, (200, 1)))
    trace = fall_margin(nao, stand)
    m = nao.mj_model
    feet = [m.body(nao.config.left_foot).id, m.body(nao.config.right_foot).id]
    half = _half_extent(support_polygon(m, nao.stand_data, feet))  # NAO: 0.08 m (the soles' length)
    settled = trace.margin[trace.times > 1.0]
    assert np.all(np.isfinite(settled))
    assert 0.7 * half < settled.min() <= settled.max() < half
    assert np.ptp(settled) < 1e-3  # still
    assert trace.force[-1] == pytest.approx(nao.mass_kg * 9.81, rel=0.02)  # the feet carry the robot
    assert trace.times[0] == pytest.approx(0.02) and trace.times.size == 100  # one value per 20 ms tick


def test_a_dance_that_falls_reaches_the_edge_before_the_fall(nao):
    names = list(nao.joint_names)
    lunge = nao.stand_pose.copy()
    lunge[names.index("LHipPitch")], lunge[names.index("LKneePitch")], lunge[names.index("RKneePitch")] = -1.2, 0.1, 1.8
    angles = np.vstack([np.linspace(nao.stand_pose, lunge, 100), np.tile(lunge, (200, 1))])
    dance = Trajectory.from_fps(nao.joint_names, angles)
    fell = simulate(nao, dance)
    assert fell.fell
    trace = fall_margin(nao, dance)
    lowest, at = trace.lowest(fell.fall_time_s)
    assert lowest <= 0.0 and at <= fell.fall_time_s
    assert trace.margin[0] > 0.05  # it started well inside


def test_support_margin_of_a_square_a_line_and_the_soles(nao):
    square = np.array([[0, 0], [0.1, 0], [0.1, 0.1], [0, 0.1]])
    assert support_margin(np.array([0.05, 0.05]), square, square) == pytest.approx(0.05)
    assert support_margin(np.array([0.02, 0.05]), square, square) == pytest.approx(0.02)
    # the force on two points only (a foot on its edge): at most 0, whatever the soles' polygon
    assert support_margin(np.array([0.05, 0.05]), square, square[:2]) == 0.0
    soles = Soles(nao)
    assert len(soles.outline) == 2 and all(len(o) >= 4 for o in soles.outline.values())
