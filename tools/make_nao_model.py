"""Write ``robots/nao/nao.xml`` and ``robots/nao/robot.toml``, choreo's own NAO V6 model.

Developer tool, not part of the ``choreo`` package. Run from the repository root (needs ../shared)::

    python tools/make_nao_model.py

It reads the BSD-3-Clause ros-naoqi naoV50 URDF (shared/reference/robots/nao/.../nao_nomesh.derived.urdf)
for numbers only: link offsets, joint axes, masses, COMs, inertia tensors, URDF velocity and effort.
The XML structure, collision primitives, motor-derived joint figures, gains and comments are ours.
Every other figure is in the tables below with its source; robots/nao/README.md explains the choices.
Edit this script, not the generated files.
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET

import numpy as np

# ---------------------------------------------------------------------------------------------
# Bodies kept as MuJoCo bodies (URDF link names). Every other URDF link (wrist, hand, fingers,
# sensor frames) is rigidly merged into its nearest kept ancestor.
KEPT = [
    "torso", "Neck", "Head",
    "LShoulder", "LBicep", "LElbow", "LForeArm",
    "RShoulder", "RBicep", "RElbow", "RForeArm",
    "LPelvis", "LHip", "LThigh", "LTibia", "LAnklePitch", "l_ankle",
    "RPelvis", "RHip", "RThigh", "RTibia", "RAnklePitch", "r_ankle",
]

# URDF links whose name equals their joint's name get a distinct body name (Pinocchio frames are
# looked up by name, and a joint and a body of the same name are ambiguous there).
BODY_NAME = {"LAnklePitch": "LAnklePitch_link", "RAnklePitch": "RAnklePitch_link"}

DEG = math.pi / 180.0
# Official NAO V6 ranges in degrees (Aldebaran "NAO V6 joints" page; left leg and arms as in
# shared/docs/robot-formats.md 2.1, right knee/ankle as in the V6 page, also in the HULKs V6 MJCF).
RANGE_DEG = {
    "HeadYaw": (-119.5, 119.5), "HeadPitch": (-38.5, 29.5),
    "LShoulderPitch": (-119.5, 119.5), "LShoulderRoll": (-18.0, 76.0),
    "LElbowYaw": (-119.5, 119.5), "LElbowRoll": (-88.5, -2.0),
    "RShoulderPitch": (-119.5, 119.5), "RShoulderRoll": (-76.0, 18.0),
    "RElbowYaw": (-119.5, 119.5), "RElbowRoll": (2.0, 88.5),
    "LHipYawPitch": (-65.62, 42.44), "LHipRoll": (-21.74, 45.29), "LHipPitch": (-88.0, 27.73),
    "LKneePitch": (-5.29, 121.04), "LAnklePitch": (-68.15, 52.86), "LAnkleRoll": (-22.79, 44.06),
    "RHipYawPitch": (-65.62, 42.44), "RHipRoll": (-45.29, 21.74), "RHipPitch": (-88.0, 27.73),
    "RKneePitch": (-5.90, 121.47), "RAnklePitch": (-67.97, 53.40), "RAnkleRoll": (-44.06, 22.80),
}

# Motor per joint (NAO6 datasheet transcription, robot-formats.md 2.1): (type, gear ratio).
MOTOR = {
    "HeadYaw": (3, 150.27), "HeadPitch": (3, 173.22),
    "ShoulderPitch": (4, 150.27), "ShoulderRoll": (3, 173.22),
    "ElbowYaw": (3, 150.27), "ElbowRoll": (3, 173.22),
    "HipYawPitch": (1, 201.3), "HipRoll": (1, 201.3), "AnkleRoll": (1, 201.3),
    "HipPitch": (5, 130.85), "KneePitch": (5, 130.85), "AnklePitch": (5, 130.85),
}
# Motor figures: no-load rpm, stall torque (N m).
MOTOR_SPEC = {1: (8700, 0.065), 2: (8400, 0.0094), 3: (10700, 0.0143), 4: (11400, 0.0224), 5: (8700, 0.065)}
MECH_TIME_CONSTANT_S = 0.007  # coreless DC motors: ~5-10 ms (estimate, [U])
GEAR_EFFICIENCY = 0.7  # multi-stage spur gearbox (estimate, [U])

# Head of the V6 (new CPU board): mass and COM from the HULKs V6 MJCF figures.
HEAD_V6_MASS = 0.65973
HEAD_V6_COM = (0.00109, 0.00146, 0.05719)


def motor_of(joint: str) -> tuple[int, float]:
    key = joint if joint in MOTOR else joint[1:]
    return MOTOR[key]


def motor_figures(joint: str) -> dict[str, float]:
    """Reflected rotor inertia (kg m^2), back-EMF damping (N m s/rad), no-load speed (rad/s)."""
    mtype, ratio = motor_of(joint)
    rpm, stall = MOTOR_SPEC[mtype]
    omega0 = rpm * 2 * math.pi / 60
    rotor = MECH_TIME_CONSTANT_S * stall / omega0  # J = tau_m * k^2/R = tau_m * stall / omega0
    return {
        "armature": rotor * ratio**2,
        "backemf": GEAR_EFFICIENCY * stall * ratio / (omega0 / ratio),
        "noload": omega0 / ratio,
        "rotor": rotor,
    }


# ---------------------------------------------------------------------------------------------
def rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def vec(text: str | None, default=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.array(default, dtype=float)


def read_urdf(path: str):
    root = ET.parse(path).getroot()
    links = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            links[link.get("name")] = (0.0, np.zeros(3), np.zeros((3, 3)))
            continue
        m = float(inertial.find("mass").get("value"))
        o = inertial.find("origin")
        com = vec(o.get("xyz") if o is not None else None)
        rot = rpy_matrix(vec(o.get("rpy") if o is not None else None))
        i = inertial.find("inertia")
        g = {k: float(i.get(k)) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
        tensor = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                           [g["ixz"], g["iyz"], g["izz"]]])
        links[link.get("name")] = (m, com, rot @ tensor @ rot.T)
    joints = {}
    for j in root.findall("joint"):
        o = j.find("origin")
        lim = j.find("limit")
        mimic = j.find("mimic")
        joints[j.find("child").get("link")] = {
            "name": j.get("name"), "type": j.get("type"), "parent": j.find("parent").get("link"),
            "xyz": vec(o.get("xyz") if o is not None else None),
            "rot": rpy_matrix(vec(o.get("rpy") if o is not None else None)),
            "axis": vec(j.find("axis").get("xyz")) if j.find("axis") is not None else None,
            "limit": {k: float(v) for k, v in lim.attrib.items()} if lim is not None else {},
            "mimic": mimic.attrib if mimic is not None else None,
        }
    return links, joints


def composite(links, joints):
    """Per kept body: [(mass, com, inertia about com)] in the kept body's frame, merged links included."""
    parts = {b: [] for b in KEPT}
    merged = {b: [] for b in KEPT}
    for name, (m, com, tensor) in links.items():
        if name == "base_link":  # empty frame above the torso
            continue
        rot, pos, cur = np.eye(3), np.zeros(3), name
        while cur not in KEPT:
            j = joints[cur]
            # child frame -> parent frame
            pos = j["rot"] @ pos + j["xyz"]
            rot = j["rot"] @ rot
            cur = j["parent"]
        if m > 0:
            parts[cur].append((m, rot @ com + pos, rot @ tensor @ rot.T))
        if name != cur:
            merged[cur].append(name)
    out = {}
    for body, items in parts.items():
        mass = sum(m for m, _, _ in items)
        com = sum(m * c for m, c, _ in items) / mass
        tensor = np.zeros((3, 3))
        for m, c, t in items:
            d = c - com
            tensor += t + m * (d @ d * np.eye(3) - np.outer(d, d))
        out[body] = (mass, com, tensor)
    return out, merged


