"""Retargeting human dances onto robots, the ``retarget`` / ``prepare`` commands and the training set."""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import soundfile as sf
from scipy.interpolate import CubicSpline
from scipy.ndimage import uniform_filter1d

from choreo.errors import ChoreoError
from choreo.human import HumanMotion
from choreo.human.tang import load_tang
from choreo.motion.trajectory import Trajectory
from choreo.retarget import Retargeter, RetargetOptions, limb_errors
from choreo.retarget.kinematics import RobotKinematics
from choreo.retarget.quality import human_from_robot
from choreo.robot import Robot, load_robot
from choreo.training.prepared import is_prepared, load_prepared, prepare
from tests.conftest import run_cli

# --- a robot unlike NAO and OP2: own names, a 2-DOF spine, 3-DOF shoulders and hips ------------
SPINE_MJCF = """<mujoco model="spiny">
  <worldbody>
    <body name="base" pos="0 0 0.42">
      <geom type="box" size="0.05 0.08 0.04" mass="1"/>
      <site name="hip_centre" pos="0 0 0"/>
      <body name="belly" pos="0 0 0.05">
        <joint name="twist" axis="0 0 1" range="-1 1"/>
        <joint name="bow" axis="0 1 0" range="-0.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.18" size="0.04" mass="1"/>
        <site name="collar" pos="0 0 0.2"/>
        <body name="skull" pos="0 0 0.2">
          <joint name="nod" axis="0 1 0" range="-0.7 0.7"/>
          <geom type="sphere" size="0.05" pos="0 0 0.06" mass="0.2"/>
          <site name="crown" pos="0.01 0 0.11"/>
        </body>
        ARMS
      </body>
      LEGS
    </body>
  </worldbody>
</mujoco>"""
ARM = """<body name="{s}_upper" pos="0 {y} 0.18">
          <joint name="{s}_a1" axis="0 1 0" range="-2 2"/>
          <joint name="{s}_a2" axis="1 0 0" range="-1.6 1.6"/>
          <joint name="{s}_a3" axis="0 0 1" range="-1.6 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.02" mass="0.1"/>
          <body name="{s}_lower" pos="0 0 -0.12">
            <joint name="{s}_bend" axis="0 1 0" range="-2.2 0"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.11" size="0.02" mass="0.1"/>
            <site name="{s}_palm" pos="0 0 -0.11"/>
          </body>
        </body>"""
LEG = """<body name="{s}_thigh" pos="0 {y} -0.03">
        <joint name="{s}_h1" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="{s}_h2" axis="1 0 0" range="-0.8 0.8"/>
        <joint name="{s}_h3" axis="0 1 0" range="-1.8 0.8"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.15" size="0.025" mass="0.2"/>
        <body name="{s}_calf" pos="0 0 -0.15">
          <joint name="{s}_knee" axis="0 1 0" range="0 2.2"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.15" size="0.02" mass="0.2"/>
          <body name="{s}_ankle" pos="0 0 -0.15">
            <joint name="{s}_f1" axis="0 1 0" range="-1 1"/>
            <joint name="{s}_f2" axis="1 0 0" range="-0.6 0.6"/>
            <geom type="box" size="0.06 0.03 0.01" pos="0.02 0 -0.03" mass="0.1"/>
            <site name="{s}_tip" pos="0.08 0 -0.04"/>
          </body>
        </body>
      </body>"""


@pytest.fixture(scope="module")
def spiny(tmp_path_factory) -> Robot:
    root = tmp_path_factory.mktemp("spiny")
    xml = SPINE_MJCF.replace("ARMS", ARM.format(s="l", y=0.1) + ARM.format(s="r", y=-0.1))
    xml = xml.replace("LEGS", LEG.format(s="l", y=0.05) + LEG.format(s="r", y=-0.05))
    (root / "spiny.xml").write_text(xml)
    model = mujoco.MjModel.from_xml_string(xml)
    lines = ['name = "spiny"', 'mjcf = "spiny.xml"', ""]
    for j in range(model.njnt):
        lo, hi = model.jnt_range[j]
        lines += ["[[joints]]", f'name = "{model.joint(j).name}"', f"lower = {lo}", f"upper = {hi}",
                  "velocity = 5.0", "effort = 2.0", ""]
    lines += ["[stand]", "l_bend = -0.3", "r_bend = -0.3", "l_knee = 0.3", "r_knee = 0.3", "",
              "[feet]", 'left = "l_ankle"', 'right = "r_ankle"', "", "[mapping]",
              'torso = ["hip_centre", "collar"]', 'head = ["skull", "crown"]']
    for side, s in (("left", "l"), ("right", "r")):
        lines += [f'{side}_upper_arm = ["{s}_upper", "{s}_lower"]', f'{side}_forearm = ["{s}_lower", "{s}_palm"]',
                  f'{side}_thigh = ["{s}_thigh", "{s}_calf"]', f'{side}_shin = ["{s}_calf", "{s}_ankle"]',
                  f'{side}_foot = ["{s}_ankle", "{s}_tip"]']
    (root / "robot.toml").write_text("\n".join(lines) + "\n")
    return Robot.from_dir(root)


