"""A simulation that diverges is reported, not scored; a dance never starts below the fall height (issue 23, point 2).

The unstable robots are tests/data/tiny_biped copied to a temporary folder with one thing made absurd:
servo gains of 1e7 N m/rad (and efforts to match), legs of 1 microgram without armature, or a neck
spring of 1e15 N m/rad. MuJoCo then warns "Nan, Inf or huge value in QACC" and resets the state, or the
velocities run to 1e5 rad/s; before, such rollouts were scored as "stood" or as ordinary falls.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA
from test_dance import _checkpoint
from test_repair_lengths import _song

from choreo.cli.main import main
from choreo.dance.pipeline import make_dance
from choreo.errors import VerificationError
from choreo.motion import simulation
from choreo.motion.safety import make_safe
from choreo.motion.simulation import Simulator, simulate, start_pose_problem
from choreo.motion.trajectory import Trajectory
from choreo.robot import Robot

HIPS_AT_LIMIT = np.array([0.0, 1.5, 1.5])  # rad (neck, l_hip, r_hip): legs swung forward, torso at 0.133 m


def _biped(folder: Path, toml: dict[str, str] | None = None, xml: dict[str, str] | None = None) -> Path:
    """tests/data/tiny_biped in ``folder`` with the text replacements ``toml`` and ``xml`` made."""
    shutil.copytree(DATA / "tiny_biped", folder)
    for name, subs in (("robot.toml", toml or {}), ("tiny.xml", xml or {})):
        text = (folder / name).read_text()
        for old, new in subs.items():
            assert old in text
            text = text.replace(old, new)
        (folder / name).write_text(text)
    return folder


HUGE_GAINS = {"kp = 20.0": "kp = 1e7", "effort = 4.0": "effort = 1e12", "effort = 1.0": "effort = 1e12"}
FEATHER_LEGS = {'mass="0.2"': 'mass="1e-9"', 'mass="0.1"': 'mass="1e-9"', 'armature="0.01"': 'armature="0"',
                'damping="0.2"': 'damping="0"'}
STIFF_NECK = {'range="-1 1"/>': 'range="-1 1" stiffness="1e15" springref="0.5"/>'}


@pytest.fixture(scope="module")
def huge_gains(tmp_path_factory) -> Robot:
    return Robot.from_dir(_biped(tmp_path_factory.mktemp("robots") / "tiny_biped", toml=HUGE_GAINS))


def _hold(robot: Robot, seconds: float, pose: np.ndarray | None = None) -> Trajectory:
    frames = int(seconds * 100) + 1
    return Trajectory.from_fps(robot.joint_names, np.tile(robot.stand_pose if pose is None else pose, (frames, 1)))


def _huge_neck(robot: Robot, value: float = 1e30) -> Trajectory:
    """Stand for 1 s, then the neck commanded to ``value`` rad for 2 s."""
    angles = np.tile(robot.stand_pose, (300, 1))
    angles[100:, 0] = value
    return Trajectory.from_fps(robot.joint_names, angles)


def test_a_dance_with_huge_angles_is_unstable_not_stood(tiny_robot):
    result = simulate(tiny_robot, _huge_neck(tiny_robot))
    assert result.unstable and result.unstable_time_s == pytest.approx(1.0)
    assert "neck" in result.instability and "1e+30" in result.instability and "MuJoCo refuses" in result.instability
    # it counts as a fall at that time for every caller reading fell / fall_time_s / fallen
    assert result.fell and result.fall_time_s == pytest.approx(1.0)
    assert result.fallen[100:].all() and not result.fallen[:100].any()
    assert result.to_dict()["unstable"] and result.to_dict()["completion_ratio"] is None
    assert result.simulated_s < 2.5  # the rollout stopped at its chunk


def test_angles_beyond_the_limits_but_playable_are_still_scored(tiny_robot):
    result = simulate(tiny_robot, _huge_neck(tiny_robot, 1e6))  # a saturated servo: MuJoCo plays it
    assert not result.unstable and not result.fell
    assert any(v.joint == "neck" and v.kind == "position" for v in result.violations)


@pytest.mark.parametrize("toml, xml, detail", [
    (HUGE_GAINS, None, ""),
    ({"kv = 0.2": "kv = 0.0"}, FEATHER_LEGS, "velocity"),
    (None, STIFF_NECK, "acceleration at DOF"),
], ids=["huge_gains", "feather_legs", "stiff_neck"])
def test_a_model_whose_simulation_blows_up_is_unstable(tmp_path, toml, xml, detail):
    robot = Robot.from_dir(_biped(tmp_path / "tiny_biped", toml=toml, xml=xml))
    result = simulate(robot, _hold(robot, 3.0))
    assert result.unstable and result.fell, result.fall_reason
    assert result.unstable_time_s < 0.1 and result.fall_time_s <= result.unstable_time_s
    assert result.instability.startswith(f"the simulation diverged at t = {result.unstable_time_s:.3f} s")
    assert detail in result.instability and "timestep (2 ms)" in result.instability
    assert result.fall_reason == result.instability  # not "torso tilted" or "torso height": the cause
    assert result.simulated_s <= 1.0


def test_a_reset_in_the_first_step_is_seen(tmp_path):
    robot = Robot.from_dir(_biped(tmp_path / "tiny_biped", xml=STIFF_NECK))
    result = simulate(robot, _hold(robot, 1.0))
    assert result.unstable_time_s == pytest.approx(robot.mj_model.opt.timestep)
    assert "MuJoCo reset the state" in result.instability


def test_a_fall_just_before_the_divergence_is_the_divergence_whatever_the_chunks(huge_gains, monkeypatch):
    dance = _hold(huge_gains, 1.0)
    whole = simulate(huge_gains, dance)
    assert whole.unstable and whole.fall_time_s < whole.unstable_time_s  # the state tipped the torso first
    chunk_steps = round(huge_gains.config.substeps)
    assert round(whole.fall_time_s / huge_gains.mj_model.opt.timestep) % chunk_steps == 0  # a chunk's last step
    monkeypatch.setattr(simulation, "CHUNK_S", huge_gains.config.substeps * huge_gains.mj_model.opt.timestep)
    small = simulate(huge_gains, dance)  # one control tick per chunk: the divergence is in the next one
    assert (small.fall_time_s, small.unstable_time_s, small.instability) == \
        (whole.fall_time_s, whole.unstable_time_s, whole.instability)


def test_only_the_diverging_rollout_of_a_batch_is_unstable(tiny_robot):
    falling = np.tile(tiny_robot.stand_pose, (400, 1))
    falling[50:, 1:] = 1.4
    dances = [_hold(tiny_robot, 4.0), _huge_neck(tiny_robot), Trajectory.from_fps(tiny_robot.joint_names, falling)]
    with Simulator(tiny_robot, nthread=2) as sim:
        batch = sim.play_many(dances)
    assert [r.unstable for r in batch] == [False, True, False]
    assert [r.fell for r in batch] == [False, True, True]
    single = simulate(tiny_robot, dances[2])
    assert batch[2].fall_time_s == pytest.approx(single.fall_time_s) and batch[2].fall_reason == single.fall_reason


# --- a dance never starts below the fall height ------------------------------------------------
def test_a_first_pose_below_the_fall_height_is_named_not_a_first_step_fall(tiny_robot):
    problem = start_pose_problem(tiny_robot, HIPS_AT_LIMIT)
    assert problem is not None and problem.startswith(
        "the first pose is below the fall height: torso at 0.133 m, fall below 0.150 m")
    assert start_pose_problem(tiny_robot, tiny_robot.stand_pose) is None
    result = simulate(tiny_robot, _hold(tiny_robot, 2.0, HIPS_AT_LIMIT))
    assert result.fell and result.fall_time_s == 0.0 and result.fall_reason == problem
    assert result.fallen.all() and result.completion_ratio == 0.0 and not result.unstable
    assert result.simulated_s == 0.0  # nothing to simulate


def test_start_pose_problem_refuses_angles_no_simulation_can_play(tiny_robot):
    assert "NaN, infinite or huge" in start_pose_problem(tiny_robot, np.array([np.nan, 0.0, 0.0]))
    assert "NaN, infinite or huge" in start_pose_problem(tiny_robot, np.array([0.0, 1e30, 0.0]))


def test_a_safe_dance_starts_from_the_stand_pose_whatever_its_first_pose(tiny_robot):
    crouched = np.tile(HIPS_AT_LIMIT, (400, 1))  # G's dance, below the fall height from its first frame on
    assert start_pose_problem(tiny_robot, crouched[0]) is not None
    safe = make_safe(tiny_robot, crouched)
    assert np.max(np.abs(safe.angles[0] - tiny_robot.stand_pose)) < 1e-3  # the ramp in starts at the stand pose
    assert start_pose_problem(tiny_robot, safe.angles[0]) is None
    result = simulate(tiny_robot, safe)
    assert not result.fell or result.fall_time_s > 0.1, result.fall_reason  # no first-step fall


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_make_safe_ramps_in_from_the_stand_pose_on_the_built_in_robots(name):
    from choreo.robot import load_robot

    robot = load_robot(name)
    for extreme in (robot.lower, robot.upper):  # every joint at a limit: far below the fall height
        raw = np.tile(extreme, (300, 1))
        assert start_pose_problem(robot, raw[0]) is not None
        first = make_safe(robot, raw).angles[0]
        assert np.max(np.abs(first - robot.stand_pose)) < 1e-3 and start_pose_problem(robot, first) is None


# --- what the commands do with an unstable simulation ------------------------------------------
def test_choreo_simulate_says_error_and_exits_4(tiny_robot, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path / "home"))
    _biped(tmp_path / "home" / "robots" / "tiny_biped")
    dance = tmp_path / "huge.npz"
    _huge_neck(tiny_robot).save(dance)
    assert main(["simulate", str(dance), "--robot", "tiny_biped"]) == 4
    err = capsys.readouterr().err
    assert "error: tiny_biped: the dance commands neck to 1e+30 at t = 1.000 s" in err
    assert "not scored" in err and "stood" not in err and "completion" not in err
    assert main(["simulate", str(dance), "--robot", "tiny_biped", "--json"]) == 4
    report = json.loads(capsys.readouterr().out)
    assert report["unstable"] and report["unstable_time_s"] == 1.0 and report["completion_ratio"] is None


@pytest.mark.parametrize("force", [False, True])
def test_choreo_dance_refuses_an_unstable_model_and_writes_nothing(huge_gains, tmp_path, force):
    model = _checkpoint(huge_gains, tmp_path / "model", huge_gains.stand_pose)
    song = _song(tmp_path / "song.wav", seconds=3.0)
    out = tmp_path / "out" / "dance.csv"
    out.parent.mkdir()
    with pytest.raises(VerificationError, match="the simulation diverged at t = .*nothing was written") as refused:
        make_dance(song, huge_gains, out, checkpoint=model, force=force)
    assert refused.value.exit_code == 3 and "timestep" in str(refused.value)
    assert list(out.parent.iterdir()) == []


def test_choreo_simulate_on_the_servo_ensemble_exits_4_when_a_member_diverges(tiny_robot, tmp_path, monkeypatch,
                                                                                capsys):
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path / "home"))
    _biped(tmp_path / "home" / "robots" / "tiny_biped")
    dance = tmp_path / "huge.npz"
    _huge_neck(tiny_robot).save(dance)
    assert main(["simulate", str(dance), "--robot", "tiny_biped", "--servos", "ensemble"]) == 4
    captured = capsys.readouterr()
    assert "diverged" in captured.out and "not scored" in captured.out  # the members' table
    assert main(["simulate", str(dance), "--robot", "tiny_biped", "--servos", "ensemble", "--json"]) == 4
    report = json.loads(capsys.readouterr().out)
    assert report["members"] and all(m["unstable"] for m in report["members"])
