"""Steps (choreo.body.stepping): the planner, the stepping dance in MuJoCo, the servo feedforward."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from choreo.body.balance import DanceStabilizer
from choreo.body.stages import StageConfig, build_stages
from choreo.body.stepping import (
    DOUBLE,
    LEFT_STANDS,
    RIGHT_STANDS,
    TRAINING_STEPS,
    FootGeometry,
    StepConfig,
    Stepper,
    knee_joints,
    plan_steps,
    relative_feet,
)
from choreo.body.support import leg_mask
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import FPS, Trajectory
from choreo.robot import load_robot
from choreo.training.data import load_many


@pytest.fixture(scope="module")
def base(op2) -> np.ndarray:
    """OP2's stand pose (soles flat): the planner's tests do not depend on a trained model's base pose."""
    return op2.stand_pose.astype(np.float64)


@pytest.fixture(scope="module")
def dance(op2, base, shared) -> np.ndarray:
    """20 s of a Rumba dancer's p^H on OP2, its legs low-passed (0.1 s) and faded in over 1 s as G's are."""
    human = load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_C_2"], op2)[0].crop(10.0, 20.0).angles
    return _with_gs_legs(op2, base, human)


def _with_gs_legs(robot, base: np.ndarray, human: np.ndarray) -> np.ndarray:
    """``human`` (T, J) with its legs as G's are: about ``base``, low-passed (0.1 s), faded in over 1 s."""
    legs = leg_mask(robot)
    out = human.copy()
    fade = np.clip(np.arange(len(out)) / FPS, 0.0, 1.0)[:, None]
    fade = fade * fade * (3 - 2 * fade)
    out[:, legs] = base[legs] + fade * gaussian_filter1d(human[:, legs] - base[legs], 10.0, axis=0, mode="nearest")
    return np.clip(out, robot.lower, robot.upper)


def _played_feet(robot, angles: np.ndarray) -> tuple[np.ndarray, bool]:
    """MuJoCo playback of ``angles`` (100 fps) as choreo.motion.simulation plays it: the right foot's pose in
    the left foot's frame (x, y, z, yaw) at every control tick, and whether the torso went down."""
    traj = Trajectory.from_fps(robot.joint_names, angles)
    m = robot.mj_model
    d = robot.data_at(angles[0])
    period = robot.config.control_period_s
    substeps = max(1, round(period / m.opt.timestep))
    left, right = m.body(robot.config.left_foot).id, m.body(robot.config.right_foot).id
    rows, fell = [], False
    for tick in range(int(traj.duration_s / period)):
        d.ctrl[:] = robot.ctrl_from_angles(traj.sample(np.array([tick * period])))[0]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        to_left = d.xmat[left].reshape(3, 3).T
        turn = to_left @ d.xmat[right].reshape(3, 3)
        rows.append(np.r_[to_left @ (d.xpos[right] - d.xpos[left]), np.arctan2(turn[1, 0], turn[0, 0])])
        fell |= d.qpos[2] < 0.65 * robot.stand_torso_height
    return np.array(rows), bool(fell)


def test_the_planner_steps_where_the_feet_go_one_foot_at_a_time(op2, base):
    geometry = FootGeometry(op2, base)
    start = geometry.base_relative
    frames = 800  # 8 s: the dance puts the right foot 3 cm forward and turned out at 2 s, back past the start at 5 s
    moves = np.zeros((frames, 4))
    moves[200:500] = [0.03, 0.0, 0.0, -0.3]
    moves[500:] = [-0.005, -0.01, 0.0, 0.1]  # a 3.5 cm step back: within max_step (0.2 leg lengths)
    desired = (start + moves)[::4]
    config = StepConfig(step_cost=0.05)
    plan = plan_steps(geometry, desired, frames, config)
    assert plan.steps == 2
    relative = plan.relative()
    for t, want in ((400, moves[300]), (750, moves[700])):  # mid-phase: the feet where the dance has them
        np.testing.assert_allclose(relative[t] - start, want, atol=2e-3)
    lifted = 0.5 * config.lift_ratio * geometry.leg_length
    for code, standing, swinging in ((LEFT_STANDS, plan.left, plan.right), (RIGHT_STANDS, plan.right, plan.left)):
        swing = plan.support == code
        if swing.any():
            assert np.ptp(standing[swing], axis=0).max() < 1e-12  # the standing foot does not move
            assert swinging[swing][:, 2].max() > standing[swing][0, 2] + lifted  # the other one is lifted
    double = plan.support == DOUBLE
    assert np.abs(relative[double][:, 2]).max() < 1e-6  # both soles on the floor in double support
    apart = geometry.side * relative[:, 1] - geometry.inner_edge.sum()
    assert apart.min() >= config.gap_ratio * geometry.sole_width - 1e-9
    assert abs(np.diff(np.flatnonzero(np.diff(plan.support) != 0))[0] - config.swing_s * FPS) <= config.grid


