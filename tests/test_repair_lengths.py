"""The repair when ``make_safe`` changes a dance's length (issue 23, point 4).

``make_safe`` appends its ramp back to the stand pose (at least 0.7 s: the dance grows) and resamples
to 100 frames/s (a faster-sampled dance shrinks). The repair's global stage used to weight its
whole-body attenuation on the times of the dance before the legs' attempt, so ``choreo dance`` died with
"internal error: ValueError: operands could not be broadcast together". Here a tiny biped whose
importer put its hips in the arm chains (as issue 23's head joints listed as an arm) falls whatever its
"legs" do, so every repair reaches the whole-body stage: it must end in a verified dance, or exit 3
with nothing written, never an internal error.
"""

from __future__ import annotations

import json
import shutil
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from conftest import DATA
from test_dance import _checkpoint

from choreo.cli.main import main
from choreo.dance.pipeline import make_dance
from choreo.dance.repair import attenuate, changed, repair, window_weights
from choreo.errors import VerificationError
from choreo.export import read_dance
from choreo.motion.safety import check_safe, make_safe
from choreo.motion.simulation import Simulator, simulate
from choreo.motion.trajectory import Trajectory
from choreo.robot import Robot

#: the hips in the arm chains, the neck taken for the spine: the repair's "legs" are the neck alone
MISLABELLED_CHAINS = '[chains]\nspine = ["neck"]\nleft_arm = ["l_hip"]\nright_arm = ["r_hip"]\n'
HIPS_FORWARD = np.array([0.0, 1.4, 1.4])  # rad (neck, l_hip, r_hip): the torso tips backwards


def _mislabelled_biped(folder: Path) -> Path:
    """tests/data/tiny_biped in ``folder``, its ``[chains]`` replaced by :data:`MISLABELLED_CHAINS`."""
    shutil.copytree(DATA / "tiny_biped", folder)
    toml = (folder / "robot.toml").read_text()
    (folder / "robot.toml").write_text(toml[:toml.index("[chains]")] + MISLABELLED_CHAINS)
    return folder


@pytest.fixture(scope="module")
def biped(tmp_path_factory) -> Robot:
    return Robot.from_dir(_mislabelled_biped(tmp_path_factory.mktemp("robots") / "tiny_biped"))


def _tipping_dance(robot: Robot, fps: float, seconds: float = 6.0) -> Trajectory:
    """Standing, then from 1 s both hips forward in 0.5 s and held: the biped falls at about 1.3 s."""
    t = np.arange(0.0, seconds, 1.0 / fps)
    w = np.clip((t - 1.0) / 0.5, 0.0, 1.0)[:, None]
    return Trajectory(robot.joint_names, t, robot.stand_pose + w * (HIPS_FORWARD - robot.stand_pose), {})


@pytest.mark.parametrize("fps, change", [(200.0, "shortens"), (100.0, "lengthens")])
@pytest.mark.parametrize("local_rounds", [0, 4])
def test_repair_reaches_the_whole_body_whatever_make_safe_does_to_the_length(biped, fps, change, local_rounds):
    dance = _tipping_dance(biped, fps)
    resafe = partial(make_safe, biped, ramps=True)  # its ramps lengthen a dance, its resampling shortens one
    safe_frames = resafe(dance).frames
    assert (safe_frames < dance.frames) if change == "shortens" else (safe_frames > dance.frames)
    with Simulator(biped, nthread=1) as sim:
        fixed = repair(biped, dance, sim.play, make_safe=resafe, local_rounds=local_rounds)
    stages = [(h.get("stage"), h.get("joints")) for h in fixed.history[1:]]
    assert ("global", "legs") in stages and ("global", "whole_body") in stages  # the branch that crashed
    assert fixed.repaired and fixed.completed
    assert check_safe(biped, fixed.trajectory) == []
    again = simulate(biped, fixed.trajectory)
    assert not again.fell and again.completion_ratio == 1.0


def _song(path: Path, seconds: float = 5.0, rate: int = 16000) -> Path:
    """Clicks at 120 bpm over a quiet tone: a short song with a beat."""
    t = np.arange(int(seconds * rate)) / rate
    clicks = (np.mod(t, 0.5) < 0.02) * np.sin(2 * np.pi * 1000 * t)
    sf.write(path, 0.1 * np.sin(2 * np.pi * 220 * t) + 0.6 * clicks, rate)
    return path


@pytest.fixture(scope="module")
def falling_model(biped, tmp_path_factory) -> Path:
    """An untrained G near :data:`HIPS_FORWARD`: its dance falls within the first second."""
    return _checkpoint(biped, tmp_path_factory.mktemp("model"), HIPS_FORWARD)


