"""``choreo add-robot``: importing the third-party reference robots, and refusing bad input.

Each reference description is imported once per module (into a temporary ``$CHOREO_HOME``) and the
outcome checked: real files, real MuJoCo physics (the 10 s stand test), real Pinocchio kinematics.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreo.cli.main import main
from choreo.errors import RobotImportError
from choreo.importer.build import default_name, detect_format, import_robot
from choreo.importer.chains import side_hint
from choreo.importer.inertia import Inertial, box_inertia, combine, is_physical, is_plausible
from choreo.importer.meshes import PackageResolver, parse_package_dirs
from choreo.importer.primitives import fit_primitive
from choreo.importer.stand import stand_test, zero_pose
from choreo.motion.simulation import hold_pose
from choreo.paths import shared_dir
from choreo.robot import load_robot
from choreo.robot.geometry import geom_corners, polygon_centroid, polygon_margin

REF = shared_dir() / "reference" / "robots"
NAO_DIR = REF / "nao" / "ros-naoqi_nao_robot" / "urdf" / "naoV50_generated_urdf"
NAO_NOMESH = NAO_DIR / "nao_nomesh.derived.urdf"
NAO_MESHES = NAO_DIR / "nao.urdf"
OP2_BITBOTS = REF / "op2" / "bit-bots_darwin_description" / "urdf" / "robot.urdf"
OP2_HAKUTURU = REF / "op2" / "hakuturu583_robotis_op2_description" / "urdf" / "robotis_op2.generated.urdf"
OP3 = REF / "op3" / "mujoco_menagerie_robotis_op3" / "op3_loadable.xml"

pytestmark = pytest.mark.skipif(not REF.is_dir(), reason="shared reference robots not available")

SOURCES = {
    "nao_nomesh": NAO_NOMESH,
    "nao_meshes": NAO_MESHES,
    "op2_bitbots": OP2_BITBOTS,
    "op2_hakuturu": OP2_HAKUTURU,
    "op3": OP3,
}


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    """A private $CHOREO_HOME for the whole module."""
    path = tmp_path_factory.mktemp("choreo_home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CHOREO_HOME", str(path))
        mp.delenv("ROS_PACKAGE_PATH", raising=False)
        yield path


@pytest.fixture(scope="module")
def imported(home):
    """Every reference robot imported once: name -> ImportResult."""
    return {name: import_robot(path, name=name, hold_pose=hold_pose) for name, path in SOURCES.items()}


def _toml(home: Path, name: str) -> dict:
    return tomllib.loads((home / "robots" / name / "robot.toml").read_text())


# --- the reference robots ------------------------------------------------------------------------
EXPECTED_CHAINS = {
    "nao_nomesh": {
        "head": ["HeadYaw", "HeadPitch"],
        "left_arm": ["LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw"],
        "right_arm": ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw"],
        "left_leg": ["LHipYawPitch", "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll"],
        "right_leg": ["RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll"],
    },
    "op2_bitbots": {
        "head": ["HeadPan", "HeadTilt"],
        "left_arm": ["LShoulderPitch", "LShoulderRoll", "LElbow"],
        "right_arm": ["RShoulderPitch", "RShoulderRoll", "RElbow"],
        "left_leg": ["LHipYaw", "LHipRoll", "LHipPitch", "LKnee", "LAnklePitch", "LAnkleRoll"],
        "right_leg": ["RHipYaw", "RHipRoll", "RHipPitch", "RKnee", "RAnklePitch", "RAnkleRoll"],
    },
    "op2_hakuturu": {
        "head": ["head_pan", "head_tilt"],
        "left_arm": ["l_sho_pitch", "l_sho_roll", "l_el"],
        "right_arm": ["r_sho_pitch", "r_sho_roll", "r_el"],
        "left_leg": ["l_hip_yaw", "l_hip_roll", "l_hip_pitch", "l_knee", "l_ank_pitch", "l_ank_roll"],
        "right_leg": ["r_hip_yaw", "r_hip_roll", "r_hip_pitch", "r_knee", "r_ank_pitch", "r_ank_roll"],
    },
}
EXPECTED_CHAINS["nao_meshes"] = EXPECTED_CHAINS["nao_nomesh"]
EXPECTED_CHAINS["op3"] = EXPECTED_CHAINS["op2_hakuturu"]  # OP3 uses the ROBOTIS ROS names too


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SOURCES))
def test_reference_robot_imports_with_correct_chains_and_stands(imported, home, name):
    result = imported[name]
    assert result.chains == EXPECTED_CHAINS[name]
    assert result.stands, f"{name} fell: {result.fall_reason}"
    assert result.facing["turned"] is None  # these roots already face +x; found from the knees or the toes
    assert "knees" in result.facing["forward"] or "toes" in result.facing["forward"] or name == "op2_hakuturu"
    robot = load_robot(name)
    assert robot.dof == result.dof == len(result.joints)
    assert set(robot.joint_names) == set(result.joints)
    assert robot.chains == {k: tuple(v) for k, v in EXPECTED_CHAINS[name].items()}
    data = _toml(home, name)
    assert data["import"]["stands"] is True
    assert data["import"]["source"] == str(SOURCES[name].resolve())
    # the stand test result is reproducible from the installed folder
    assert not stand_test(robot, dict(zip(robot.joint_names, robot.stand_pose)), hold_pose, duration_s=3.0).fell


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SOURCES))
def test_robot_mjcf_is_robot_only_with_free_root(imported, home, name):
    folder = home / "robots" / name
    model = mujoco.MjModel.from_xml_path(str(folder / "robot.xml"))
    assert model.nu == 0 and model.neq == 0  # no actuators, mimic equalities removed
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert all(model.geom_bodyid[g] != 0 for g in range(model.ngeom))  # no floor
    assert model.nlight == 0
    # Pinocchio and MuJoCo agree on the mass
    robot = load_robot(name)
    import pinocchio as pin

    assert pin.computeTotalMass(robot.pin_model) == pytest.approx(model.body_mass.sum(), rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nao_nomesh", "op2_bitbots", "op3"])
def test_left_is_positive_y_and_feet_are_lowest(imported, name):
    robot = load_robot(name)
    d = robot.data_at(np.zeros(robot.dof))
    m = robot.mj_model
    root = 1
    for side, sign in (("left", 1), ("right", -1)):
        foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, getattr(robot.config, f"{side}_foot"))
        y = (d.xmat[root].reshape(3, 3).T @ (d.xpos[foot] - d.xpos[root]))[1]
        assert sign * y > 0.01
    allowed = {robot.config.left_foot, robot.config.right_foot, *robot.config.fall.ignore_contact_bodies}
    floor = robot.lowest_point(d)
    for g in range(m.ngeom):  # nothing but the feet reaches the floor in the zero pose
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        if m.geom_contype[g] and m.geom_bodyid[g] > 0 and body not in allowed:
            assert geom_corners(m, d, g)[:, 2].min() > floor + 0.005, body


def test_nao_mimic_becomes_coupled(imported, home):
    data = _toml(home, "nao_nomesh")
    coupled = {c["name"]: c for c in data["coupled"]}
    assert coupled["RHipYawPitch"] == {"name": "RHipYawPitch", "source": "LHipYawPitch", "multiplier": 1.0, "offset": 0.0}
    assert coupled["LFinger11"]["source"] == "LHand"
    assert "RHipYawPitch" not in imported["nao_nomesh"].joints
    robot = load_robot("nao_nomesh")
    m = robot.mj_model
    act = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "RHipYawPitch")
    assert act >= 0  # the scene drives the coupled joint with its own servo
    ctrl = robot.ctrl_from_angles(np.where(np.array(robot.joint_names) == "LHipYawPitch", -0.3, 0.0))
    assert ctrl[act] == pytest.approx(-0.3)


def test_nao_limits_come_from_the_urdf(imported, home):
    joints = {j["name"]: j for j in _toml(home, "nao_nomesh")["joints"]}
    assert joints["LKneePitch"]["lower"] == pytest.approx(-0.0923279)
    assert joints["LKneePitch"]["upper"] == pytest.approx(2.11255)
    assert joints["LKneePitch"]["velocity"] == pytest.approx(6.40239)
    assert joints["LKneePitch"]["effort"] == pytest.approx(3.023)


def test_nao_without_mesh_files_gets_primitives_and_warnings(imported, home):
    result = imported["nao_meshes"]
    assert any("nao_meshes" in w and "fitted primitive" in w for w in result.warnings)
    model = mujoco.MjModel.from_xml_path(str(home / "robots" / "nao_meshes" / "robot.xml"))
    assert model.nmesh == 0
    fitted = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
    assert "l_ankle_fitted_collision" in fitted and "torso_fitted_collision" in fitted


def test_bitbots_package_meshes_copied_and_missing_head_named(imported, home):
    result = imported["op2_bitbots"]
    assert any("head.STL" in w for w in result.warnings)
    folder = home / "robots" / "op2_bitbots"
    copied = {p.name.lower() for p in (folder / "meshes").iterdir()}
    assert {"body.stl", "tibia_l.stl", "ankle2_r.stl"} <= copied
    assert "head.stl" not in copied
    xml = (folder / "robot.xml").read_text()
    assert "package://" not in xml and str(REF) not in xml  # self-contained folder
    model = mujoco.MjModel.from_xml_path(str(folder / "robot.xml"))
    assert model.nmesh == 18  # the 19 visual meshes but head.STL
    # its inertias are in wrong units (0.12 kg m^2 on a 0.17 kg upper arm): replaced by plausible ones
    assert any("inertia" in w for w in result.warnings)
    arm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "MP_ARM_HIGH_L")
    assert model.body_inertia[arm].max() < 1e-3


def test_hakuturu_placeholder_inertias_replaced(imported, home):
    result = imported["op2_hakuturu"]
    assert any("inertia" in w for w in result.warnings)
    model = mujoco.MjModel.from_xml_path(str(home / "robots" / "op2_hakuturu" / "robot.xml"))
    for b in range(1, model.nbody):
        moments = model.body_inertia[b]
        assert moments.min() > 0 and moments.max() < 0.05
        assert np.sort(moments)[:2].sum() >= np.sort(moments)[2] * (1 - 1e-6)
    assert model.body_mass.sum() == pytest.approx(3.1069, abs=1e-3)  # masses untouched (hakuturu583 xacro)


def test_op3_mjcf_figures_kept(imported, home):
    data = _toml(home, "op3")
    assert data["actuation"]["kp"] == pytest.approx(21.1)  # menagerie's position servos
    knee = next(j for j in data["joints"] if j["name"] == "l_knee")
    assert knee["effort"] == pytest.approx(5.0)  # actuator forcerange
    assert knee["lower"] == pytest.approx(-3.141592)  # no joint range: actuator ctrlrange
    assert knee["velocity"] == pytest.approx(4.0)  # no velocity anywhere: the documented default
    full_turn = [w for w in imported["op3"].warnings if "full circle" in w]
    assert len(full_turn) == 1 and "14 more" in full_turn[0] and "robot.toml" in full_turn[0]  # all 20, and what to set
    assert not any("full circle" in w for w in imported["nao_nomesh"].warnings)  # real limits: no such warning
    model = mujoco.MjModel.from_xml_path(str(home / "robots" / "op3" / "robot.xml"))
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "l_knee")
    assert model.dof_damping[model.jnt_dofadr[j]] == pytest.approx(1.084)  # menagerie's joint dynamics kept


def test_mapping_names_real_bodies_and_sites(imported, home):
    for name in ("nao_nomesh", "op2_bitbots", "op3"):
        robot = load_robot(name)
        m = robot.mj_model
        mapping = robot.config.mapping
        assert {"torso", "head", "left_upper_arm", "left_forearm", "right_thigh", "right_shin", "right_foot"} <= set(mapping)
        for segment, ends in mapping.items():
            for end in ends:
                assert (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, end) >= 0
                        or mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, end) >= 0), (name, segment, end)
    d = load_robot("nao_nomesh").data_at()
    m = load_robot("nao_nomesh").mj_model
    toe = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "choreo_left_toe")]
    ankle = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "l_ankle")]
    assert toe[0] - ankle[0] > 0.05 and toe[2] < ankle[2]  # the toe is in front of and below the ankle
    assert load_robot("nao_nomesh").config.mapping["left_thigh"] == ("LThigh", "LTibia")


def _limb(name: str, y: float, kind: str) -> str:
    """One arm or leg of :func:`plain_humanoid` (composite bodies: 2-3 hinges in one body)."""
    if kind == "arm":
        return f"""
          <body name="{name}_shoulder" pos="0 {y} 0.2">
            <joint name="{name}_pitch" axis="0 1 0"/><joint name="{name}_roll" axis="1 0 0"/>
            <geom fromto="0 0 0 0 0 -0.22"/>
            <body name="{name}_elbow" pos="0 0 -0.25">
              <joint name="{name}_bend" axis="0 1 0"/><geom fromto="0 0 0 0 0 -0.22" size="0.025"/>
            </body>
          </body>"""
    return f"""
      <body name="{name}_hip" pos="0 {y} -0.06">
        <joint name="{name}_hip_yaw" axis="0 0 1"/><joint name="{name}_hip_roll" axis="1 0 0"/>
        <joint name="{name}_hip_pitch" axis="0 1 0"/>
        <geom fromto="0 0 0 0 0 -0.32" size="0.045"/>
        <body name="{name}_knee" pos="0 0 -0.35">
          <joint name="{name}_knee" axis="0 1 0" range="0 2.2"/><geom fromto="0 0 0 0 0 -0.3" size="0.04"/>
          <body name="{name}_foot" pos="0 0 -0.33">
            <joint name="{name}_ankle_pitch" axis="0 1 0"/><joint name="{name}_ankle_roll" axis="1 0 0"/>
            <geom type="box" size="0.11 0.05 0.02" pos="0.04 0 -0.03"/>
          </body>
        </body>
      </body>"""


def plain_humanoid(a_side: int) -> str:
    """A capsule humanoid of our own: pelvis root, a 3-joint spine, limbs named "a"/"b" (no left/right in
    any name); limb "a" is at y = +a_side."""
    return f"""<mujoco model="plain">
  <default><geom type="capsule" size="0.03" density="800"/><joint range="-1.5 1.5"/></default>
  <worldbody>
    <body name="pelvis" pos="0 0 0.8">
      <geom type="box" size="0.08 0.12 0.05"/>
      <body name="waist" pos="0 0 0.07">
        <joint name="waist_yaw" axis="0 0 1"/><joint name="waist_pitch" axis="0 1 0"/>
        <geom fromto="0 0 0 0 0 0.1"/>
        <body name="chest" pos="0 0 0.12">
          <joint name="chest_roll" axis="1 0 0" range="-0.3 0.3"/>
          <geom type="box" size="0.08 0.14 0.12" pos="0 0 0.12"/>
          <body name="neck" pos="0 0 0.26">
            <joint name="neck_yaw" axis="0 0 1"/><joint name="neck_pitch" axis="0 1 0"/>
            <geom type="sphere" size="0.09" pos="0 0 0.1"/>
          </body>{_limb("arm_a", 0.18 * a_side, "arm")}{_limb("arm_b", -0.18 * a_side, "arm")}
        </body>
      </body>{_limb("leg_a", 0.08 * a_side, "leg")}{_limb("leg_b", -0.08 * a_side, "leg")}
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.slow
@pytest.mark.parametrize("a_side", [1, -1])
def test_sides_from_geometry_spine_and_composite_joints(home, tmp_path, a_side):
    (tmp_path / "plain.xml").write_text(plain_humanoid(a_side))
    result = import_robot(tmp_path / "plain.xml", name=f"plain{a_side}", hold_pose=hold_pose)
    left, right = ("a", "b") if a_side > 0 else ("b", "a")
    leg = ["hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll"]
    assert result.chains == {
        "head": ["neck_yaw", "neck_pitch"],
        "spine": ["waist_yaw", "waist_pitch", "chest_roll"],
        "left_arm": [f"arm_{left}_pitch", f"arm_{left}_roll", f"arm_{left}_bend"],
        "right_arm": [f"arm_{right}_pitch", f"arm_{right}_roll", f"arm_{right}_bend"],
        "left_leg": [f"leg_{left}_{j}" for j in leg],
        "right_leg": [f"leg_{right}_{j}" for j in leg],
    }
    assert result.stands
    mapping = load_robot(f"plain{a_side}").config.mapping
    assert mapping["left_thigh"] == (f"leg_{left}_hip", f"leg_{left}_knee")
    assert mapping["right_upper_arm"] == (f"arm_{right}_shoulder", f"arm_{right}_elbow")
    assert mapping["head"] == ("neck", "choreo_head_top")