def test_a_stepping_dance_stands_in_mujoco_and_follows_the_dancer_closer(op2, base, dance):
    """OP2 dancing 20 s of a Rumba: with planted feet it cannot follow the dancer's steps; the
    stepping dance moves its feet (MuJoCo shows them turn and slide relative to each other), stands
    throughout, and its legs come nearer the dance's than the planted stages' do."""
    stepper = Stepper(op2, base)
    stepped = stepper.apply(dance)
    plan = stepper.last_plan
    assert plan is not None and plan.steps >= 2
    feet, fell = _played_feet(op2, stepped)
    assert not fell
    with Simulator(op2, nthread=1) as sim:
        assert not sim.play(Trajectory.from_fps(op2.joint_names, stepped)).fell
    moved = np.abs(feet - feet[0])
    assert moved[:, :2].max() > 0.01 or moved[:, 3].max() > 0.1  # the robot really stepped
    legs = leg_mask(op2)
    planted = DanceStabilizer(op2, base).apply(dance)  # planted feet and the balance filter
    assert np.mean((stepped[:, legs] - dance[:, legs]) ** 2) < np.mean((planted[:, legs] - dance[:, legs]) ** 2)
    assert np.all(stepped >= op2.lower - 1e-12) and np.all(stepped <= op2.upper + 1e-12)
    # kinematically the feet are where the plan has them (the feedforward, the low-pass and the
    # speed limits aside)
    exact = StepConfig(leg_smoothing_s=0.0, dynamics_limited=False)
    plain = Stepper(op2, base, exact, feedforward=False).apply(dance)
    error = np.abs(relative_feet(op2, plain[::5])[:, :2] - plan.relative()[::5, :2])
    assert np.percentile(error, 99) < 3e-3 and error.max() < 6e-3  # m


def test_a_guard_round_solves_again_only_what_the_calmed_legs_reach(op2, base, dance):
    """The guard calms the legs in places; solving again only the frames that change can reach
    (the plan compared in the left foot's frame) gives what solving the whole dance again gives."""
    from choreo.body.stepping.resolve import _changed_frames, _grown, _patched

    stepper = Stepper(op2, base)
    plan = stepper.plan(dance)
    first = stepper._solve(dance, plan, FPS)
    legs = leg_mask(op2)
    calmed = dance.copy()
    calmed[1200:1350, legs] = base[legs] + 0.6 * (dance[1200:1350, legs] - base[legs])
    new_plan = stepper.plan(calmed)
    changed = _changed_frames(dance, calmed, plan, new_plan)
    reach = stepper._solve_reach(FPS)
    patched = _patched(first, changed, reach, stepper.stride,
                       lambda a, b: stepper._solve(calmed[a:b], new_plan.frames(a, b), FPS))
    whole = stepper._solve(calmed, new_plan, FPS)
    assert np.abs(whole - first).max() > 1e-3  # the calming moved the legs
    np.testing.assert_allclose(patched, whole, rtol=0, atol=1e-10)
    assert _grown(changed, reach).mean() < 0.75  # and a quarter of the dance was not solved again


def test_stepped_legs_keep_the_exporters_speed_limits(op2, base, dance):
    """The stepped legs already move inside make_safe's velocity and acceleration bounds, so the
    exported dance is the one simulated; without the limiter the swings and the feedforward break them."""
    from choreo.motion.safety import SafetyLimits

    limits = SafetyLimits.for_robot(op2)
    legs = leg_mask(op2)
    for config, inside in ((StepConfig(), True), (StepConfig(dynamics_limited=False), False)):
        stepped = Stepper(op2, base, config).apply(dance)[:, legs]
        speed = np.abs(np.diff(stepped, axis=0)) * FPS
        acceleration = np.abs(np.diff(stepped, 2, axis=0)) * FPS**2
        within = (np.all(speed <= limits.velocity[legs] + 1e-6)
                  and np.all(acceleration <= limits.acceleration[legs] * (1 + 1e-6) + 1e-6))
        assert within == inside


def test_the_feedforward_puts_the_swinging_foot_where_the_plan_has_it(op2, base, dance):
    """Without it OP2's soft servos (11.6 N m/rad) give way under the weight on one leg: the
    swinging foot lags and lands off its mark."""
    with_it = Stepper(op2, base)
    without = Stepper(op2, base, feedforward=False)
    planned = with_it.plan(dance).relative()
    errors = []
    for stepper in (with_it, without):
        feet, _ = _played_feet(op2, stepper.apply(dance))
        ticks = np.round(np.arange(len(feet)) * op2.config.control_period_s * FPS).astype(int)
        errors.append(np.percentile(np.linalg.norm(feet[:, :2] - planned[ticks, :2], axis=1), 95))
    assert errors[0] < 0.6 * errors[1]