def test_choreo_dance_repairs_a_robot_whose_legs_cannot_save_it(biped, falling_model, tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    _mislabelled_biped(home / "robots" / "tiny_biped")
    monkeypatch.setenv("CHOREO_HOME", str(home))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "dance.csv"
    code = main(["dance", str(_song(tmp_path / "song.wav")), "--robot", "tiny_biped", "--export", str(out),
                 "--checkpoint", str(falling_model), "--json"])
    captured = capsys.readouterr()
    assert "internal error" not in captured.err and "Traceback" not in captured.err
    assert code == 0, captured.err
    report = json.loads(captured.out)
    assert report["verified"] and report["repaired"] and report["completion_ratio"] == 1.0
    assert report["repair_rounds"] >= 6  # 4 local rounds, the legs' global attempt, the whole body's
    assert sorted(p.name for p in out_dir.iterdir()) == ["dance.csv"]
    back = read_dance(out, biped)
    assert check_safe(biped, back) == []
    assert not simulate(biped, back).fell


def test_a_dance_still_falling_when_the_rounds_run_out_is_refused_and_not_written(biped, falling_model, tmp_path):
    out = tmp_path / "dance.csv"
    with pytest.raises(VerificationError, match="nothing was written") as refused:
        make_dance(_song(tmp_path / "song.wav"), biped, out, checkpoint=falling_model, max_repair_rounds=2)
    assert refused.value.exit_code == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["song.wav"]


def test_the_global_stage_leaves_the_spots_the_local_fixes_made_stand_as_they_are():
    """Two tips 8 s apart on the tiny biped (its legs labelled right): one local round makes the
    first stand, and the global stage then acts from 6 s (4 leads) before the second fall on, not
    from the first trouble spot: the dance before that is the locally fixed one, to rounding."""
    robot = Robot.from_dir(DATA / "tiny_biped")
    t = np.arange(0.0, 14.0, 0.01)
    tips = sum(np.clip(1.0 - np.abs(t - c) / 0.4, 0.0, 1.0) for c in (2.0, 10.0))[:, None]
    dance = Trajectory(robot.joint_names, t, robot.stand_pose + tips * (HIPS_FORWARD - robot.stand_pose), {})
    resafe = partial(make_safe, robot, ramps=True)
    with Simulator(robot, nthread=1) as sim:
        local = repair(robot, dance, sim.play, make_safe=resafe, local_rounds=1, max_rounds=1)
        fixed = repair(robot, dance, sim.play, make_safe=resafe, local_rounds=1)
    first, second = fixed.history[0]["fall_time_s"], local.history[-1]["fall_time_s"]
    assert first < 2.5 and 9.0 < second < 10.5  # the local round moved the fall to the second tip
    assert fixed.completed and any(h.get("stage") == "global" for h in fixed.history)
    n = int(np.sum(local.trajectory.times < second - 6.0 - 0.5))  # the global attenuation fades in from here
    assert local.trajectory.times[n] > 3.0  # past the first tip's local window
    np.testing.assert_array_equal(fixed.trajectory.times[:n], local.trajectory.times[:n])
    np.testing.assert_allclose(fixed.trajectory.angles[:n], local.trajectory.angles[:n], rtol=0, atol=1e-12)
    after = (fixed.trajectory.times > second - 6.0) & (fixed.trajectory.times < second)
    assert np.abs(fixed.trajectory.angles[after] - robot.stand_pose).max() \
        < 0.9 * np.abs(local.trajectory.sample(fixed.trajectory.times[after]) - robot.stand_pose).max()


def test_the_global_stage_tries_its_least_attenuation_first_and_stops_where_that_stands():
    """A tip the legs' weakest tail attenuation (1/8) saves: the global stage verifies that one
    alone (a verification that stands plays every servo model to the end; one that falls stops at
    the fall), where bisecting down from the full attenuation took four."""
    robot = Robot.from_dir(DATA / "tiny_biped")
    t = np.arange(0.0, 14.0, 0.01)
    tip = 0.6 * np.clip(1.0 - np.abs(t - 8.0) / 0.4, 0.0, 1.0)[:, None]
    dance = Trajectory(robot.joint_names, t, robot.stand_pose + tip * (HIPS_FORWARD - robot.stand_pose), {})
    resafe = partial(make_safe, robot, ramps=False)
    with Simulator(robot, nthread=1) as sim:
        assert sim.play(dance).fell
        fixed = repair(robot, dance, sim.play, make_safe=resafe, local_rounds=0)
        harder = Trajectory(robot.joint_names, t, robot.stand_pose + 0.65 / 0.6 * tip * (HIPS_FORWARD - robot.stand_pose), {})
        bisected = repair(robot, harder, sim.play, make_safe=resafe, local_rounds=0)
    assert fixed.completed and [(h["stage"], h["amount"]) for h in fixed.history[1:]] == [("global", 0.125)]
    amounts = [h["amount"] for h in bisected.history[1:]]
    assert bisected.completed and amounts[:2] == [0.125, 1.0] and bisected.history[1]["fall_time_s"] is not None
    passed = [h["amount"] for h in bisected.history[1:] if h["fall_time_s"] is None]
    fell = [h["amount"] for h in bisected.history[1:] if h["fall_time_s"] is not None]
    assert min(passed) > max(fell) and min(passed) - max(fell) <= 0.13  # the least that stands, to 1/8


def test_a_dance_written_unverified_records_every_servo_model_played_in_full(biped, falling_model, tmp_path):
    """The repair plays a candidate that falls on one member only until that fall on the others; the
    verdict written with ``--force`` is played in full on every member, as a fresh check plays it."""
    from choreo.dance.pipeline import dance_ensemble
    from choreo.motion.servos import ServoEnsemble

    out = tmp_path / "dance.csv"
    report = make_dance(_song(tmp_path / "song.wav"), biped, out, checkpoint=falling_model, max_repair_rounds=2,
                        force=True)
    assert not report.verified and out.exists()
    recorded = [m["completion_ratio"] for m in report.extra["servo_check"]["members"]]
    with Simulator(biped, nthread=2) as sim:
        fresh = ServoEnsemble(biped, dance_ensemble(biped)).play(sim, read_dance(out, biped))
    assert recorded == pytest.approx([m.result.completion_ratio for m in fresh.members], abs=1e-6)
    assert report.completion_ratio == pytest.approx(fresh.worst.result.completion_ratio, abs=1e-6)


def test_the_global_stage_steps_its_tail_up_where_each_fall_moves_later():
    """Three tips (2, 9, 16 s) on the tiny biped: a local round saves the first, the legs' weakest tail
    (1/8) from 6 s before the second fall saves the second and the robot then falls at the third; the
    next 1/8 starts from 6 s before that fall. The middle tip keeps 7/8 of its motion, where one
    bisected tail for both would have cut it to the third's need (about 3/4)."""
    robot = Robot.from_dir(DATA / "tiny_biped")
    t = np.arange(0.0, 22.0, 0.01)
    amplitudes = (1.0, 0.6, 0.65)
    tips = sum(a * np.clip(1.0 - np.abs(t - c) / 0.4, 0.0, 1.0) for a, c in zip(amplitudes, (2.0, 9.0, 16.0)))
    dance = Trajectory(robot.joint_names, t, robot.stand_pose + tips[:, None] * (HIPS_FORWARD - robot.stand_pose), {})
    resafe = partial(make_safe, robot, ramps=True)
    with Simulator(robot, nthread=1) as sim:
        fixed = repair(robot, dance, sim.play, make_safe=resafe, local_rounds=1)
    rounds = [(h.get("stage"), h.get("amount"), h["fall_time_s"] is None) for h in fixed.history[1:]]
    assert rounds == [("local", 0.5, False), ("global", 0.125, False), ("global", 0.125, True)]
    assert 15.0 < fixed.history[2]["fall_time_s"] < 16.5 and fixed.completed
    hip = robot.joint_names.index("l_hip")
    lift = np.abs(fixed.trajectory.angles[:, hip] - robot.stand_pose[hip]) / abs(HIPS_FORWARD[hip] - robot.stand_pose[hip])
    near = lambda c: np.abs(fixed.trajectory.times - c) < 0.5  # noqa: E731
    assert lift[near(9.0)].max() > 0.85 * amplitudes[1]
    assert lift[near(16.0)].max() < 0.8 * amplitudes[2]


def test_a_candidate_keeps_its_base_frames_before_its_change_bit_for_bit():
    """``make_safe`` run again after a change at 13.5-15 s moves frames seconds before it (its filters
    run both ways); the repair's candidate keeps the frames up to 0.5 s before the change as they were,
    so its simulation is its base's until then, and is ``make_safe``'s from the change on."""
    robot = Robot.from_dir(DATA / "tiny_biped")
    t = np.arange(0.0, 20.0, 0.01)
    wave = np.stack([0.6 * np.sin(2 * np.pi * f * t + p) for f, p in ((1.3, 0.4), (2.1, 2.0), (1.7, 4.1))], axis=1)
    resafe = partial(make_safe, robot, ramps=False)
    base = resafe(Trajectory(robot.joint_names, t, robot.stand_pose + wave, {}))
    weights = 0.125 * window_weights(base.times, 14.0, 15.0, 0.5)
    legs = np.array([n != "neck" for n in robot.joint_names])
    plain = resafe(attenuate(robot, base, weights, legs))
    spliced = changed(robot, base, weights, legs, resafe)
    before = base.times < 13.0
    assert np.abs(plain.angles[before] - base.angles[before]).max() > 1e-3  # make_safe alone moves them
    np.testing.assert_array_equal(spliced.angles[before], base.angles[before])
    after = base.times >= 13.5
    np.testing.assert_array_equal(spliced.angles[after], plain.angles[after])
    assert check_safe(robot, spliced, from_stand=False) == []