def fmt(values, digits=6) -> str:
    return " ".join(f"{v:.{digits}g}" if abs(v) > 1e-12 else "0" for v in values)


# ---------------------------------------------------------------------------------------------
# Collision geometry (our own primitives; the Aldebaran meshes are not redistributable).
# contype/conaffinity: every geom touches the floor (floor: contype 1, conaffinity 1);
# leg geoms (class "leg") also touch each other; arms, head and torso have no self-contacts.
GEOMS = {
    "torso": ['<geom name="torso_col" type="box" pos="-0.005 0 0.03" size="0.05 0.065 0.09"/>'],
    "Head": ['<geom name="head_col" type="sphere" pos="0 0 0.053" size="0.062"/>'],
    "LBicep": ['<geom name="l_upper_arm_col" type="capsule" fromto="0.015 0.004 0 0.09 0.013 0" size="0.025"/>'],
    "RBicep": ['<geom name="r_upper_arm_col" type="capsule" fromto="0.015 -0.004 0 0.09 -0.013 0" size="0.025"/>'],
    "LForeArm": ['<geom name="l_forearm_col" type="capsule" fromto="0.01 0 0 0.06 0 0" size="0.024"/>',
                 '<geom name="l_hand_col" type="capsule" fromto="0.07 0 -0.004 0.125 0 -0.012" size="0.02"/>'],
    "RForeArm": ['<geom name="r_forearm_col" type="capsule" fromto="0.01 0 0 0.06 0 0" size="0.024"/>',
                 '<geom name="r_hand_col" type="capsule" fromto="0.07 0 -0.004 0.125 0 -0.012" size="0.02"/>'],
    "LThigh": ['<geom name="l_thigh_col" class="leg" type="capsule" fromto="0 0 -0.015 0 0 -0.085" size="0.034"/>'],
    "RThigh": ['<geom name="r_thigh_col" class="leg" type="capsule" fromto="0 0 -0.015 0 0 -0.085" size="0.034"/>'],
    "LTibia": ['<geom name="l_shin_col" class="leg" type="capsule" fromto="0 0 -0.01 0 0 -0.075" size="0.03"/>'],
    "RTibia": ['<geom name="r_shin_col" class="leg" type="capsule" fromto="0 0 -0.01 0 0 -0.075" size="0.03"/>'],
    # sole: the URDF fallback foot box (0.16 x 0.06 x 0.015, 0.02 m forward of the ankle), bottom on the
    # sole frame (0.04511 below the ankle), centred sideways on the FSR rectangle (+-0.0034 outwards)
    "l_ankle": ['<geom name="l_sole_col" class="sole" type="box" pos="0.02 0.0034 -0.03761" size="0.08 0.03 0.0075"/>'],
    "r_ankle": ['<geom name="r_sole_col" class="sole" type="box" pos="0.02 -0.0034 -0.03761" size="0.08 0.03 0.0075"/>'],
}

