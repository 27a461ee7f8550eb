"""The shipped checkpoints (checkpoints/*/CARD.md): on the training dances where their MSE is highest,
G's dance stands to the end in MuJoCo and is as near the human dance as the card says."""

from __future__ import annotations

import pytest

from choreo.model.checkpoint import MODEL_FILE, load_model
from choreo.model.generate import dance_angles
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.paths import builtin_checkpoints_dir
from choreo.robot import load_robot
from choreo.training import metrics
from choreo.training.data import load_many

#: per-dance DanceHAT MSE (rad^2) from the cards' "Per dance" lines
CARD_MSE = {
    "nao": {"DANCE_R_3": 0.0279, "DANCE_R_7": 0.0278},
    "op2": {"DANCE_R_3": 0.0288, "DANCE_C_4": 0.0274},
}


@pytest.mark.parametrize("robot_name", sorted(CARD_MSE))
def test_shipped_model_stands_at_its_cards_mse(robot_name, shared):
    robot = load_robot(robot_name)
    model = load_model(builtin_checkpoints_dir() / robot_name / MODEL_FILE, robot)  # format 1: flags in G's config
    g = model.generator("dancehat")
    root = shared / "reference" / "dance" / "tang2018"
    dances = load_many([root / name for name in CARD_MSE[robot_name]], robot)
    dances_generated = [dance_angles(g, d.features, model.stages, robot) for d in dances]
    with Simulator(robot) as sim:
        runs = sim.play_many([Trajectory.from_fps(robot.joint_names, a) for a in dances_generated])
    for dance, angles, run in zip(dances, dances_generated, runs):
        assert run.fall_time_s is None, f"{dance.name} fell at {run.fall_time_s} s ({run.fall_reason})"
        assert metrics.mse(angles, dance.angles) == pytest.approx(CARD_MSE[robot_name][dance.name], abs=1e-4)
