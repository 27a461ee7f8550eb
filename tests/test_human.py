"""The human skeleton and its loaders: Tang 2018 (shared sequences) and BVH (files made here)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from choreo.errors import MotionError
from choreo.human import JOINTS, HumanMotion, load_motion
from choreo.human.bvh import load_bvh
from choreo.human.skeleton import unit
from choreo.human.tang import TANG_FPS, load_tang, read_tang_raw


def tang_dir(shared: Path, name: str) -> Path:
    path = shared / "reference" / "dance" / "tang2018" / name
    if not path.is_dir():
        pytest.skip(f"{path} not in the shared data")
    return path


@pytest.fixture(scope="module")
def r8(shared) -> HumanMotion:
    return load_tang(tang_dir(shared, "DANCE_R_8"))


def small_tang(shared: Path, tmp_path: Path, frames: int = 300, name: str = "DANCE_C_2") -> tuple[Path, dict]:
    """A copy of the first ``frames`` frames of a shared sequence (no audio), and its JSON."""
    src = tang_dir(shared, name)
    data = json.loads((src / "skeletons.json").read_text())
    data = {"length": frames, "center": data["center"][:frames], "skeletons": data["skeletons"][:frames]}
    out = tmp_path / "DANCE_T_1"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"start_position": 50, "end_position": 50 + frames}))
    (out / "skeletons.json").write_text(json.dumps(data))
    return out, data


# --- Tang 2018 -----------------------------------------------------------------------------------
def test_tang_shape_rate_and_audio_alignment(shared, r8):
    folder = tang_dir(shared, "DANCE_R_8")
    raw, start, audio = read_tang_raw(folder)
    assert raw.shape == (2178, 23, 3) and start == 133
    # 25 -> 100 fps over the same time span: 4 (N - 1) + 1 frames
    assert r8.positions.shape == (4 * (2178 - 1) + 1, len(JOINTS), 3)
    assert r8.start_s == pytest.approx(133 / 25)
    assert r8.audio_path == folder / "audio.mp3"
    assert r8.duration_s == pytest.approx((2178 - 1) / TANG_FPS)
    # every 4th frame is an original sample: frame i at audio time start_s + i / 100
    assert r8.times[4] == pytest.approx(1 / TANG_FPS)


def test_tang_units_and_floor(r8):
    height = np.median(r8.joint("head")[:, 2] - r8.lowest_foot_z())
    assert 1.3 < height < 1.7  # metres, z up
    # the drifting floor (up to 23 cm in R_8) is removed: the lowest foot sits near z = 0
    assert abs(np.percentile(r8.lowest_foot_z(), 5)) < 0.02
    assert r8.metadata["repairs"]["floor_max_m"] - r8.metadata["repairs"]["floor_min_m"] > 0.1


def test_tang_frozen_frames_are_reinterpolated(shared, r8):
    raw, _, _ = read_tang_raw(tang_dir(shared, "DANCE_R_8"))
    assert r8.metadata["repairs"]["frozen_frames"] == 109  # SOURCES.md table
    assert [1390, 1441] in r8.metadata["repairs"]["frozen_runs"]
    # in the raw file 1389..1441 is one held pose; after loading the dancer moves through it
    assert np.all(raw[1390:1442] == raw[1389])
    span = r8.positions[4 * 1389:4 * 1442 + 1]
    steps = np.linalg.norm(np.diff(span, axis=0), axis=2).max(axis=1)
    assert np.all(steps > 1e-6)
    assert steps.max() < 0.05  # smooth: under 5 m/s for every joint


def test_tang_spikes_and_dropouts_repaired(shared, tmp_path):
    folder, data = small_tang(shared, tmp_path)
    clean = load_tang(folder)
    sk = data["skeletons"]
    sk[100][6] = [v + 60.0 for v in sk[100][6]]  # a 1 m spike on one hand point (cm)
    for t in range(200, 210):  # a dropout: 10 frames held at frame 199
        sk[t] = sk[199]
        data["center"][t] = data["center"][199]
    (folder / "skeletons.json").write_text(json.dumps(data))
    repaired = load_tang(folder)
    rep = repaired.metadata["repairs"]
    assert rep["spike_points"] >= 1 and rep["frozen_frames"] == 10
    # the spiky hand is back within a few cm of the clean recording
    hand = "left_wrist" if rep["side_a"] == "left" else "right_wrist"
    err = np.linalg.norm(repaired.joint(hand)[400] - clean.joint(hand)[400])
    assert err < 0.03
    assert np.linalg.norm(np.diff(repaired.positions[780:850], axis=0), axis=2).max() < 0.05


def test_tang_left_and_right_follow_the_body(r8, shared):
    """Sides: the left hip is left of the feet's heel->toe direction; knees and elbows bend forward."""
    assert r8.metadata["repairs"]["side_a"] == "right"  # right-handed reading (docs/retargeting.md)
    assert r8.metadata["repairs"]["side_a_evidence"] > 0.95
    fwd = unit(r8.joint("left_toe") - r8.joint("left_heel") + r8.joint("right_toe") - r8.joint("right_heel"))
    left = np.cross([0.0, 0.0, 1.0], fwd)
    assert np.mean(np.sum((r8.joint("left_hip") - r8.joint("right_hip")) * left, axis=1) > 0) > 0.95
    # independent check of "forward": a hanging upper arm's forearm points forward when bent
    d = r8.directions_in(r8.torso_frame())
    for side in ("left", "right"):
        ua, fa = d[f"{side}_upper_arm"], d[f"{side}_forearm"]
        bent_hanging = (ua[:, 2] < -0.8) & (np.sum(ua * fa, axis=1) < 0.8)
        assert bent_hanging.sum() > 500
        assert np.mean(fa[bent_hanging, 0] > 0) > 0.9
    # the start pose faces +x with the pelvis above the origin
    frame0 = r8.torso_frame()[0]
    assert frame0[0, 0] > 0.9 and np.allclose(r8.joint("pelvis")[0, :2], 0.0, atol=1e-9)


