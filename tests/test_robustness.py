"""Robustness as a metric (issue 24, point 5): dances played on seeded, perturbed copies of the robot.
Real MuJoCo on the built-in NAO."""

from __future__ import annotations

import numpy as np
import pytest

from choreo.motion.robustness import RANGES, play_robust, robot_variants, root_body, variant_model
from choreo.motion.trajectory import Trajectory


def test_copies_are_seeded_and_inside_the_ranges():
    copies = robot_variants(16, seed=3)
    assert copies == robot_variants(16, seed=3) and copies != robot_variants(16, seed=4)
    for c in copies:
        assert RANGES["friction"][0] <= c.friction <= RANGES["friction"][1]
        assert RANGES["torso"][0] <= c.torso <= RANGES["torso"][1]
        assert RANGES["kp"][0] <= c.kp <= RANGES["kp"][1]
        assert RANGES["damping"][0] <= c.damping <= RANGES["damping"][1]
        assert c.latency_periods in (0, 1, 2)
    assert len({c.latency_periods for c in copies}) == 3


def test_a_copy_changes_the_figures_it_names_and_leaves_the_robot_alone(nao):
    before = nao.mj_model.body_mass.copy()
    copy = robot_variants(1, seed=1)[0]
    m = variant_model(nao, copy)
    assert np.array_equal(nao.mj_model.body_mass, before)  # the robot's own model is not touched
    ratio = m.body_mass[1:] / nao.mj_model.body_mass[1:]
    root = root_body(m)
    others = np.delete(ratio, root - 1)
    assert others.min() >= 0.9 - 1e-9 and others.max() <= 1.1 + 1e-9 and others.std() > 0.01  # one draw per link
    assert 0.9 * (1 + copy.torso) - 1e-9 <= ratio[root - 1] <= 1.1 * (1 + copy.torso) + 1e-9
    assert m.geom_friction[:, 0] == pytest.approx(nao.mj_model.geom_friction[:, 0] * copy.friction)
    assert m.actuator_gainprm[:, 0] == pytest.approx(nao.mj_model.actuator_gainprm[:, 0] * copy.kp)


def test_the_stand_pose_completes_on_every_copy_and_a_raw_human_dance_on_none(nao, shared):
    from choreo.training.data import load_many

    stand = Trajectory.from_fps(nao.joint_names, np.tile(nao.stand_pose, (500, 1)))
    human = load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_C_4"], nao)[0]
    raw = Trajectory.from_fps(nao.joint_names, human.angles[:1500])
    still, falling = play_robust(nao, [stand, raw], 6, seed=0, nthread=2)
    assert still.completion == (1.0,) * 6 and still.complete_share == 1.0
    assert falling.complete_share == 0.0 and falling.mean_completion < 0.5
    assert play_robust(nao, [stand], 0)[0].to_dict()["copies"] == 0


def test_perturbed_copies_in_a_servo_ensemble_play_as_the_metric_plays_them(nao, shared):
    """``choreo dance``'s ensemble holds perturbed copies (issue 27, point 2): as members they give
    the completions :func:`play_robust` gives the same copies, and the dance ensemble names them."""
    from choreo.dance.pipeline import DANCE_PERTURBED_COPIES, dance_ensemble
    from choreo.motion.robustness import robust_members
    from choreo.motion.servos import ServoEnsemble
    from choreo.motion.simulation import Simulator
    from choreo.training.data import load_many

    human = load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_C_4"], nao)[0]
    base = np.tile(nao.stand_pose, (800, 1))
    dance = Trajectory.from_fps(nao.joint_names, base + 0.35 * (human.angles[:800] - base))
    members = robust_members(nao, 4, seed=0)
    assert [m.name for m in members] == ["perturbed 1", "perturbed 2", "perturbed 3", "perturbed 4"]
    with Simulator(nao, nthread=2) as sim:
        assert {m.latency_s for m in members} <= {k * sim.control_period for k in (0, 1, 2)}
        assert "kp x" in members[0].describe()
        played = ServoEnsemble(nao, members).play(sim, dance)
    expected = play_robust(nao, [dance], 4, seed=0, nthread=2)[0].completion
    assert tuple(m.result.completion_ratio for m in played.members) == expected
    names = [m.name for m in dance_ensemble(nao)]
    assert names[0] == "nominal" and names[-DANCE_PERTURBED_COPIES:] == ["perturbed 1", "perturbed 2"]
