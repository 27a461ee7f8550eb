"""Write ``robots/op2/op2.xml``, choreo's own MJCF of the ROBOTIS OP2, from the figures below.

Developer tool, not part of the ``choreo`` package. Run from the repository root::

    python tools/make_op2_mjcf.py            # writes robots/op2/op2.xml
    python tools/make_op2_mjcf.py --measure  # prints the mesh-derived figures again (needs ../shared)

Every figure names its source; robots/op2/README.md explains the choices. Lengths in m, masses in kg,
inertias in kg*m^2, all positions given in the *world frame of the zero pose* (every servo at value
2048, the pose of the ROBOTIS-OP2-Common URDF at q = 0) unless a comment says otherwise; the script
moves them into each body's frame.

Sources (under /work/shared/reference/robots/op2/):
- KIN: hakuturu583_robotis_op2_description/urdf/robotis_op2.structure.{head,arm,leg}.xacro, a copy of
  ROBOTIS-OP2-Common: joint origins, rpy and signed axes.
- MASS: hakuturu583_robotis_op2_description/urdf/robotis_op2.inertia.xacro (<mass value>); its
  inertia tensors are placeholders (ixx=iyy=1, izz=0) and are not used.
- ROP: ROBOTIS-OP_robotis_op_description/robots/robotis_op.urdf, <inertial> <origin> and <inertia>
  (cuboid tensors in its own link frames), turned into the world frame of the zero pose with that
  URDF's own kinematics (its joint centres coincide with KIN's at q = 0). Left/right averaged.
- MESH: bounding boxes and centroids of the OP2-Common visual meshes (hakuturu583 .../meshes/geo_op_*.stl,
  placed as in robotis_op2.visuals.xacro), measured by ``--measure``.
- BOX: collision <box>/<sphere> sizes of robotis_op.urdf (MP_BODY box 0.102 x 0.109 x 0.106,
  MP_ANKLE2 sole box 0.008 x 0.066 x 0.104, MP_HEAD sphere r 0.044).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "robots" / "op2" / "op2.xml"
DEG = math.pi / 180.0

# --- joint dynamics (see robots/op2/README.md, "Actuation") -------------------------------------
# MX-28: no identified values are published; these are scaled from Rhoban/bam params/mx64/m1.json
# (MX-64, 200:1: armature 0.01195 kg m^2, friction_base 0.0904 N m) by the stall-torque ratio 2.5/6.0.
ARMATURE = 0.004  # kg m^2: 0.01195 * (2.5/6.0) * (193/200)^2 = 0.0046; rotor estimate 0.8e-7 * 193^2 = 0.003
FRICTIONLOSS = 0.04  # N m: 0.0904 * 2.5/6.0 = 0.038, gear-train Coulomb friction
DAMPING = 0.43  # N m s/rad: (2.3 - 0.04) N m / 5.24 rad/s: the 11.1 V datasheet torque-speed line (back EMF)
URDF_RANGE = 2.6179939  # rad: every joint's <limit> in KIN; the tighter servo limits live in robot.toml


@dataclass(frozen=True)
class Geom:
    """A primitive geom. ``box``/``sphere``: ``centre`` in the zero-pose world, box axes world-aligned
    in the zero pose, ``size`` = half lengths (box) or radius (sphere). ``capsule``: ``ends`` (6,) in the
    body frame, ``size`` = radius. ``cls``: collision, sole (collision, feet) or visual (no contacts)."""

    kind: str
    name: str
    size: tuple[float, ...]
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ends: tuple[float, ...] = ()
    cls: str = "collision"


@dataclass(frozen=True)
class Site:
    """A site at ``pos``: zero-pose world coordinates, or body-frame ones when ``local``."""

    name: str
    pos: tuple[float, float, float]
    local: bool = False


@dataclass
class Body:
    """One link: its joint (KIN), mass (MASS), centre of mass and inertia (world, zero pose)."""

    name: str
    parent: str
    joint: str | None
    pos: tuple[float, float, float]  # joint origin in the parent frame (KIN)
    rpy: tuple[float, float, float]  # KIN origin rpy
    axis: tuple[float, float, float]  # KIN axis, in the body frame
    mass: float
    com: tuple[float, float, float]  # world, zero pose
    inertia: tuple[float, ...]  # about the COM, world axes: (xx, yy, zz[, xy, xz, yz])
    geoms: list[Geom] = field(default_factory=list)
    sites: list[Site] = field(default_factory=list)


def _same(v: tuple[float, ...]) -> tuple[float, ...]:
    return v


def _mirror(v: tuple[float, ...]) -> tuple[float, ...]:
    """Mirror a point (x, y, z) or an inertia (xx, yy, zz, xy, xz, yz) through the sagittal plane."""
    if len(v) == 6:
        return (v[0], v[1], v[2], -v[3], v[4], -v[5])
    return (v[0], -v[1], v[2])


def op2_bodies() -> list[Body]:
    """The 21 links of the OP2 in tree order (parents first)."""
    bodies = [
        # Torso. MASS body_link 0.975. COM: MESH centroid of geo_op_body.stl; ROP's MP_BODY COM
        # (-0.0031, -0.0387, -0.0193) is 39 mm off the symmetry plane, evidently not in this frame.
        # Inertia: ROP MP_BODY (cuboid of the BOX 0.102 x 0.109 x 0.106), scaled to the mass.
        Body("body_link", "world", None, (0, 0, 0), (0, 0, 0), (0, 0, 0),
             0.975, (-0.0206, 0.0, -0.0336), (1.878e-3, 1.758e-3, 1.811e-3),
             geoms=[Geom("box", "torso", (0.051, 0.0545, 0.053), centre=(-0.0235, 0, -0.03525))],
             sites=[Site("pelvis", (-0.005, 0.0, -0.1222)), Site("neck", (0.0, 0.0, 0.0205)),
                    Site("imu", (-0.0235, 0.0, -0.03525))]),
        # Head. MASS head_pan_link 0.0243, head_tilt_link 0.158. COM: MESH centroids (ROP's are
        # 8-22 mm off the symmetry plane). Inertia: ROP MP_NECK, MP_HEAD (sphere r 0.044).
        Body("head_pan_link", "body_link", "head_pan", (0, 0, 0.0205), (0, 0, 0), (0, 0, 1),
             0.0243, (0.0, 0.0, 0.0302), (6.24e-6, 3.119e-6, 5.081e-6),
             geoms=[Geom("box", "neck", (0.011, 0.0225, 0.01625), centre=(0, 0, 0.03675), cls="visual")]),
        Body("head_tilt_link", "head_pan_link", "head_tilt", (0, 0, 0.03), (0, 33 * DEG, 0), (0, -1, 0),
             0.158, (0.0014, 0.0, 0.0742), (1.224e-4, 1.224e-4, 1.224e-4),
             geoms=[Geom("sphere", "head", (0.044,), centre=(0.003, 0, 0.081))],
             sites=[Site("head_top", (0.003, 0.0, 0.1327)), Site("camera", (0.0466, 0.0, 0.0613))]),
    ]
    for side in ("l", "r"):
        m = _same if side == "l" else _mirror
        sign = 1.0 if side == "l" else -1.0
        bodies += [
            # Arm. MASS sho_pitch 0.0259, sho_roll 0.168, el 0.0592. COM/inertia: ROP MP_SHOULDER,
            # MP_ARM_HIGH (left/right mean); the elbow: MESH (ROP's MP_ARM_LOW is the gripper
            # variant, with its COM at the joint), inertia of a 0.0592 kg uniform-density forearm MESH.
            # Capsules and the hand site are in the (rotated) body frames, inside the MESH bboxes there.
            Body(f"{side}_sho_pitch_link", "body_link", f"{side}_sho_pitch", m((0, 0.0575, 0)), (0, 0, 0),
                 (0, sign, 0), 0.0259, m((-0.0103, 0.0617, -0.0135)), (1.564e-6, 2.903e-6, 3.362e-6),
                 geoms=[Geom("box", f"{side}_shoulder", (0.0225, 0.01775, 0.02), centre=m((0.0, 0.07525, -0.007)))]),
            Body(f"{side}_sho_roll_link", f"{side}_sho_pitch_link", f"{side}_sho_roll", m((0, 0.0245, -0.016)),
                 (sign * 45 * DEG, 0, 0), (-1, 0, 0), 0.168, m((0.0, 0.1076, -0.0416)),
                 m((6.474e-5, 4.952e-5, 4.952e-5, 0.0, 0.0, 1.803e-5)),
                 geoms=[Geom("capsule", f"{side}_upper_arm", (0.021,), ends=(0.003, 0, -0.008, 0.008, 0, -0.058))]),
            Body(f"{side}_el_link", f"{side}_sho_roll_link", f"{side}_el", (0.016, 0, -0.06), (0, -90 * DEG, 0),
                 (0, sign, 0), 0.0592, m((0.0794, 0.1422, -0.063)),
                 m((1.411e-5, 5.635e-5, 5.684e-5, -1.036e-6, 1.32e-7, 2.647e-6)),
                 geoms=[Geom("capsule", f"{side}_forearm", (0.02,), ends=(-0.015, 0, -0.012, -0.015, 0, -0.108))],
                 sites=[Site(f"{side}_hand", (-0.015, 0.0, -0.127), local=True)]),
            # Leg. MASS hip_yaw 0.167, hip_roll 0.119, hip_pitch 0.119, knee 0.0703, ank_pitch 0.167,
            # ank_roll 0.0794. COM: ROP (left/right mean; MP_ANKLE1's two sides disagree by 28 mm in y,
            # their mean sits on the ankle axis). Inertia: ROP (right side where the left has the
            # 0.007 kg mass typo), scaled to MASS. Boxes: MESH bboxes (thigh and shin trimmed at the horns).
            Body(f"{side}_hip_yaw_link", "body_link", f"{side}_hip_yaw", m((-0.005, 0.037, -0.0907)), (0, 0, 0),
                 (0, 0, -1), 0.167, m((-0.005, 0.037, -0.1120)), (2.295e-5, 4.243e-5, 3.688e-5),
                 geoms=[Geom("box", f"{side}_hip_bracket", (0.02525, 0.013, 0.02125),
                             centre=m((-0.0023, 0.037, -0.1120)), cls="visual")]),
            Body(f"{side}_hip_roll_link", f"{side}_hip_yaw_link", f"{side}_hip_roll", (0, 0, -0.0315), (0, 0, 0),
                 (-1, 0, 0), 0.119, m((-0.0189, 0.0371, -0.1404)), (2.822e-5, 8.635e-5, 7.441e-5),
                 geoms=[Geom("box", f"{side}_hip_servos", (0.0433, 0.0231, 0.0253),
                             centre=m((-0.02245, 0.03425, -0.1357)))]),
            Body(f"{side}_hip_pitch_link", f"{side}_hip_roll_link", f"{side}_hip_pitch", (0, 0, 0), (0, 0, 0),
                 (0, -sign, 0), 0.119, m((-0.0047, 0.0363, -0.1852)), (1.059e-4, 9.792e-5, 3.223e-5),
                 geoms=[Geom("box", f"{side}_thigh", (0.0225, 0.0265, 0.0405), centre=m((-0.0005, 0.037, -0.1775)))]),
            Body(f"{side}_knee_link", f"{side}_hip_pitch_link", f"{side}_knee", (0, 0, -0.093), (0, 0, 0),
                 (0, -sign, 0), 0.0703, m((-0.0115, 0.0376, -0.2692)), (6.253e-5, 5.785e-5, 1.904e-5),
                 geoms=[Geom("box", f"{side}_shin", (0.0335, 0.028, 0.0355), centre=m((-0.0065, 0.037, -0.2617)))]),
            Body(f"{side}_ank_pitch_link", f"{side}_knee_link", f"{side}_ank_pitch", (0, 0, -0.093), (0, 0, 0),
                 (0, sign, 0), 0.167, m((-0.0235, 0.037, -0.3082)), (3.784e-5, 9.244e-5, 8.869e-5),
                 geoms=[Geom("box", f"{side}_ankle_servos", (0.0433, 0.0231, 0.0253),
                             centre=m((-0.02245, 0.03425, -0.2949)))]),
            # Foot: the sole is BOX MP_ANKLE2 (0.104 long, 0.066 wide, 0.008 thick); its place is MESH
            # geo_op_*_foot.stl (x -0.0571..0.0476, y 0.0145..0.0805, bottom 0.0335 below the ankle axis:
            # Kinematics.cpp ankle length 33.5 mm).
            Body(f"{side}_ank_roll_link", f"{side}_ank_pitch_link", f"{side}_ank_roll", (0, 0, 0), (0, 0, 0),
                 (1, 0, 0), 0.0794, m((-0.0055, 0.0465, -0.3342)), (2.925e-5, 7.199e-5, 1.004e-4),
                 geoms=[Geom("box", f"{side}_sole", (0.052, 0.033, 0.004), centre=m((-0.00475, 0.0475, -0.3377)),
                             cls="sole"),
                        Geom("box", f"{side}_ankle_bracket", (0.012, 0.033, 0.015), centre=m((-0.005, 0.0475, -0.3225)),
                             cls="visual")],
                 sites=[Site(f"{side}_toe", m((0.0476, 0.0475, -0.3417))),
                        Site(f"{side}_heel", m((-0.0571, 0.0475, -0.3417))),
                        Site(f"{side}_sole", m((-0.00475, 0.0475, -0.3417)))]),
        ]
    return bodies


# ------------------------------------------------------------------------------------------------
def _num(x: float) -> str:
    out = f"{x:.6g}"
    return "0" if out in ("-0", "0") else out


def _vec(v) -> str:
    return " ".join(_num(float(x)) for x in v)


class Tree:
    """World poses of every body frame in the zero pose."""

    def __init__(self, bodies: list[Body]) -> None:
        self.rot: dict[str, np.ndarray] = {"world": np.eye(3)}
        self.pos: dict[str, np.ndarray] = {"world": np.zeros(3)}
        for b in bodies:
            local = Rotation.from_euler("xyz", b.rpy).as_matrix()  # URDF rpy: R = Rz(y) Ry(p) Rx(r)
            self.rot[b.name] = self.rot[b.parent] @ local
            self.pos[b.name] = self.pos[b.parent] + self.rot[b.parent] @ np.asarray(b.pos, float)

    def to_local(self, body: str, world_point) -> np.ndarray:
        return self.rot[body].T @ (np.asarray(world_point, float) - self.pos[body])


def _quat(rpy) -> str:
    x, y, z, w = Rotation.from_euler("xyz", rpy).as_quat()
    return _vec((w, x, y, z))


def _geom_xml(tree: Tree, body: str, g: Geom) -> str:
    head = f'<geom name="{g.name}" class="{g.cls}" type="{g.kind}"'
    if g.kind == "capsule":
        return f'{head} fromto="{_vec(g.ends)}" size="{_vec(g.size)}"/>'
    pos = f' pos="{_vec(tree.to_local(body, g.centre))}"'
    rot = tree.rot[body]
    quat = ""
    if g.kind == "box" and not np.allclose(rot, np.eye(3)):  # keep the box world-aligned in the zero pose
        x, y, z, w = Rotation.from_matrix(rot.T).as_quat()
        quat = f' quat="{_vec((w, x, y, z))}"'
    return f'{head}{pos}{quat} size="{_vec(g.size)}"/>'


def _inertial_xml(tree: Tree, b: Body) -> str:
    com = tree.to_local(b.name, b.com)
    rot = tree.rot[b.name]
    xx, yy, zz, xy, xz, yz = (tuple(b.inertia) + (0.0, 0.0, 0.0))[:6]
    world = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    inertia = rot.T @ world @ rot
    if np.allclose(inertia, np.diag(np.diag(inertia)), atol=1e-12):
        return f'<inertial pos="{_vec(com)}" mass="{_num(b.mass)}" diaginertia="{_vec(np.diag(inertia))}"/>'
    full = (inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
    return f'<inertial pos="{_vec(com)}" mass="{_num(b.mass)}" fullinertia="{_vec(full)}"/>'


HEADER = """<!--
  ROBOTIS OP2 (DARwIn-OP2), 20 DOF: choreo's own model, written by tools/make_op2_mjcf.py.
  Joint names, origins and signed axes follow ROBOTIS-OP2-Common (robotis_op2_description), so a joint
  angle q maps to the MX-28 goal position 2048 + q * 2048 / pi. Figures and choices: robots/op2/README.md.
  The robot only: no floor, no actuators (choreo adds position servos from robot.toml).