def test_robot_that_fails_the_stand_test_is_installed_with_stands_false(home, tmp_path, capsys):
    (tmp_path / "plain.xml").write_text(plain_humanoid(1))
    (tmp_path / "squat.toml").write_text("[stand]\nleg_a_knee = 2.0\nleg_b_knee = 2.0\n")  # sits down backwards
    rc = main(["add-robot", str(tmp_path / "plain.xml"), "--name", "squatter", "--mapping", str(tmp_path / "squat.toml"),
               "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["stands"] is False and out["fall_time_s"] < 10.0
    assert any("stand test" in w for w in out["warnings"])
    data = _toml(home, "squatter")
    assert data["import"]["stands"] is False and data["import"]["stand_test"]["fell"] is True
    assert data["stand"]["leg_a_knee"] == pytest.approx(2.0)
    assert load_robot("squatter").dof == 23


# --- the stand search and the stand test -----------------------------------------------------------
def test_stand_test_detects_a_fall(imported):
    robot = load_robot("nao_nomesh")
    pose = dict(zip(robot.joint_names, robot.stand_pose))
    for joint in ("LAnklePitch", "RAnklePitch"):
        pose[joint] += 0.5  # lean far forward
    result = stand_test(robot, pose, hold_pose)
    assert result.fell and result.fall_time_s < 5.0


@pytest.mark.slow
def test_front_heavy_robot_gets_a_balanced_stand_pose(home, tmp_path):
    """A NAO whose torso CoM is moved 9 cm forward falls in the zero pose; the importer balances it."""
    text = NAO_NOMESH.read_text()
    heavy = text.replace('<origin rpy="0 0 0" xyz="-0.00413 0 0.04342" />', '<origin rpy="0 0 0" xyz="0.09 0 0.04342" />')
    assert heavy != text
    (tmp_path / "front.urdf").write_text(heavy)
    result = import_robot(tmp_path / "front.urdf", name="nao_front", hold_pose=hold_pose)
    assert result.stands and result.stand_kind.startswith("balanced")
    robot = load_robot("nao_front")
    assert stand_test(robot, zero_pose(robot.config), hold_pose).fell
    stand = dict(zip(robot.joint_names, robot.stand_pose))
    assert stand["LHipPitch"] < -0.02 and stand["LAnklePitch"] > 0.02  # leaned back over the feet


@pytest.mark.slow
def test_mapping_file_overrides(home, tmp_path):
    mapping = tmp_path / "mine.toml"
    mapping.write_text(
        '[chains]\nhead = ["HeadYaw"]\n'
        '[mapping]\nhead = ["Neck", "Head"]\n'
        '[stand]\nLKneePitch = 0.3\nRKneePitch = 0.3\nLHipPitch = -0.15\nRHipPitch = -0.15\n'
        'LAnklePitch = -0.15\nRAnklePitch = -0.15\n'
    )
    result = import_robot(NAO_NOMESH, name="nao_mine", mapping_file=mapping, hold_pose=hold_pose)
    data = _toml(home, "nao_mine")
    assert data["chains"]["head"] == ["HeadYaw"]
    assert data["chains"]["left_leg"][0] == "LHipYawPitch"  # the rest is still detected
    assert data["mapping"]["head"] == ["Neck", "Head"]
    assert data["stand"]["LKneePitch"] == pytest.approx(0.3)
    assert result.stand_kind == "from the mapping file" and result.stands


# --- bad input -------------------------------------------------------------------------------------
ARM_URDF = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"><inertial><mass value="2"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <link name="upper"><inertial><origin xyz="0 0 0.15"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.03" length="0.3"/></geometry></collision></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="20" velocity="3"/></joint>
</robot>
"""


def _bad_inputs(tmp: Path) -> dict[str, list[str]]:
    (tmp / "arm.urdf").write_text(ARM_URDF)
    (tmp / "broken.urdf").write_text('<robot name="x"><link name="a"></robot')
    (tmp / "other.xml").write_text("<sdf version='1.6'><model/></sdf>")
    (tmp / "bad.toml").write_text("[chains\n")
    return {
        "missing file": [str(tmp / "nope.urdf")],
        "not urdf or mjcf": [str(tmp / "other.xml")],
        "broken xml": [str(tmp / "broken.urdf")],
        "no legs": [str(tmp / "arm.urdf"), "--name", "arm"],
        "existing name": [str(OP2_HAKUTURU), "--name", "op2_hakuturu"],
        "path in name": [str(OP2_HAKUTURU), "--name", "../escape"],
        "slash in name": [str(OP2_HAKUTURU), "--name", "a/b"],
        "bad package dir": [str(OP2_BITBOTS), "--name", "x1", "--package-dir", "darwin_description"],
        "bad mapping file": [str(OP2_HAKUTURU), "--name", "x2", "--mapping", str(tmp / "bad.toml")],
    }


@pytest.mark.parametrize("case", ["missing file", "not urdf or mjcf", "broken xml", "no legs", "existing name",
                                  "path in name", "slash in name", "bad package dir", "bad mapping file"])
def test_bad_input_is_one_error_line_exit_2(case, home, imported, tmp_path, capsys):
    args = _bad_inputs(tmp_path)[case]
    before = sorted(p.name for p in (home / "robots").iterdir())
    existing = (home / "robots" / "op2_hakuturu" / "robot.toml").read_text()
    rc = main(["add-robot", *args])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err
    assert sorted(p.name for p in (home / "robots").iterdir()) == before  # nothing new, no temp folder left
    assert (home / "robots" / "op2_hakuturu" / "robot.toml").read_text() == existing
    assert not (home.parent / "escape").exists()


@pytest.mark.slow
def test_cli_process_exit_code(home, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "choreo", "add-robot", str(tmp_path / "nope.urdf")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("error: ") and len(proc.stderr.strip().splitlines()) == 1


def test_force_replaces_an_existing_robot_and_json_summary(home, imported, capsys):
    folder = home / "robots" / "op2_hakuturu"
    old = tomllib.loads((folder / "robot.toml").read_text())
    (folder / "stale.txt").write_text("x")
    assert main(["add-robot", str(OP2_HAKUTURU), "--name", "op2_hakuturu", "--force", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert not (folder / "stale.txt").exists()
    assert tomllib.loads((folder / "robot.toml").read_text())["import"]["date"] >= old["import"]["date"]
    assert out["name"] == "op2_hakuturu" and out["dof"] == 20 and out["stands"] is True
    assert out["chains"] == EXPECTED_CHAINS["op2_hakuturu"] and out["joints"] == [j["name"] for j in old["joints"]]
    assert isinstance(out["warnings"], list) and all(isinstance(w, str) for w in out["warnings"])
    assert out["mass_kg"] == pytest.approx(3.1069, abs=1e-3) and 0.3 < out["height_m"] < 0.6
    assert Path(out["path"]) == folder


def test_summary_is_printed(home, imported, capsys):
    from rich.console import Console

    from choreo.cli.add_robot import print_summary

    console = Console(width=200, record=True)
    print_summary(imported["op2_bitbots"], console)
    text = console.export_text()
    assert "DOF 20" in text and "left_leg" in text and "LAnkleRoll" in text and "stood" in text
    assert "head.STL" in text


@pytest.mark.slow
def test_an_imported_robot_trains_and_evaluates(home, imported, tmp_path, capsys):
    """The OP3, imported from its MJCF, goes through ``prepare``, ``train`` and ``evaluate`` like a
    built-in robot: a checkpoint for it, Table II for its dance, and G's dance inside its limits."""
    from choreo.model.checkpoint import load_model
    from choreo.model.generate import generate
    from choreo.training.data import load_many

    sequence = shared_dir() / "reference" / "dance" / "tang2018" / "DANCE_C_2"
    prepared, ckpt = tmp_path / "prepared", tmp_path / "ckpt"
    assert main(["prepare", str(sequence), "--robot", "op3", "--out", str(prepared)]) == 0
    capsys.readouterr()
    assert main(["train", "--robot", "op3", "--data", str(prepared), "--out", str(ckpt), "--pretrain-epochs", "3",
                 "--epochs", "1", "--threads", "2", "--channels", "8", "--smooth-leg-targets", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["robot"] == "op3" and summary["pretrain_epochs"] == 3 and summary["adversarial_epochs"] == 1
    robot = load_robot("op3")
    model = load_model(ckpt, robot)
    assert model.robot == "op3" and model.joint_names == robot.joint_names
    assert model.generator_config["channels"] == 8 and summary["config"]["channels"] == 8
    assert summary["config"]["leg_target_smoothing"] is True
    dance = load_many([prepared], robot)[0]
    angles = generate(ckpt / "model.pt", dance.features)
    assert angles.shape == (dance.frames, robot.dof)
    assert np.all(angles >= robot.lower - 1e-6) and np.all(angles <= robot.upper + 1e-6)
    assert main(["evaluate", "--robot", "op3", str(prepared), "--checkpoint", str(ckpt), "--threads", "2",
                 "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert set(table["methods"]) == {"direct", "g_only", "dancehat"}
    assert table["methods"]["direct"]["mse"] == 0.0
    assert table["methods"]["direct"]["completion_ratio"] < 0.5  # the raw human dance topples the OP3 too
    for method in table["methods"].values():
        assert 0.0 <= method["completion_ratio"] <= 1.0 and method["mse"] >= 0.0
    assert [d["name"] for d in table["per_dance"]] == ["DANCE_C_2"]
    assert main(["evaluate", "--robot", "op3", str(prepared), "--checkpoint", str(ckpt), "--threads", "2",
                 "--robust", "2"]) == 0
    assert "robust" in capsys.readouterr().out  # the table's robustness columns
    assert main(["evaluate", "--robot", "op3", str(prepared), "--checkpoint", str(ckpt), "--threads", "2",
                 "--robust", "2", "--json"]) == 0
    robust = json.loads(capsys.readouterr().out)
    assert robust["robust"]["copies"] == 2 and robust["methods"]["direct"]["robust_complete"] == 0.0
    assert all(0.0 <= m["robust_completion"] <= 1.0 for m in robust["methods"].values())


# --- the pieces ------------------------------------------------------------------------------------
def test_detect_format_and_default_name(tmp_path):
    assert detect_format(OP3) == "mjcf" and detect_format(OP2_BITBOTS) == "urdf"
    assert default_name(OP2_HAKUTURU) == "robotis_op2"
    assert default_name(Path("my robot!.urdf")) == "my_robot"
    assert default_name(OP2_BITBOTS) == "darwin"  # robot.urdf: the URDF's <robot name>


def _package(root: Path, folder: str, name: str) -> Path:
    pkg = root / folder
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "package.xml").write_text(f"<package><name>{name}</name></package>")
    (pkg / "meshes" / "Part.STL").write_bytes(b"solid x\nendsolid x\n")
    return pkg


def test_package_resolution_order(tmp_path):
    urdf_pkg = _package(tmp_path / "ws" / "src", "my_description_repo", "my_description")
    (urdf_pkg / "urdf").mkdir()
    urdf = urdf_pkg / "urdf" / "robot.urdf"
    urdf.write_text("<robot name='r'/>")
    other = _package(tmp_path / "elsewhere", "copy", "my_description")
    env_pkg = _package(tmp_path / "ros", "my_description", "my_description")
    uri = "package://my_description/meshes/Part.STL"
    # 1. --package-dir wins
    found = PackageResolver(urdf, {"my_description": other}, environ={"ROS_PACKAGE_PATH": str(tmp_path / "ros")}).resolve(uri)
    assert found.path == (other / "meshes" / "Part.STL").resolve() and not found.note
    # 2. then ROS_PACKAGE_PATH
    found = PackageResolver(urdf, environ={"ROS_PACKAGE_PATH": str(tmp_path / "ros")}).resolve(uri)
    assert found.path == (env_pkg / "meshes" / "Part.STL").resolve()
    # 3. then a package.xml above the URDF (the folder is not named after the package)
    found = PackageResolver(urdf, environ={}).resolve(uri)
    assert found.path == (urdf_pkg / "meshes" / "Part.STL").resolve()
    # case-insensitive fallback, with a note
    found = PackageResolver(urdf, environ={}).resolve("package://my_description/meshes/part.stl")
    assert found.path == (urdf_pkg / "meshes" / "Part.STL").resolve() and "ignoring case" in found.note
    # relative to the URDF, and a package nobody has
    assert PackageResolver(urdf, environ={}).resolve("../meshes/Part.STL").path == (urdf_pkg / "meshes" / "Part.STL").resolve()
    missing = PackageResolver(urdf, environ={}).resolve("package://nobody/meshes/x.stl")
    assert missing.path is None and "--package-dir nobody=" in missing.note


def test_package_found_by_folder_name(tmp_path):
    pkg = tmp_path / "plain_pkg"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes").mkdir()
    (pkg / "meshes" / "a.obj").write_text("v 0 0 0\n")
    urdf = pkg / "urdf" / "r.urdf"
    urdf.write_text("<robot name='r'/>")
    assert PackageResolver(urdf, environ={}).resolve("package://plain_pkg/meshes/a.obj").path == (pkg / "meshes" / "a.obj").resolve()


def test_collada_mesh_converted_to_obj(tmp_path):
    import trimesh

    from choreo.importer.meshes import MeshStore, mesh_bounds

    trimesh.creation.box(extents=[0.1, 0.2, 0.3]).export(str(tmp_path / "part.dae"))
    store = MeshStore(tmp_path / "out")
    name = store.add(tmp_path / "part.dae")
    assert name == "part.obj" and store.add(tmp_path / "part.dae") == name  # converted once
    assert mesh_bounds(tmp_path / "out" / name) == pytest.approx(np.array([[-0.05, -0.1, -0.15], [0.05, 0.1, 0.15]]))


def test_xacro_refused(tmp_path):
    xacro = tmp_path / "robot.urdf.xacro"
    xacro.write_text('<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="r"><xacro:property name="a" value="1"/></robot>')
    with pytest.raises(RobotImportError, match="xacro"):
        detect_format(xacro)


def test_parse_package_dirs():
    assert parse_package_dirs(["a=/x", "b = /y"]) == {"a": Path("/x"), "b": Path("/y")}
    with pytest.raises(ValueError):
        parse_package_dirs(["nope"])


def test_side_hints():
    assert side_hint("l_hip_yaw") == 1 and side_hint("LShoulderPitch") == 1 and side_hint("left_arm") == 1
    assert side_hint("r_el") == -1 and side_hint("RKnee") == -1 and side_hint("MP_ANKLE2_R") == -1
    assert side_hint("head_pan") == 0 and side_hint("HeadYaw") == 0 and side_hint("torso") == 0


def test_implausible_inertia_rejected():
    arm = Inertial(0.168, np.zeros(3), np.diag([0.122, 0.038, 0.113]))  # bit-bots upper arm (wrong units)
    assert is_physical(arm.inertia) and not is_plausible(arm, extent_m=0.06)
    placeholder = np.diag([1.0, 1.0, 0.0])  # hakuturu583
    assert not is_physical(placeholder)
    good = Inertial(0.39, np.zeros(3), np.diag([1.6e-3, 1.6e-3, 2.8e-4]))  # NAO thigh
    assert is_plausible(good, extent_m=0.1)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 5.0), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2),
                          st.floats(0.01, 0.2), st.floats(0.01, 0.2), st.floats(0.01, 0.2)), min_size=1, max_size=5))
