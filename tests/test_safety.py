"""choreo.motion.safety: make_safe turns any generator output into a dance within every limit.

Property tests feed random and adversarial outputs (noise, spikes, NaN/inf, out-of-range,
constant, one frame, long) for the real NAO and OP2 robot.toml files and check every invariant
independently of check_safe; then check_safe itself is shown to catch each kind of problem.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from choreo.errors import SafetyError, TrajectoryError
from choreo.motion.safety import (
    SETTLE_S,
    resafe_near,
    CHECK_MARGIN_RAD,
    DEFAULT_MARGIN_RAD,
    DEFAULT_VELOCITY_FRACTION,
    FIRST_KEY_TIME_S,
    acceleration_limit,
    add_ramps,
    check_safe,
    coupled_angles,
    make_safe,
    margin_bounds,
)
from choreo.motion.trajectory import Trajectory
from choreo.robot.config import parse_config
from choreo.robot.model import Robot
from choreo.robot.registry import load_robot

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = ("noise", "smooth", "constant", "spikes", "nan", "out_of_range", "steps", "tiny")


def generator_output(robot: Robot, kind: str, frames: int, seed: int, scale: float) -> np.ndarray:
    """A (frames, J) array like a generator might emit, good or bad, at 100 fps."""
    rng = np.random.default_rng(seed)
    J = robot.dof
    t = np.arange(frames)[:, None] / 100.0
    mid = 0.5 * (robot.lower + robot.upper)
    half = 0.5 * (robot.upper - robot.lower)
    if kind == "noise":
        return mid + scale * half * rng.normal(size=(frames, J))
    if kind == "constant":
        return np.tile(mid + scale * half * rng.uniform(-1.2, 1.2, J), (frames, 1))
    if kind == "tiny":
        return rng.uniform(robot.lower, robot.upper, size=(frames, J)) * 1e-3
    out = robot.stand_pose + scale * half * np.sin(2 * np.pi * rng.uniform(0.2, 3.0, J) * t + rng.uniform(0, 6, J))
    if kind == "spikes":
        idx = rng.integers(0, frames, size=max(1, frames // 20))
        out[idx, rng.integers(0, J, size=idx.size)] += rng.choice([-1, 1], size=idx.size) * 5.0
    elif kind == "nan":
        mask = rng.random((frames, J)) < 0.2
        out[mask] = rng.choice([np.nan, np.inf, -np.inf], size=int(mask.sum()))
    elif kind == "out_of_range":
        out += rng.choice([-1, 1], size=J) * 3.0 * half
    elif kind == "steps":
        out = np.repeat(rng.uniform(robot.lower - 0.5, robot.upper + 0.5, size=(max(1, frames // 50), J)), 50,
                        axis=0)[:frames]
    return out


@pytest.fixture(scope="module", params=["nao", "op2"])
def robot(request) -> Robot:
    return load_robot(request.param)


def _assert_safe_invariants(robot: Robot, out: Trajectory) -> None:
    """Every property make_safe promises, checked directly (not through check_safe)."""
    a, t = out.angles, out.times
    assert out.joint_names == robot.joint_names
    assert np.all(np.isfinite(a))
    assert t[0] >= FIRST_KEY_TIME_S - 1e-12
    assert np.all(np.diff(t) > 0)
    lower, upper = margin_bounds(robot, DEFAULT_MARGIN_RAD)
    assert np.all(a >= lower - 1e-9) and np.all(a <= upper + 1e-9)
    assert np.all(a >= robot.lower) and np.all(a <= robot.upper)
    vplan = robot.velocity_limit * DEFAULT_VELOCITY_FRACTION
    if out.frames > 1:
        speed = np.abs(np.diff(a, axis=0)) / np.diff(t)[:, None]
        assert np.all(speed <= vplan * (1 + 1e-6) + 1e-9)
    if out.frames > 2:
        acc = np.abs(np.diff(a, n=2, axis=0)) / (np.diff(t)[1:, None] ** 2)
        assert np.all(acc <= acceleration_limit(robot) * (1 + 1e-4) + 1e-3)
    # starts (one frame after 0 s) next to the stand pose, ends on it
    start_speed = np.abs(a[0] - robot.stand_pose) / t[0]
    assert np.all(start_speed <= robot.velocity_limit)
    assert np.allclose(a[-1], robot.stand_pose, atol=1e-6)


@SETTINGS
@given(kind=st.sampled_from(KINDS), frames=st.integers(1, 400), seed=st.integers(0, 2**32 - 1),
       scale=st.floats(0.0, 2.0))
def test_make_safe_outputs_obey_every_limit(robot: Robot, kind: str, frames: int, seed: int, scale: float) -> None:
    raw = generator_output(robot, kind, frames, seed, scale)
    out = make_safe(robot, raw)
    _assert_safe_invariants(robot, out)
    assert check_safe(robot, out) == []
    # the dance keeps its timing: input frames, then the ramp out and the hold
    assert out.duration_s >= (frames - 1) / 100.0


def test_make_safe_long_dance(robot: Robot) -> None:
    raw = generator_output(robot, "noise", 12000, 7, 1.0)  # 2 minutes of noise
    out = make_safe(robot, raw)
    _assert_safe_invariants(robot, out)
    assert out.duration_s > 119.0


def test_feasible_dance_is_kept_exactly(robot: Robot) -> None:
    """A slow dance well inside the limits is not changed between the ramps."""
    t = np.arange(2000) / 100.0
    amp = 0.1 * (robot.upper - robot.lower) / 2
    raw = np.clip(robot.stand_pose, robot.lower + 0.2, robot.upper - 0.2) + amp * np.sin(2 * np.pi * 0.3 * t)[:, None]
    out = make_safe(robot, raw)
    ramp_in = out.metadata["safety"]["ramp_in_s"]
    inside = (out.times > ramp_in + 0.5) & (out.times < t[-1] - 0.5)
    expected = Trajectory.from_fps(robot.joint_names, raw).sample(out.times[inside])
    assert np.max(np.abs(out.angles[inside] - expected)) < 1e-9
    assert out.metadata["safety"]["clipped_values"] == 0
    assert out.metadata["safety"]["spikes_removed"] == 0


def test_invalid_values_hold_the_last_valid_one(robot: Robot) -> None:
    raw = np.tile(robot.stand_pose, (600, 1))
    j = 0
    target = float(np.clip(robot.stand_pose[j] + 0.3, robot.lower[j] + 0.05, robot.upper[j] - 0.05))
    raw[100:400, j] = target
    raw[400:500, j] = np.nan  # held at target
    raw[:, 1] = np.inf        # never valid: stand pose
    out = make_safe(robot, raw)
    at = lambda s: out.angles[np.argmin(np.abs(out.times - s))]  # noqa: E731
    assert at(4.7)[j] == pytest.approx(target, abs=1e-6)
    assert np.allclose(out.angles[:, 1], np.clip(robot.stand_pose[1], robot.lower[1] + DEFAULT_MARGIN_RAD,
                                                 robot.upper[1] - DEFAULT_MARGIN_RAD))
    assert out.metadata["safety"]["invalid_values"] == 100 + 600


def test_spike_is_removed_not_smeared(robot: Robot) -> None:
    raw = np.tile(robot.stand_pose, (800, 1))
    raw[400, 0] += 1.5  # one-frame spike
    out = make_safe(robot, raw)
    assert out.metadata["safety"]["spikes_removed"] >= 1
    assert np.max(np.abs(out.angles[:, 0] - robot.stand_pose[0])) < 1e-9


def test_ramps_start_and_end_in_stand_pose(robot: Robot) -> None:
    far = np.clip(robot.stand_pose + 0.6, robot.lower + 0.1, robot.upper - 0.1)
    traj = Trajectory.from_fps(robot.joint_names, np.tile(far, (500, 1)))
    ramped = add_ramps(robot, traj)
    assert np.allclose(ramped.angles[0], robot.stand_pose)
    assert np.allclose(ramped.angles[-1], robot.stand_pose)
    ramps = ramped.metadata["ramps"]
    assert 0.5 <= ramps["ramp_in_s"] <= 3.0 and 0.5 <= ramps["ramp_out_s"] <= 3.0
    # the ramp is sized so its speed stays within half the nominal limit
    speed = np.abs(np.diff(ramped.angles, axis=0)) / np.diff(ramped.times)[:, None]
    assert np.all(speed <= 0.5 * robot.velocity_limit * 1.01)
    # timing kept: the dance's frames keep their times, the ramp out is appended
    assert np.allclose(ramped.times[:500], traj.times)


def test_coupled_column_is_dropped_and_derived() -> None:
    nao = load_robot("nao")
    names = list(nao.joint_names) + ["RHipYawPitch"]
    angles = np.tile(np.concatenate([nao.stand_pose, [0.4]]), (300, 1))  # RHipYawPitch disagrees
    out = make_safe(nao, Trajectory.from_fps(names, angles))
    assert "RHipYawPitch" not in out.joint_names
    derived = coupled_angles(nao, out.joint_names, out.angles)["RHipYawPitch"]
    assert np.array_equal(derived, out.angles[:, out.joint_names.index("LHipYawPitch")])


# --- check_safe catches every kind of problem ---------------------------------------------------
def _safe(robot: Robot) -> Trajectory:
    return make_safe(robot, np.tile(robot.stand_pose, (300, 1)))


def test_check_safe_catches_position() -> None:
    nao = load_robot("nao")
    traj = _safe(nao)
    a = traj.angles.copy()
    a[100, 0] = nao.upper[0] - CHECK_MARGIN_RAD / 2  # inside the limit but not the margin
    problems = check_safe(nao, Trajectory(traj.joint_names, traj.times, a))
    assert any("HeadYaw" in p and "above upper" in p for p in problems)


def test_check_safe_catches_speed_and_acceleration() -> None:
    nao = load_robot("nao")
    traj = _safe(nao)
    a = traj.angles.copy()
    a[150:, 0] += 0.5 * nao.velocity_limit[0] * 0.01 * np.arange(a.shape[0] - 150)  # a kink
    problems = check_safe(nao, Trajectory(traj.joint_names, traj.times, a))
    assert any("acceleration" in p for p in problems)
    a[200, 2] += 0.2  # 20 rad/s
    problems = check_safe(nao, Trajectory(traj.joint_names, traj.times, a))
    assert any("LShoulderPitch: speed" in p for p in problems)


def test_check_safe_catches_timing_and_start() -> None:
    nao = load_robot("nao")
    traj = _safe(nao)
    early = Trajectory(traj.joint_names, traj.times - 0.015, traj.angles)
    assert any("first frame" in p for p in check_safe(nao, early))
    a = traj.angles.copy()
    a[:, 0] = nao.stand_pose[0] + 0.5  # a jump from the stand pose at 0 s
    assert any("speed" in p for p in check_safe(nao, Trajectory(traj.joint_names, traj.times, a),
                                                acceleration=False))
    sparse = Trajectory(traj.joint_names, traj.times, traj.angles)
    assert any("closer than" in p for p in check_safe(nao, sparse, min_spacing_s=0.02))


def test_check_safe_catches_coupling_and_missing_joints() -> None:
    nao = load_robot("nao")
    traj = _safe(nao)
    names = list(traj.joint_names) + ["RHipYawPitch"]
    angles = np.column_stack([traj.angles, traj.angles[:, names.index("LHipYawPitch")] + 0.1])
    assert any("RHipYawPitch does not follow" in p for p in check_safe(nao, Trajectory(names, traj.times, angles)))
    assert check_safe(nao, traj.reorder(nao.joint_names[:-1]))[0].startswith("joints")


def test_bad_arguments_raise_choreo_errors() -> None:
    nao = load_robot("nao")
    with pytest.raises(TrajectoryError):
        make_safe(nao, np.zeros((10, nao.dof + 1)))
    with pytest.raises(SafetyError):
        make_safe(nao, np.zeros((10, nao.dof)), margin_rad=1.0)
    with pytest.raises(SafetyError):
        make_safe(nao, np.zeros((10, nao.dof)), velocity_fraction=0.0)


def test_robot_built_from_config_and_safety_table() -> None:
    """A robot.toml ``[safety]`` table sets the planning limits (robot built without MuJoCo)."""
    data = {
        "name": "arm2", "mjcf": "none.xml", "control_period_s": 0.01,
        "joints": [{"name": "a", "lower": -1.0, "upper": 1.0, "velocity": 2.0, "effort": 1.0},
                   {"name": "b", "lower": 0.0, "upper": 0.5, "velocity": 1.0, "effort": 1.0}],
        "safety": {"margin_rad": 0.05, "velocity_fraction": 0.5, "acceleration_time_s": 0.2},
    }
    robot = Robot(parse_config(data, Path("/nonexistent")))
    raw = generator_output(robot, "noise", 300, 1, 2.0)
    out = make_safe(robot, raw)
    # joint b's stand pose (0.0) is inside its limits but not the margin: allowed, nothing else is
    assert np.all(out.angles[:, 0] >= -0.95 - 1e-9) and np.all(out.angles[:, 0] <= 0.95 + 1e-9)
    assert np.all(out.angles[:, 1] >= 0.0) and np.all(out.angles[:, 1] <= 0.45 + 1e-9)
    assert check_safe(robot, out, margin_rad=0.05) == []
    speed = np.abs(np.diff(out.angles, axis=0)) / 0.01
    assert np.all(speed <= 0.5 * robot.velocity_limit + 1e-9)
    acc = np.abs(np.diff(out.angles, n=2, axis=0)) / 1e-4
    assert np.all(acc <= robot.velocity_limit / 0.2 * (1 + 1e-4) + 1e-3)
    assert out.metadata["safety"]["margin_rad"] == 0.05
    assert math.isclose(out.times[0], FIRST_KEY_TIME_S)


@SETTINGS
@given(kind=st.sampled_from(("noise", "smooth", "spikes", "steps")), seed=st.integers(0, 2**32 - 1),
       scale=st.floats(0.1, 2.0), place=st.floats(0.0, 1.0), amount=st.floats(0.1, 1.0))
def test_a_dance_changed_in_one_stretch_is_made_safe_again_there_only(robot: Robot, kind: str, seed: int,
                                                                       scale: float, place: float,
                                                                       amount: float) -> None:
    """``resafe_near``: a repair's candidate (a safe dance pulled towards the stand pose in one stretch)
    is made safe near the stretch; every other frame is the safe dance's, bit for bit."""
    from choreo.dance.repair import attenuate, window_weights

    base = make_safe(robot, generator_output(robot, kind, 1200, seed, scale))
    start = float(base.times[0] + place * (base.duration_s - 2.0))
    weights = amount * window_weights(base.times, start, start + 1.0, 0.5)
    touched = np.flatnonzero(weights > 0)
    candidate = attenuate(robot, base, weights, np.ones(robot.dof, dtype=bool))
    out = resafe_near(robot, base, candidate, int(touched[0]), int(touched[-1]))
    if out is None:  # it did not settle: choreo then makes the whole dance safe again
        return
    _assert_safe_invariants(robot, out)
    assert check_safe(robot, out, from_stand=False) == []
    settle = round(SETTLE_S * 100)
    outside = np.ones(base.frames, dtype=bool)
    outside[max(0, touched[0] - settle):touched[-1] + settle + 1] = False
    assert np.array_equal(out.angles[outside], base.angles[outside])