-->
"""


def build_xml() -> str:
    bodies = op2_bodies()
    tree = Tree(bodies)
    children: dict[str, list[Body]] = {}
    for b in bodies:
        children.setdefault(b.parent, []).append(b)
    lines = [HEADER.rstrip(), '<mujoco model="robotis_op2">',
             '  <compiler angle="radian" autolimits="true"/>',
             '  <option timestep="0.004" integrator="implicitfast"/>',
             "  <default>",
             f'    <joint type="hinge" damping="{DAMPING}" armature="{ARMATURE}" frictionloss="{FRICTIONLOSS}"'
             f' range="{-URDF_RANGE} {URDF_RANGE}"/>',
             # priority 1: robot-floor contacts take these values (README "Contacts")
             '    <geom contype="1" conaffinity="1" condim="3" priority="1" solref="0.008 1"'
             ' friction="1 0.005 0.0001" rgba="0.35 0.37 0.4 1"/>',
             '    <site type="sphere" size="0.006" group="4" rgba="1 0.3 0.1 1"/>',
             '    <default class="collision"/>',
             '    <default class="sole"><geom rgba="0.15 0.15 0.17 1"/></default>',
             '    <default class="visual">'
             '<geom contype="0" conaffinity="0" group="2" rgba="0.6 0.6 0.62 1"/></default>',
             "  </default>",
             "  <worldbody>"]

    def emit(b: Body, depth: int) -> None:
        pad = "  " * depth
        if b.parent == "world":
            lines.append(f'{pad}<body name="{b.name}" pos="0 0 0.36">')
            lines.append(f'{pad}  <freejoint name="root"/>')
        else:
            rot = "" if not any(b.rpy) else f' quat="{_quat(b.rpy)}"'
            lines.append(f'{pad}<body name="{b.name}" pos="{_vec(b.pos)}"{rot}>')
            lines.append(f'{pad}  <joint name="{b.joint}" axis="{_vec(b.axis)}"/>')
        lines.append(f"{pad}  {_inertial_xml(tree, b)}")
        for g in b.geoms:
            lines.append(f"{pad}  {_geom_xml(tree, b.name, g)}")
        for site in b.sites:
            local = site.pos if site.local else tree.to_local(b.name, site.pos)
            lines.append(f'{pad}  <site name="{site.name}" pos="{_vec(local)}"/>')
        for c in children.get(b.name, []):
            emit(c, depth + 1)
        lines.append(f"{pad}</body>")

    for root in children["world"]:
        emit(root, 2)
    lines += ["  </worldbody>", "  <contact>",
              "    <!-- Within one leg the boxes over-fill the links around the knee and ankle horns: they would",
              "         collide inside the servo limits (deep knee bends, steep ankles), the real links nest. -->"]
    for side in "lr":
        leg = [f"{side}_{link}_link" for link in ("hip_roll", "hip_pitch", "knee", "ank_pitch", "ank_roll")]
        for i, a in enumerate(leg):
            for b in leg[i + 2:]:  # parent-child pairs are skipped by MuJoCo already
                lines.append(f'    <exclude body1="{a}" body2="{b}"/>')
    lines += ["  </contact>", "</mujoco>", ""]
    return "\n".join(lines)


def measure() -> None:
    """Print the mesh figures (bounding boxes, centroids) used above, from the shared reference meshes."""
    import trimesh
    import yourdfpy

    from choreo.paths import shared_dir

    ref = shared_dir() / "reference" / "robots" / "op2" / "hakuturu583_robotis_op2_description"
    urdf = yourdfpy.URDF.load(str(ref / "urdf" / "robotis_op2.generated.urdf"), load_meshes=False,
                              build_scene_graph=True, load_collision_meshes=False)
    np.set_printoptions(precision=4, suppress=True)
    for name, link in urdf.link_map.items():
        for visual in link.visuals:
            if visual.geometry.mesh is None:
                continue
            mesh = trimesh.load(str(ref / "meshes" / Path(visual.geometry.mesh.filename).name), force="mesh")
            mesh.apply_scale(visual.geometry.mesh.scale)
            world = urdf.get_transform(name, "body_link") @ visual.origin
            mesh.apply_transform(world)
            lo, hi = mesh.bounds
            print(f"{name:18s} bbox {lo} .. {hi}  centroid {mesh.center_mass}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--measure", action="store_true", help="print the mesh figures instead")
    args = parser.parse_args()
    if args.measure:
        measure()
        return
    OUT.write_text(build_xml(), encoding="utf-8")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