def test_tang_left_handed_reading_mirrors_the_dance(shared, tmp_path):
    folder, _ = small_tang(shared, tmp_path, frames=100)
    right, left = load_tang(folder), load_tang(folder, handedness="left")
    assert right.metadata["repairs"]["side_a"] == "right" and left.metadata["repairs"]["side_a"] == "left"
    # mirror images: the dancer's left in one reading is the right in the other, at the same heights
    swap = [JOINTS.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")) for n in JOINTS]
    np.testing.assert_allclose(right.positions[:, swap, 2], left.positions[..., 2], atol=1e-9)
    dr, dl = right.directions_in(right.torso_frame()), left.directions_in(left.torso_frame())
    np.testing.assert_allclose(dr["left_upper_arm"] * [1, -1, 1], dl["right_upper_arm"], atol=1e-9)


@pytest.mark.parametrize("breakage", ["missing", "nan", "shape", "config"])
def test_tang_bad_input_raises_motion_error(shared, tmp_path, breakage):
    folder, data = small_tang(shared, tmp_path, frames=20)
    if breakage == "missing":
        (folder / "skeletons.json").unlink()
    elif breakage == "nan":
        data["skeletons"][5][3][1] = float("nan")
        (folder / "skeletons.json").write_text(json.dumps(data))  # json writes NaN
    elif breakage == "shape":
        data["skeletons"] = [frame[:22] for frame in data["skeletons"]]
        (folder / "skeletons.json").write_text(json.dumps(data))
    else:
        (folder / "config.json").write_text("{}")
    with pytest.raises(MotionError):
        load_tang(folder)


def test_human_motion_validates_its_arrays():
    good = np.zeros((3, len(JOINTS), 3))
    with pytest.raises(MotionError):
        HumanMotion(good[:, :5])
    bad = good.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(MotionError):
        HumanMotion(bad)
    with pytest.raises(MotionError):
        load_motion(Path("/nonexistent/dance.bvh"))


# --- BVH -------------------------------------------------------------------------------------------
BIOVISION = ["Hips", "Spine", "Spine1", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
             "RightShoulder", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot",
             "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"]


def write_bvh(path: Path, names: dict[str, str] | None = None, frames: list[dict] | None = None,
              fps: float = 25.0, scale: float = 1.0) -> Path:
    """A T-posed biped (cm, y up, facing +z, +x = its left) with per-frame joint rotations in degrees.

    ``names`` renames the Biovision joints; ``frames`` holds {joint: (z, x, y) degrees}.
    """
    n = {k: k for k in BIOVISION} | (names or {})
    offsets = {
        "Spine": (0, 10, 0), "Spine1": (0, 15, 0), "Neck": (0, 25, 0), "Head": (0, 10, 0),
        "LeftShoulder": (5, 20, 0), "LeftArm": (12, 0, 0), "LeftForeArm": (28, 0, 0), "LeftHand": (25, 0, 0),
        "LeftUpLeg": (10, 0, 0), "LeftLeg": (0, -45, 0), "LeftFoot": (0, -42, 0), "LeftToeBase": (0, -6, 14),
    }
    for k, (x, y, z) in list(offsets.items()):
        if k.startswith("Left"):
            offsets["Right" + k[4:]] = (-x, y, z)
    children = {"Hips": ["Spine", "LeftUpLeg", "RightUpLeg"], "Spine": ["Spine1"],
                "Spine1": ["Neck", "LeftShoulder", "RightShoulder"], "Neck": ["Head"]}
    for s in ("Left", "Right"):
        children |= {f"{s}Shoulder": [f"{s}Arm"], f"{s}Arm": [f"{s}ForeArm"], f"{s}ForeArm": [f"{s}Hand"],
                     f"{s}UpLeg": [f"{s}Leg"], f"{s}Leg": [f"{s}Foot"], f"{s}Foot": [f"{s}ToeBase"]}
    ends = {"Head": (0, 15, 0), "LeftHand": (8, 0, 0), "RightHand": (-8, 0, 0), "LeftToeBase": (0, 0, 5),
            "RightToeBase": (0, 0, 5)}
    order: list[str] = []

    def block(joint: str, depth: int) -> str:
        order.append(joint)
        pad = "  " * depth
        ox, oy, oz = (scale * v for v in offsets.get(joint, (0, 0, 0)))
        head = f"{pad}ROOT {n[joint]}\n" if joint == "Hips" else f"{pad}JOINT {n[joint]}\n"
        chans = "6 Xposition Yposition Zposition" if joint == "Hips" else "3"
        text = head + f"{pad}{{\n{pad}  OFFSET {ox} {oy} {oz}\n{pad}  CHANNELS {chans} Zrotation Xrotation Yrotation\n"
        for c in children.get(joint, []):
            text += block(c, depth + 1)
        if joint in ends:
            ex, ey, ez = (scale * v for v in ends[joint])
            text += f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {ex} {ey} {ez}\n{pad}  }}\n"
        return text + f"{pad}}}\n"

    hierarchy = "HIERARCHY\n" + block("Hips", 0)
    rows = []
    for f in frames or [{}, {}]:
        row = [0.0, 95.0 * scale, 0.0]
        for j in order:
            row += list(f.get(j, (0.0, 0.0, 0.0)))
        rows.append(" ".join(f"{v:.6f}" for v in row))
    motion = f"MOTION\nFrames: {len(rows)}\nFrame Time: {1.0 / fps:.8f}\n" + "\n".join(rows) + "\n"
    path.write_text(hierarchy + motion)
    return path