def test_combined_boxes_stay_physical(parts):
    inertials = [Inertial(m, np.array([x, y, z]), box_inertia(m, np.array([a, b, c]))) for m, x, y, z, a, b, c in parts]
    total = combine(inertials)
    assert total.mass == pytest.approx(sum(p[0] for p in parts))
    assert is_physical(total.inertia)


def test_fitted_primitives():
    thigh = fit_primitive(np.array([[0, 0, 0], [0, 0, -0.1]]), Inertial(0.39, np.array([0, 0, -0.05]), np.eye(3) * 1e-3))
    assert thigh.kind == "capsule" and thigh.size[1] == pytest.approx(0.05)
    foot_points = np.array([[0, 0, 0], [0.07, 0.03, -0.045], [0.07, -0.02, -0.045], [-0.03, 0.03, -0.045], [-0.03, -0.02, -0.045]])
    foot = fit_primitive(foot_points, Inertial(0.17, np.array([0.025, 0.0, -0.03]), np.eye(3) * 1e-4))
    assert foot.kind == "box"
    assert foot.pos[2] - foot.size[2] == pytest.approx(-0.045)  # the sole stays where the sole frames are
    hand = fit_primitive(np.zeros((1, 3)), Inertial(0.1, np.zeros(3), np.eye(3) * 1e-5))
    assert hand.kind == "sphere"


def test_polygon_margin_and_centroid():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert polygon_margin(np.array([0.5, 0.5]), square) == pytest.approx(0.5)
    assert polygon_margin(np.array([1.5, 0.5]), square) == pytest.approx(-0.5)
    assert polygon_centroid(square) == pytest.approx([0.5, 0.5])