def test_a_stepping_training_keeps_the_feet_moves_in_g_and_steps_its_dances(op2, shared, tmp_path):
    from choreo.training.trainer import TrainConfig, Trainer

    dances = [load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_C_2"], op2)[0].crop(10.0, 3.0)]
    stepping = Trainer(op2, dances, tmp_path / "stepping", TrainConfig(step_feet=True, pretrain_epochs=1, epochs=0))
    planted = Trainer(op2, dances, tmp_path / "planted", TrainConfig(pretrain_epochs=1, epochs=0))
    eye = np.eye(op2.dof)
    assert np.array_equal(stepping.G.support.cpu().numpy(), eye)  # no support map: G may move the feet apart
    assert not np.allclose(planted.G.support.cpu().numpy(), eye)
    assert isinstance(stepping.stabilizer, Stepper) and not isinstance(planted.stabilizer, Stepper)
    assert stepping.stages == StageConfig(step_feet=True)  # saved beside G, not in its config
    assert stepping.model_checkpoint().stages == stepping.stages
    at_generation = build_stages(op2, stepping.stages, stepping.base)
    assert isinstance(at_generation, Stepper) and at_generation.config == StepConfig()
    assert stepping.stabilizer.config == TRAINING_STEPS  # the generation-time guards are off in training


@pytest.mark.parametrize("name, knees, limits", [("op2", ["l_knee", "r_knee"], [-2.2689, 2.2689]),
                                                 ("nao", ["LKneePitch", "RKneePitch"], [2.1125, 2.1201])])
def test_the_knees_are_the_joints_that_turn_the_shins(name, knees, limits):
    robot = load_robot(name)
    index, bends_to = knee_joints(robot)
    assert [robot.joint_names[j] for j in index] == knees
    np.testing.assert_allclose(bends_to, limits)


def test_the_knee_cap_keeps_a_squat_off_the_knee_limits(op2, base, dance):
    stepper = Stepper(op2, base)
    knees, limits = stepper.knees, stepper.knee_limits
    squat = dance.copy()
    squat[:, knees] = np.linspace(0.0, 1.0, len(squat))[:, None] * limits  # down to the limits
    capped = stepper.cap_knees(squat)
    margin = stepper.config.knee_margin_rad
    assert np.all(np.abs(capped[:, knees]) <= np.abs(limits) - margin + 1e-12)
    shallow = np.abs(squat[:, knees]) <= np.abs(limits) - margin
    np.testing.assert_array_equal(capped[:, knees][shallow], squat[:, knees][shallow])
    others = np.setdiff1d(np.arange(op2.dof), knees)
    np.testing.assert_array_equal(capped[:, others], squat[:, others])
    assert np.array_equal(Stepper(op2, base, TRAINING_STEPS).cap_knees(squat), squat)


def test_the_zmp_guard_calms_the_legs_where_the_solver_loses_the_zmp(op2, base, dance, shared):
    """15 s of a Waltz dancer's p^H (25 s in, its legs as the fixture's): the first solve's ZMP
    strays metres from the plan and the dance falls; the guard calms the legs there, solves
    again, and the robot stands. A dance the solver follows is left exactly as it was."""
    human = load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_W_8"], op2)[0].crop(25.0, 15.0).angles
    waltz = _with_gs_legs(op2, base, human)
    unguarded, guarded = Stepper(op2, base, StepConfig(zmp_guard_rounds=0)), Stepper(op2, base)
    plain, calmed = unguarded.apply(waltz), guarded.apply(waltz)
    threshold = guarded.zmp_guard_m
    assert unguarded.guard_rounds == 0 and unguarded.last_zmp_error.max() > 10 * threshold  # the first solve's
    assert guarded.guard_rounds >= 1 and guarded.last_zmp_error.max() <= threshold
    with Simulator(op2, nthread=1) as sim:
        assert sim.play(Trajectory.from_fps(op2.joint_names, plain)).fell
        assert not sim.play(Trajectory.from_fps(op2.joint_names, calmed)).fell
    assert np.all(calmed >= op2.lower - 1e-12) and np.all(calmed <= op2.upper + 1e-12)
    followed = Stepper(op2, base)
    np.testing.assert_array_equal(followed.apply(dance), Stepper(op2, base, TRAINING_STEPS).apply(dance))
    assert followed.guard_rounds == 0