BENT = [{}, {"LeftLeg": (0, 90, 0)}, {"LeftForeArm": (0, 0, -90)}]


@pytest.mark.parametrize("vendor", ["lafan", "mixamo"])
def test_bvh_forward_kinematics_to_human(tmp_path, vendor):
    names = {k: f"mixamorig:{k}" for k in BIOVISION} if vendor == "mixamo" else None
    motion = load_bvh(write_bvh(tmp_path / "d.bvh", names, BENT))
    assert motion.frames == 9  # 3 frames at 25 fps -> 0.08 s at 100 fps
    assert motion.metadata["units"] == "cm" and motion.metadata["profile"] == "biovision"
    assert motion.joint("head")[0, 2] == pytest.approx(1.53, abs=1e-6)  # 95 + 10 + 15 + 25 + 10 cm
    d = motion.directions_in(motion.torso_frame())
    np.testing.assert_allclose(d["left_upper_arm"][0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(d["right_upper_arm"][0], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(d["left_shin"][0], [0, 0, -1], atol=1e-6)
    assert d["left_foot"][0, 0] > 0.9  # toes forward
    # frame 1 (100 fps frame 4): knee bent 90 deg, the shin points backwards
    np.testing.assert_allclose(d["left_shin"][4], [-1, 0, 0], atol=1e-6)
    # frame 2 (frame 8): the elbow bent 90 deg forwards
    np.testing.assert_allclose(d["left_forearm"][8], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(d["right_forearm"][8], [0, -1, 0], atol=1e-6)


def test_bvh_xsens_names_and_metres(tmp_path):
    xsens = {"Spine1": "Chest2", "Spine": "Chest", "LeftShoulder": "LeftCollar", "RightShoulder": "RightCollar",
             "LeftArm": "LeftShoulder", "RightArm": "RightShoulder", "LeftForeArm": "LeftElbow",
             "RightForeArm": "RightElbow", "LeftHand": "LeftWrist", "RightHand": "RightWrist",
             "LeftUpLeg": "LeftHip", "RightUpLeg": "RightHip", "LeftLeg": "LeftKnee", "RightLeg": "RightKnee",
             "LeftFoot": "LeftAnkle", "RightFoot": "RightAnkle", "LeftToeBase": "LeftToe", "RightToeBase": "RightToe"}
    motion = load_bvh(write_bvh(tmp_path / "x.bvh", xsens, BENT, scale=0.01))
    assert motion.metadata["profile"] == "xsens" and motion.metadata["units"] == "m"
    assert motion.metadata["joint_map"]["left_shoulder"] == "LeftShoulder"
    d = motion.directions_in(motion.torso_frame())
    np.testing.assert_allclose(d["left_forearm"][8], [1, 0, 0], atol=1e-6)


def test_bvh_unknown_names_need_a_joint_map(tmp_path):
    odd = {"LeftForeArm": "L_Elbow_J", "RightForeArm": "R_Elbow_J"}
    path = write_bvh(tmp_path / "odd.bvh", odd, BENT)
    with pytest.raises(MotionError, match=r"left_elbow.*--joint-map"):
        load_bvh(path)
    joint_map = tmp_path / "map.toml"
    joint_map.write_text('[joints]\nleft_elbow = "L_Elbow_J"\nright_elbow = "R_Elbow_J"\n')
    motion = load_bvh(path, joint_map=joint_map)
    assert motion.metadata["profile"] == "custom"
    d = motion.directions_in(motion.torso_frame())
    np.testing.assert_allclose(d["left_forearm"][8], [1, 0, 0], atol=1e-6)
    joint_map.write_text('[joints]\nleft_elbow = "NoSuchJoint"\n')
    with pytest.raises(MotionError, match="NoSuchJoint"):
        load_bvh(path, joint_map=joint_map)
    joint_map.write_text('[joints]\nleft_elboww = "L_Elbow_J"\n')
    with pytest.raises(MotionError, match="not human joints"):
        load_bvh(path, joint_map=joint_map)


def test_bvh_garbage_is_a_motion_error(tmp_path):
    path = tmp_path / "broken.bvh"
    path.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    with pytest.raises(MotionError):
        load_bvh(path)
    shutil.copy(path, tmp_path / "broken.txt")
    with pytest.raises(MotionError, match="unknown motion format"):
        load_motion(tmp_path / "broken.txt")