SITES = {
    "torso": ['<site name="pelvis" pos="0 0 -0.085"/>', '<site name="neck" pos="0 0 0.1265"/>',
              '<site name="imu" pos="-0.008 0.00606 0.027"/>'],
    "Head": ['<site name="head_top" pos="0 0 0.1145"/>', '<site name="gaze" pos="0.05871 0 0.06364"/>'],
    "LForeArm": ['<site name="l_wrist" pos="0.05595 0 0"/>', '<site name="l_hand" pos="0.1137 0 -0.01231"/>'],
    "RForeArm": ['<site name="r_wrist" pos="0.05595 0 0"/>', '<site name="r_hand" pos="0.1137 0 -0.01231"/>'],
    "l_ankle": ['<site name="l_sole" pos="0 0 -0.04511"/>', '<site name="l_toe" pos="0.1 0 -0.04511"/>'],
    "r_ankle": ['<site name="r_sole" pos="0 0 -0.04511"/>', '<site name="r_toe" pos="0.1 0 -0.04511"/>'],
}

JOINT_CLASS = {  # joint -> default class (one per motor type and ratio)
    "HeadYaw": "m3_150", "ElbowYaw": "m3_150",
    "HeadPitch": "m3_173", "ShoulderRoll": "m3_173", "ElbowRoll": "m3_173",
    "ShoulderPitch": "m4_150",
    "HipYawPitch": "m1_201", "HipRoll": "m1_201", "AnkleRoll": "m1_201",
    "HipPitch": "m5_131", "KneePitch": "m5_131", "AnklePitch": "m5_131",
}
CLASS_JOINT = {"m3_150": "HeadYaw", "m3_173": "HeadPitch", "m4_150": "LShoulderPitch",
               "m1_201": "LHipRoll", "m5_131": "LKneePitch"}