def test_a_change_made_safe_near_it_is_what_make_safe_makes_of_it(robot: Robot) -> None:
    t = np.arange(2000) / 100.0
    amp = 0.1 * (robot.upper - robot.lower) / 2
    raw = np.clip(robot.stand_pose, robot.lower + 0.2, robot.upper - 0.2) + amp * np.sin(2 * np.pi * 0.3 * t)[:, None]
    base = make_safe(robot, raw)
    candidate = Trajectory(base.joint_names, base.times, base.angles.copy())
    candidate.angles[900:1100] = robot.stand_pose + 0.5 * (base.angles[900:1100] - robot.stand_pose)
    candidate.angles[850:900] = base.angles[850:900] + (candidate.angles[900] - base.angles[900]) * \
        np.linspace(0, 1, 50)[:, None]  # eased in: its corners are faster than the acceleration bound
    candidate.angles[1100:1150] = candidate.angles[1099] + (base.angles[1150] - candidate.angles[1099]) * \
        np.linspace(0, 1, 51)[1:, None]
    out = resafe_near(robot, base, candidate, 850, 1149)
    full = make_safe(robot, candidate, ramps=False)
    assert out is not None and np.allclose(out.times, full.times, rtol=0, atol=1e-9)
    assert np.max(np.abs(out.angles - full.angles)) < 1e-6
    assert 1e-5 < np.max(np.abs(out.angles - candidate.angles)) < 0.01  # the filter acted, as make_safe's does
    assert resafe_near(robot, base, Trajectory(base.joint_names, base.times[:-1], base.angles[:-1]), 0, 5) is None