def smooth_random_angles(robot: Robot, frames: int, seed: int, margin: float = 0.15) -> np.ndarray:
    """A smooth joint trajectory (frames, J) inside the limits (``margin`` of each range away from them)."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    lo, hi = robot.lower + margin * span, robot.upper - margin * span
    keys = rng.uniform(lo, hi, size=(5, robot.dof))
    t = np.arange(frames) / 100.0
    return np.clip(CubicSpline(np.linspace(0, t[-1], 5), keys, axis=0)(t), lo, hi)


def jitter(angles: np.ndarray, speed: float = 0.02) -> int:
    """Fast reversals: frames where a joint moving faster than ``speed`` rad/frame turns back."""
    vel = np.diff(angles, axis=0)
    turns = np.diff(np.sign(vel), axis=0) != 0
    return int((turns & (np.abs(vel[1:]) > speed) & (np.abs(vel[:-1]) > speed)).sum())


def high_frequency(angles: np.ndarray) -> float:
    """Largest distance (rad) of a joint from its 5-frame moving average, away from the ends."""
    return float(np.abs(angles - uniform_filter1d(angles, 5, axis=0, mode="nearest"))[3:-3].max())


#: The solver alone: random poses roll the ankles and turn the head, which the feet-flat prior and
#: the pull of unseen joints towards the stand pose would (rightly) undo.
NO_SOLE_PRIOR = RetargetOptions(segment_weights={"left_sole": 0.0, "right_sole": 0.0}, unseen_posture=0.0)


def round_trip(robot: Robot, seed: int = 1, frames: int = 300):
    retargeter = Retargeter(robot, NO_SOLE_PRIOR)
    truth = smooth_random_angles(robot, frames, seed)
    human = human_from_robot(retargeter, truth)
    return retargeter, truth, human, retargeter.solve(human)


# --- kinematics ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nao", "op2"])
def test_batched_fk_matches_mujoco(name):
    robot = load_robot(name)
    points = sorted({p for pair in robot.config.mapping.values() for p in pair})
    kin = RobotKinematics(robot, points)
    angles = smooth_random_angles(robot, 3, seed=4, margin=0.0)
    fk, _, _ = kin.forward(angles)
    m = robot.mj_model
    for t in range(3):
        d = robot.data_at(angles[t], on_floor=False)
        rot, origin = d.xmat[1].reshape(3, 3), d.xpos[1]
        for i, p in enumerate(points):
            body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, p)
            world = d.xpos[body] if body >= 0 else d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, p)]
            np.testing.assert_allclose(rot.T @ (world - origin), fk[t, i], atol=1e-9)


# --- recovering known poses ------------------------------------------------------------------------
# Joints that a segment direction cannot see: the NAO head's yaw turns the head segment about itself.
UNOBSERVABLE = {"nao": {"HeadYaw"}, "op2": {"head_pan"}, "spiny": set()}


@pytest.mark.parametrize("name", ["nao", "op2", "spiny"])
def test_round_trip_recovers_known_angles(name, spiny):
    robot = spiny if name == "spiny" else load_robot(name)
    retargeter, truth, human, angles = round_trip(robot)
    errors = {e.segment: e for e in limb_errors(retargeter, human, angles)}
    assert set(errors) >= {"left_upper_arm", "right_forearm", "left_thigh", "right_shin", "left_foot"}
    for e in errors.values():
        assert e.mean_deg < 1.5, e
    cols = [j for j, n in enumerate(robot.joint_names) if n not in UNOBSERVABLE[name]]
    err = np.abs(angles - truth)[:, cols]
    assert err.mean() < 0.02
    assert np.percentile(err, 95) < 0.08
    if name == "nao":  # the coupled hip: RHipYawPitch follows LHipYawPitch, both legs still fit
        assert errors["right_thigh"].mean_deg < 1.0 and errors["left_thigh"].mean_deg < 1.0


def test_spine_robot_uses_a_heading_frame(spiny):
    retargeter = Retargeter(spiny)
    assert retargeter.torso_moves and "torso" in retargeter.segments
    spine = next(g for g in retargeter.groups if "torso" in g.segments)
    names = {spiny.joint_names[j] for j in spine.joints}
    assert {"twist", "bow"} <= names and {"l_a1", "nod"} <= names  # the arms and head ride on the spine


# --- real dances: limits, smoothness, first frame ---------------------------------------------------
@pytest.fixture(scope="module")
def r8_clip(shared) -> HumanMotion:
    path = shared / "reference" / "dance" / "tang2018" / "DANCE_R_8"
    if not path.is_dir():
        pytest.skip("shared DANCE_R_8 missing")
    full = load_tang(path)
    return HumanMotion(full.positions[3000:4500], full.start_s + 30.0, full.audio_path, full.source,
                       full.estimated, full.metadata)


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_real_dance_stays_within_limits_and_is_smooth(name, r8_clip):
    robot = load_robot(name)
    retargeter = Retargeter(robot)
    angles = retargeter.solve(r8_clip)
    assert angles.shape == (r8_clip.frames, robot.dof)
    assert np.all(angles >= robot.lower - 1e-12) and np.all(angles <= robot.upper + 1e-12)
    steps = np.abs(np.diff(angles, axis=0))
    assert steps.max() < 0.25  # rad per 10 ms frame: no jumps between solution branches
    assert jitter(angles) == 0
    assert high_frequency(angles) < 0.1  # (a fast switch between solution branches bends a curve, no more)
    errors = limb_errors(retargeter, r8_clip, angles)
    assert np.mean([e.free_mean_deg for e in errors if e.segment.endswith(("upper_arm", "thigh"))]) < 12.0


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_noisy_still_pose_does_not_jitter(name):
    """Mocap noise (5 mm per joint per frame) on a still pose must not shake the robot."""
    robot = load_robot(name)
    retargeter = Retargeter(robot, NO_SOLE_PRIOR)
    pose = smooth_random_angles(robot, 2, seed=7)[:1].repeat(200, axis=0)
    human = human_from_robot(retargeter, pose)
    noisy = HumanMotion(human.positions + np.random.default_rng(0).normal(0, 0.005, human.positions.shape))
    angles = retargeter.solve(noisy)
    # without the trajectory smoothing terms the same noise shows as jitter (the test can fail)
    raw = Retargeter(robot, replace(NO_SOLE_PRIOR, lambda_vel=0.0, lambda_acc=0.0)).solve(noisy)
    shake, raw_shake = high_frequency(angles), high_frequency(raw)
    assert shake < 0.006 and raw_shake > 20 * shake  # noise alone moves a segment ~1 deg = 0.017 rad
    assert jitter(raw, speed=0.002) > 10 and jitter(angles, speed=0.002) == 0
    seen = [j for j, n in enumerate(robot.joint_names) if n not in UNOBSERVABLE[name]]
    assert np.abs(angles - pose)[:, seen].mean() < 0.03


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_feet_stay_flat_and_unseen_joints_stay_home_on_a_real_dance(name, r8_clip):
    """The dancer's heel -> toe line leaves the foot's roll free: without the sole prior the solver
    rolls the ankles to mimic toe-out; with it the soles stay level and the ankles roll little."""
    robot = load_robot(name)
    retargeter = Retargeter(robot)
    assert {"left_sole", "right_sole"} <= set(retargeter.segments)
    angles = retargeter.solve(r8_clip)
    free = Retargeter(robot, NO_SOLE_PRIOR).solve(r8_clip)
    roll = [j for j, n in enumerate(robot.joint_names) if "ank" in n.lower() and "roll" in n.lower()]
    assert len(roll) == 2
    assert angles[:, roll].std(axis=0).max() < 0.2 < free[:, roll].std(axis=0).max()
    tilt = {e.segment: e.mean_deg for e in limb_errors(retargeter, r8_clip, angles)}
    assert tilt["left_sole"] < 8.0 and tilt["right_sole"] < 8.0  # deg between the sole normal and the vertical
    head = [j for j, n in enumerate(robot.joint_names) if n in UNOBSERVABLE[name]]
    assert np.abs(angles[:, head] - robot.stand_pose[head]).mean() < 0.3


def test_first_frame_starts_from_the_stand_pose(r8_clip):
    from choreo.retarget import RetargetOptions

    robot = load_robot("nao")
    angles = Retargeter(robot, RetargetOptions(blend_in_s=0.5)).solve(r8_clip)
    np.testing.assert_allclose(angles[0], np.clip(robot.stand_pose, robot.lower, robot.upper))
    assert np.abs(np.diff(angles[:60], axis=0)).max() < 0.1


# --- CLI --------------------------------------------------------------------------------------------
def tang_copy(shared: Path, tmp: Path, frames: int = 250, audio: bool = False) -> Path:
    src = shared / "reference" / "dance" / "tang2018" / "DANCE_C_2"
    if not src.is_dir():
        pytest.skip("shared DANCE_C_2 missing")
    data = json.loads((src / "skeletons.json").read_text())
    out = tmp / "DANCE_C_2_clip"
    out.mkdir(parents=True)
    (out / "skeletons.json").write_text(json.dumps(
        {"length": frames, "center": data["center"][:frames], "skeletons": data["skeletons"][:frames]}))
    (out / "config.json").write_text(json.dumps({"start_position": 25, "end_position": 25 + frames}))
    if audio:
        write_click_song(out / "audio.wav", seconds=frames / 25 + 3)
    return out


def write_click_song(path: Path, seconds: float, bpm: float = 120.0, sr: int = 16000) -> None:
    """A synthetic song: clicks on every beat over a quiet tone (made here; no shared audio is copied)."""
    t = np.arange(int(seconds * sr)) / sr
    y = 0.05 * np.sin(2 * np.pi * 220 * t)
    for beat in np.arange(0, seconds, 60.0 / bpm):
        i = int(beat * sr)
        y[i:i + 400] += 0.8 * np.exp(-np.arange(len(y[i:i + 400])) / 60.0)
    sf.write(path, y.astype(np.float32), sr)


@pytest.mark.slow
def test_cli_retarget_tang_folder(shared, tmp_path):
    folder = tang_copy(shared, tmp_path)
    out = tmp_path / "dance.npz"
    res = run_cli("retarget", str(folder), "--robot", "op2", "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    traj = Trajectory.load(out)
    assert traj.robot == "op2" and traj.frames == 4 * 249 + 1 == report["frames"]
    assert traj.metadata["start_s"] == pytest.approx(1.0) and traj.metadata["source"] == str(folder)
    np.testing.assert_allclose(np.diff(traj.times), 0.01)
    again = run_cli("retarget", str(folder), "--robot", "op2", "--out", str(out))
    assert again.returncode == 2 and "--force" in again.stderr


def test_cli_bad_inputs_exit_2(shared, tmp_path, capsys):
    """Bad motions end in one 'error:' line and exit code 2 (the CLI entry point, run in-process)."""
    from choreo.cli.main import main

    folder = tang_copy(shared, tmp_path / "nan", frames=20)
    data = json.loads((folder / "skeletons.json").read_text())
    data["skeletons"][3][4][0] = float("nan")
    (folder / "skeletons.json").write_text(json.dumps(data))
    shape = tang_copy(shared, tmp_path / "shape", frames=20)
    data = json.loads((shape / "skeletons.json").read_text())
    data["center"] = data["center"][:-2]
    (shape / "skeletons.json").write_text(json.dumps(data))
    from tests.test_human import write_bvh

    odd = write_bvh(tmp_path / "odd.bvh", {"LeftUpLeg": "Lthigh_j", "RightUpLeg": "Rthigh_j"})
    cases = {folder: "NaN", shape: "center", odd: "--joint-map", tmp_path / "nothing.bvh": "does not exist"}
    for dance, words in cases.items():
        code = main(["retarget", str(dance), "--robot", "nao", "--out", str(tmp_path / "o.npz")])
        err = capsys.readouterr().err
        assert code == 2, (dance, err)
        assert err.startswith("error: ") and words in err and err.count("\n") == 1
    assert not (tmp_path / "o.npz").exists()


# --- the training set -------------------------------------------------------------------------------
@pytest.mark.slow
def test_prepare_aligned_pairs_and_skips_bad_sequences(shared, tmp_path):
    from choreo.music.features import features_for_file

    data_dir = tmp_path / "dataset"
    good = tang_copy(shared, data_dir, frames=250, audio=True)
    broken = data_dir / "DANCE_X_9"
    broken.mkdir()
    (broken / "skeletons.json").write_text("{not json")
    (broken / "config.json").write_text("{}")
    out = tmp_path / "prepared"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = prepare(data_dir, "nao", out)
    assert [s["name"] for s in report.skipped] == ["DANCE_X_9"]
    assert any("DANCE_X_9" in str(w.message) for w in caught)
    assert is_prepared(out) and json.loads((out / "index.json").read_text())["robot"] == "nao"
    (sample,) = load_prepared(out)
    robot = load_robot("nao")
    assert sample.name == good.name and sample.joint_names == robot.joint_names
    assert sample.features.shape == (sample.frames, 18) and sample.angles.shape == (sample.frames, robot.dof)
    assert sample.frames == 4 * 249 + 1 and sample.start_s == pytest.approx(1.0)
    music = features_for_file(good / "audio.wav")
    np.testing.assert_array_equal(sample.features, music.values[100:100 + sample.frames])
    expected = Retargeter(robot).solve(load_tang(good))
    np.testing.assert_allclose(sample.angles, expected)
    # the CLI refuses to overwrite, then replaces with --force
    res = run_cli("prepare", str(good), "--robot", "nao", "--out", str(out))
    assert res.returncode == 2 and "--force" in res.stderr
    res = run_cli("prepare", str(good), "--robot", "nao", "--out", str(out), "--force", "--json")
    assert res.returncode == 0, res.stderr and len(json.loads(res.stdout)["samples"]) == 1
    shutil.rmtree(broken)
    with pytest.raises(ChoreoError):
        prepare(tmp_path / "empty_nothing", "nao", tmp_path / "p2")


# --- a robot without real joint limits (MuJoCo Menagerie's OP3: +-pi on every joint) -----------------
def test_joints_without_real_limits_keep_a_dancers_reach(nao):
    from choreo.retarget.retargeter import FULL_TURN_REACH, dance_limits

    np.testing.assert_array_equal(np.stack(dance_limits(nao)), np.stack([nao.lower, nao.upper]))  # real limits kept
    knee, shoulder = nao.joint_names.index("LKneePitch"), nao.joint_names.index("LShoulderPitch")
    wide = SimpleNamespace(lower=nao.lower.copy(), upper=nao.upper.copy(), stand_pose=nao.stand_pose,
                           joint_names=nao.joint_names, chains=nao.chains)  # what dance_limits reads
    wide.lower[[knee, shoulder]], wide.upper[[knee, shoulder]] = -np.pi, np.pi
    lower, upper = dance_limits(wide)
    stand = np.clip(nao.stand_pose, wide.lower, wide.upper)
    assert upper[knee] == pytest.approx(min(np.pi, stand[knee] + FULL_TURN_REACH["legs"]))
    assert lower[shoulder] == pytest.approx(max(-np.pi, stand[shoulder] - FULL_TURN_REACH["rest"]))
    others = np.setdiff1d(np.arange(nao.dof), [knee, shoulder])
    np.testing.assert_array_equal(lower[others], nao.lower[others])


def test_a_robot_without_joint_limits_dances_both_legs_the_same_way_up(shared, tmp_path, monkeypatch):
    from choreo.importer.build import import_robot
    from choreo.motion.simulation import hold_pose

    source = shared / "reference" / "robots" / "op3" / "mujoco_menagerie_robotis_op3" / "op3_loadable.xml"
    if not source.is_file():
        pytest.skip("shared OP3 missing")
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path))
    import_robot(source, name="op3", hold_pose=hold_pose)
    op3 = load_robot("op3")
    assert np.all(op3.upper - op3.lower >= 2 * np.pi - 1e-3)  # the description has no limits
    full = load_tang(shared / "reference" / "dance" / "tang2018" / "DANCE_C_4")
    clip = HumanMotion(full.positions[:2000], full.start_s, full.audio_path, full.source, full.estimated, full.metadata)
    angles = Retargeter(op3).solve(clip)
    legs = [op3.joint_names.index(n) for n in op3.joint_names if n[2:5] in ("hip", "kne", "ank")]
    off = np.abs(np.median(angles[:, legs], axis=0) - op3.stand_pose[legs])
    assert off.max() < 0.5, off.round(2)  # no leg dances turned over (the old solve: hip yaw -pi, ankles pi)
    shoulders = [op3.joint_names.index(n) for n in ("l_sho_pitch", "r_sho_pitch")]
    assert np.all(np.abs(np.median(angles[:, shoulders], axis=0) - op3.stand_pose[shoulders]) < 0.5)  # nor an arm
    errors = {e.segment: e.mean_deg for e in limb_errors(Retargeter(op3), clip, angles)}
    for part in ("thigh", "shin", "foot"):  # the two legs fit alike: neither is turned over
        assert errors[f"left_{part}"] < 1.5 * errors[f"right_{part}"] + 2.0, errors