# Passive joint terms (gearbox, not motor): viscous damping and Coulomb friction, estimates [U].
PASSIVE = {"m3_150": (0.02, 0.02), "m3_173": (0.02, 0.02), "m4_150": (0.02, 0.02),
           "m1_201": (0.05, 0.05), "m5_131": (0.05, 0.05)}


def joint_class(name: str) -> str:
    return JOINT_CLASS[name if name in JOINT_CLASS else name[1:]]


def write_mjcf(urdf: str, out: str) -> None:
    links, joints = read_urdf(urdf)
    bodies, merged = composite(links, joints)
    # V6 head: mass and COM of the V6 head, V5 inertia tensor scaled by the mass ratio
    m5, _, t5 = bodies["Head"]
    bodies["Head"] = (HEAD_V6_MASS, np.array(HEAD_V6_COM), t5 * HEAD_V6_MASS / m5)

    children = {b: [] for b in KEPT}
    for b in KEPT[1:]:
        children[joints[b]["parent"]].append(b)

    lines: list[str] = []
    w = lines.append
    w('<?xml version="1.0" encoding="utf-8"?>')
    w("<!-- choreo's own model of the SoftBank/Aldebaran NAO V6 (H25), 21 DOF (wrists and hands fixed).")
    w("     Written for choreo (Apache-2.0). Link offsets, joint axes, masses, COMs and inertias are figures")
    w("     read from the ros-naoqi naoV50 URDF (BSD-3-Clause); V6 head mass/COM, joint ranges and motor")
    w("     figures as listed in robots/nao/README.md. Collision geometry: our own primitives (no meshes).")
    w("     Units: m, kg, rad. No actuators, no floor: choreo adds both from robot.toml. -->")
    w('<mujoco model="nao_v6">')
    w('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    w("  <default>")
    w('    <default class="nao">  <!-- robot defaults only (the floor that choreo adds keeps its own) -->')
    w('      <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.85 0.85 0.87 1"/>')
    w('      <site size="0.005" rgba="1 0.3 0.2 1" group="4"/>')
    w('      <joint type="hinge" limited="true"/>')
    w('      <default class="leg">')
    w('        <geom contype="3" conaffinity="2"/>')
    w("      </default>")
    w('      <default class="sole">')
    w('        <geom contype="3" conaffinity="2" rgba="0.3 0.3 0.33 1"/>')
    w("      </default>")
    for cls, sample in CLASS_JOINT.items():
        fig = motor_figures(sample)
        damping, friction = PASSIVE[cls]
        mtype, ratio = motor_of(sample)
        w(f"      <!-- motor type {mtype}, gear ratio {ratio}: rotor ~{fig['rotor'] * 1e7:.1f} g cm^2 x ratio^2 -->")
        w(f'      <default class="{cls}">')
        w(f'        <joint armature="{fig["armature"]:.4f}" damping="{damping}" frictionloss="{friction}"/>')
        w("      </default>")
    w("    </default>")
    w("  </default>")
    w("")
    w("  <worldbody>")

    def emit(body: str, depth: int) -> None:
        pad = "  " * depth
        if body == "torso":
            w(f'{pad}<body name="torso" pos="0 0 0.335" childclass="nao">')
            w(f'{pad}  <freejoint name="root"/>')
        else:
            j = joints[body]
            assert np.allclose(j["rot"], np.eye(3)), body
            w(f'{pad}<body name="{BODY_NAME.get(body, body)}" pos="{fmt(j["xyz"])}">')
            name = j["name"]
            lo, hi = (v * DEG for v in RANGE_DEG[name])
            axis = j["axis"] / np.linalg.norm(j["axis"])
            w(f'{pad}  <joint name="{name}" class="{joint_class(name)}" axis="{fmt(axis)}" '
              f'range="{lo:.4f} {hi:.4f}"/>')
        mass, com, t = bodies[body]
        note = f"  <!-- + {', '.join(sorted(n for n in merged[body] if links[n][0] > 1e-5))} -->" if any(
            links[n][0] > 1e-5 for n in merged[body]) else ""
        w(f'{pad}  <inertial pos="{fmt(com)}" mass="{mass:.5f}" '
          f'fullinertia="{fmt([t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2]], 5)}"/>{note}')
        for g in GEOMS.get(body, []):
            w(f"{pad}  {g}")
        for s in SITES.get(body, []):
            w(f"{pad}  {s}")
        for c in children[body]:
            emit(c, depth + 1)
        w(f"{pad}</body>")

    emit("torso", 2)
    w("  </worldbody>")
    w("")
    w("  <!-- LHipYawPitch and RHipYawPitch share one motor: the two hinges turn together. -->")
    w("  <equality>")
    w('    <joint name="hip_yaw_pitch_coupling" joint1="RHipYawPitch" joint2="LHipYawPitch" polycoef="0 1 0 0 0"/>')
    w("  </equality>")
    w("</mujoco>")
    with open(out, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    total = sum(b[0] for b in bodies.values())
    print(f"wrote {out}: {len(KEPT)} bodies, total mass {total:.5f} kg")
    for name in sorted(MOTOR):
        f = motor_figures("L" + name if name not in ("HeadYaw", "HeadPitch") else name)
        print(f"{name:14s} armature {f['armature']:.4f}  backemf {f['backemf']:.3f}  noload {f['noload']:.2f}")



JOINTS = [
    "HeadYaw", "HeadPitch",
    "LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll",
    "RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll",
    "LHipYawPitch",
    "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll",
    "RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll",
]
PLAN_FRACTION = 0.5  # robot-formats.md 2.1 "velocity rule": plan at about 50 % of the joint's top speed
PROPORTIONAL_BAND_RAD = 0.04  # position error at which the servo reaches its torque limit

STAND = {  # StandInit-like: knees bent, torso upright (hip + knee + ankle pitch = 0), arms down and in
    "HeadPitch": 0.0,
    "LShoulderPitch": 1.40, "LShoulderRoll": 0.25, "LElbowYaw": -1.20, "LElbowRoll": -0.50,
    "RShoulderPitch": 1.40, "RShoulderRoll": -0.25, "RElbowYaw": 1.20, "RElbowRoll": 0.50,
    "LHipPitch": -0.35, "LKneePitch": 0.70, "LAnklePitch": -0.35,
    "RHipPitch": -0.35, "RKneePitch": 0.70, "RAnklePitch": -0.35,
}


HEAD = """\
# choreo robot description of the SoftBank/Aldebaran NAO V6 (H25), the paper's 21 DOF.
# Sources of every figure: README.md next to this file. Angles rad, speeds rad/s, torques N m.
name = "nao"
display_name = "SoftBank NAO V6"
mjcf = "nao.xml"
control_period_s = 0.02   # ALMotion command cycle, 20 ms (NAOqi Motion overview)
timestep_s = 0.005        # physics step: 4 sub-steps per control period

# lower/upper: official V6 ranges; velocity: the nominal (planning) limit, 50 % of the joint's top
# speed [velocity_max]; effort: URDF effort; kp: effort / 0.04 rad; kv: motor back-EMF damping.
"""

COUPLED = """\
# RHipYawPitch shares LHipYawPitch's motor (one motor, two hinges); nao.xml also ties them with
# a joint equality.
[[coupled]]
name = "RHipYawPitch"
source = "LHipYawPitch"
multiplier = 1.0
offset = 0.0

[actuation]  # defaults; every joint above sets its own kp and kv
kp = 75.6
kv = 0.855
"""

TAIL = """
[feet]
left = "l_ankle"
right = "r_ankle"

[fall]
min_height_ratio = 0.65  # torso origin below 65 % of its stand height (deepest squat on the feet: 74 %)
max_tilt_deg = 50.0      # torso z axis more than 50 deg from vertical
ignore_contact_bodies = []

[chains]
head = ["HeadYaw", "HeadPitch"]
left_arm = ["LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll"]
right_arm = ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll"]
left_leg = ["LHipYawPitch", "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll"]
right_leg = ["RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll"]

[mapping]  # human segment -> [from, to]: robot bodies (joint origins) or sites of nao.xml
torso = ["pelvis", "neck"]
head = ["Neck", "head_top"]
left_upper_arm = ["LBicep", "LElbow"]
left_forearm = ["LForeArm", "l_hand"]
right_upper_arm = ["RBicep", "RElbow"]
right_forearm = ["RForeArm", "r_hand"]
left_thigh = ["LThigh", "LTibia"]
left_shin = ["LTibia", "l_ankle"]
left_foot = ["l_ankle", "l_toe"]
right_thigh = ["RThigh", "RTibia"]
right_shin = ["RTibia", "r_ankle"]
right_foot = ["r_ankle", "r_toe"]

[sources]
model = "robots/nao/README.md: kinematics, masses, inertias from ros-naoqi/nao_robot naoV50 URDF (BSD-3-Clause); V6 head mass/COM and right-leg ranges as in the HULKs V6 MJCF; motor figures from the NAO6 datasheet transcription"
"""


def write_toml(urdf: str, out: str) -> None:
    _, joints = read_urdf(urdf)
    by_name = {j["name"]: j for j in joints.values()}
    lines = [HEAD]
    w = lines.append
    for name in JOINTS:
        lim = by_name[name]["limit"]
        fig = motor_figures(name)
        top = min(lim["velocity"], fig["noload"])
        lo, hi = (v * DEG for v in RANGE_DEG[name])
        effort = lim["effort"]
        w("[[joints]]")
        w(f'name = "{name}"')
        w(f"lower = {lo:.4f}")
        w(f"upper = {hi:.4f}")
        w(f"velocity = {PLAN_FRACTION * top:.2f}  # 50 % of min(URDF {lim['velocity']:.3f}, no-load {fig['noload']:.2f})")
        w(f"effort = {effort}")
        w(f"kp = {effort / PROPORTIONAL_BAND_RAD:.1f}")
        w(f"kv = {fig['backemf']:.3f}")
        w("")
    w("[velocity_max]  # rad/s, min(URDF velocity, datasheet no-load speed): the joint's top speed")
    for name in JOINTS:
        lim = by_name[name]["limit"]
        w(f"{name} = {min(lim['velocity'], motor_figures(name)['noload']):.2f}")
    w("")
    w(COUPLED)
    w("[stand]  # StandInit-like: knees bent, torso upright (hip + knee + ankle pitch = 0)")
    for k, v in STAND.items():
        w(f"{k} = {v}")
    w(TAIL)
    with open(out, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")



def main() -> None:
    from pathlib import Path

    from choreo.paths import shared_dir

    urdf = shared_dir() / "reference/robots/nao/ros-naoqi_nao_robot/urdf/naoV50_generated_urdf/nao_nomesh.derived.urdf"
    out = Path(__file__).resolve().parent.parent / "robots" / "nao"
    write_mjcf(str(urdf), str(out / "nao.xml"))
    write_toml(str(urdf), str(out / "robot.toml"))
    print(f"wrote {out / 'robot.toml'}")


if __name__ == "__main__":
    main()
