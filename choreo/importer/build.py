"""``choreo add-robot``: import a URDF or MJCF humanoid as a choreo robot.

The result is a folder ``$CHOREO_HOME/robots/NAME`` that :func:`choreo.robot.load_robot` loads:

- ``robot.xml``: the robot alone (bodies, hinge joints with motor damping/armature, geoms, sites, a free
  root joint; no floor, no actuators: :mod:`choreo.robot.scene` adds those), with ``meshes/`` beside it;
- ``robot.toml``: joints and limits, couplings, servo gains, stand pose, feet, fall criteria, chains,
  the human-skeleton mapping, and an ``[import]`` table with the source, warnings and decisions.

Steps: read the source (:mod:`~choreo.importer.urdf` / :mod:`~choreo.importer.mjcf`, which opens
closed linkages with :mod:`~choreo.importer.linkages`), build the Pinocchio tree
(:mod:`~choreo.importer.kinematics`), find which way the robot faces and turn its root to x forward,
z up if needed (:mod:`~choreo.importer.orientation`), find the limbs (:mod:`~choreo.importer.chains`),
fill in limits and gains (:mod:`~choreo.importer.actuation`), find and test the stand pose
(:mod:`~choreo.importer.stand`) and, if it cannot stand, say why (:mod:`~choreo.importer.stand_check`). Everything is built in a temporary folder that replaces the robot
folder only when the import succeeded. A robot that fails the stand test is still installed, with
``stands = false`` and a warning: the user can fix its stand pose or feet with ``--mapping``.

Refused up front (RobotImportError, nothing written): a built-in robot's name without ``force`` (the
import would hide it), XML entities (:func:`~choreo.importer.meshes.read_description_xml`), and, in the
readers, files outside the description's folders and NaN, negative or inverted figures.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import tomli_w

import choreo
from choreo.errors import ChoreoError, OutputExistsError, RobotImportError
from choreo.fileio import atomic_dir
from choreo.importer import DEFAULT_CONTROL_PERIOD_S
from choreo.importer.actuation import apply_motor_dynamics, joint_specs, servo_gains, with_own_gains
from choreo.importer.chains import BodyPlan, find_body_plan
from choreo.importer.kinematics import KinematicTree
from choreo.importer.log import ImportLog, name_list
from choreo.importer.meshes import PackageResolver, description_roots, read_description_xml
from choreo.importer.mjcf import read_mjcf
from choreo.importer.orientation import UPRIGHT_ROOT, find_body_frame, rotation_words, turned_root
from choreo.importer.overrides import UserOverrides, check_names, read_overrides
from choreo.importer.source import SourceRobot
from choreo.importer.stand import (
    STAND_TEST_S,
    HoldPose,
    StandOutcome,
    find_stand_pose,
    robot_with_stand,
    stand_test,
    support_of,
)
from choreo.importer.stand_check import diagnose
from choreo.importer.urdf import read_urdf
from choreo.paths import builtin_robots_dir, user_robots_dir
from choreo.robot.config import FallCriteria, JointSpec, RobotConfig, load_config, parse_config
from choreo.robot.geometry import body_points
from choreo.robot.registry import validate_robot_name
from choreo.robot.scene import compile_scene

MJCF_NAME = "robot.xml"
MAX_TIMESTEP_S = 0.002


@dataclass
class ImportResult:
    """What ``choreo add-robot`` made: the robot's folder and a summary of it."""

    name: str
    path: Path
    source: Path
    dof: int
    joints: list[str]
    coupled: list[str]
    chains: dict[str, list[str]]
    mass_kg: float
    height_m: float
    stands: bool
    stand_kind: str
    fall_time_s: float | None
    fall_reason: str | None
    warnings: list[str]
    decisions: list[str]
    elapsed_s: float = 0.0
    diagnosis: list[str] = field(default_factory=list)  # why it does not stand and what to set (empty: it stands)
    facing: dict[str, Any] = field(default_factory=dict)  # turned (None: root frame kept), up, forward: the cues
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "path": str(self.path), "source": str(self.source), "dof": self.dof,
            "joints": self.joints, "coupled": self.coupled, "chains": self.chains,
            "mass_kg": round(self.mass_kg, 4), "height_m": round(self.height_m, 4), "stands": self.stands,
            "stand_pose": self.stand_kind, "stand_test_s": STAND_TEST_S, "fall_time_s": self.fall_time_s,
            "fall_reason": self.fall_reason, "diagnosis": self.diagnosis, "facing": self.facing,
            "warnings": self.warnings,
            "decisions": self.decisions,
            "elapsed_s": round(self.elapsed_s, 3),
        }


def _xml_root(path: Path) -> ET.Element:
    return read_description_xml(path)


def detect_format(path: Path) -> str:
    """``"urdf"`` (root element ``<robot>``) or ``"mjcf"`` (``<mujoco>``); raises on anything else."""
    root = _xml_root(path)
    tag = root.tag.split("}")[-1]
    if Path(path).suffix.lower() == ".xacro" or any("xacro" in el.tag.split("}")[0] for el in root.iter()):
        raise RobotImportError(f"{path} is a xacro file; expand it first (xacro {Path(path).name} > robot.urdf) "
                               "and import the URDF")
    if tag == "robot":
        return "urdf"
    if tag == "mujoco":
        return "mjcf"
    raise RobotImportError(f"{path} is neither a URDF (<robot>) nor an MJCF (<mujoco>) file (root element <{tag}>)")


_GENERIC_STEMS = {"robot", "model", "main", "scene", "urdf", "mjcf", "description"}


def _clean_name(text: str) -> str:
    name = "".join(c if c.isalnum() or c in "_-" else "_" for c in text).strip("_-")
    while "__" in name:
        name = name.replace("__", "_")
    return name[:64]


def default_name(path: Path) -> str:
    """A robot name from the file name (``robotis_op2.generated.urdf`` -> ``robotis_op2``); for a generic
    file name (``robot.urdf``) the model's own name (``<robot name>``, ``<mujoco model>``)."""
    stem = _clean_name(Path(path).name.split(".")[0])
    if stem.lower() in _GENERIC_STEMS or not stem:
        try:
            root = _xml_root(path)
            own = _clean_name(root.get("name") or root.get("model") or "")
        except RobotImportError:
            own = ""
        stem = own or stem
    return stem or "robot"


def _timestep(control_period_s: float) -> float:
    steps = max(1, math.ceil(control_period_s / MAX_TIMESTEP_S - 1e-9))
    return control_period_s / steps


def _joint_table(spec: JointSpec) -> dict[str, Any]:
    """One ``[[joints]]`` entry; ``kp``/``kv`` only where the joint has its own."""
    table: dict[str, Any] = {"name": spec.name, "lower": spec.lower, "upper": spec.upper, "velocity": spec.velocity,
                             "effort": spec.effort}
    table.update({k: v for k, v in (("kp", spec.kp), ("kv", spec.kv)) if v is not None})
    return table


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _compiled(src: SourceRobot, mjcf: Path) -> tuple[mujoco.MjModel, KinematicTree]:
    """Write ``src``'s spec to ``mjcf``; its compiled model and Pinocchio tree."""
    mjcf.write_text(src.spec.to_xml(), encoding="utf-8")
    plain = mujoco.MjModel.from_xml_path(str(mjcf))
    return plain, KinematicTree.from_mjcf(mjcf, plain)


def _horizontal_joints(model: mujoco.MjModel) -> set[str]:
    """Hinges whose axis is within 60 deg of horizontal in the zero pose (pitch and roll joints)."""
    d = _zero_model_data(model)
    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and abs(d.xaxis[j][2]) < 0.5}


def _zero_model_data(model: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(model)
    d.qpos[:] = 0.0
    free = next(j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)
    d.qpos[model.jnt_qposadr[free] + 3] = 1.0
    mujoco.mj_kinematics(model, d)
    return d


class RobotImporter:
    """One import: source file -> robot folder (see the module docstring)."""

    def __init__(self, source: Path, name: str | None = None, package_dirs: dict[str, Path] | None = None,
                 mapping_file: Path | None = None, force: bool = False,
                 control_period_s: float = DEFAULT_CONTROL_PERIOD_S, *, hold_pose: HoldPose) -> None:
        """``hold_pose``: the stand test's simulation (:func:`choreo.motion.simulation.hold_pose`), from the caller
        (the simulation sits above ``robot/``)."""
        self.hold_pose = hold_pose
        self.source = Path(source).expanduser()
        self.format = detect_format(self.source)
        self.source = self.source.resolve()
        self.name = validate_robot_name(name if name is not None else default_name(self.source))
        self.package_dirs = package_dirs or {}
        if not (0.001 <= control_period_s <= 0.1):
            raise RobotImportError(f"control period {control_period_s} s is out of range; give 0.001-0.1 s")
        self.control_period_s = float(control_period_s)
        self.overrides: UserOverrides = read_overrides(mapping_file)
        self.force = force
        self.target = user_robots_dir() / self.name
        self.log = ImportLog()
        self.facing: dict[str, Any] = {}
        if (builtin_robots_dir() / self.name / "robot.toml").is_file():
            if not force:
                raise RobotImportError(f"{self.name!r} is the name of a built-in robot, which this import would hide; "
                                       "choose another name with --name, or pass --force to shadow it")
            self.log.warn(f"a built-in robot is also called {self.name!r}; this import shadows it "
                          f"('choreo remove-robot {self.name}' brings it back)")

    def run(self) -> ImportResult:
        start = time.perf_counter()
        if self.target.exists() and not self.force:
            raise OutputExistsError(f"robot {self.name!r} already exists in {self.target.parent}; "
                                    "pass --force to replace it or --name to choose another name")
        try:
            with atomic_dir(self.target, force=self.force) as tmp:
                result = self._build(Path(tmp))
        except ChoreoError:
            raise
        except (ValueError, RuntimeError) as exc:  # MuJoCo/Pinocchio refusing the converted model
            raise RobotImportError(f"cannot import {self.source.name}: {' '.join(str(exc).split())[:300]}") from None
        result.path = self.target
        result.elapsed_s = time.perf_counter() - start
        return result

    # --- the steps ---------------------------------------------------------------------------
    def _read(self, folder: Path) -> SourceRobot:
        if self.format == "urdf":
            resolver = PackageResolver(self.source, self.package_dirs)
            return read_urdf(self.source, resolver, folder, self.log)
        if self.package_dirs:
            self.log.decide("--package-dir only adds folders the MJCF's files may come from (MuJoCo resolves "
                            "their paths)")
        return read_mjcf(self.source, folder, self.log, description_roots(self.source, self.package_dirs))

    def _build(self, folder: Path) -> ImportResult:
        src = self._read(folder)
        mjcf = folder / MJCF_NAME
        coupled = {j.name for j in src.joints if j.mimic is not None}
        plain, tree = _compiled(src, mjcf)
        if self._orient(src, mjcf, tree, plain, coupled):
            plain, tree = _compiled(src, mjcf)
        plan = self._plan(tree, plain, coupled)

        mass = tree.total_mass()
        pts = body_points(plain, _zero_model_data(plain), set(range(1, plain.nbody)))
        com_height = float(tree.center_of_mass(tree.q_from({}))[2] - pts[:, 2].min())
        height = float(np.ptp(pts[:, 2]))
        specs, couplings = joint_specs(src.joints, mass, com_height, self.log)
        apply_motor_dynamics(src.spec, src.joints, specs, self.log)
        gains = servo_gains(mass, com_height, src.kp, src.kv)
        specs = with_own_gains(specs, src.joints, gains)
        why = "(from the source's position actuators)" if src.kp else "(kp = 3.5 * mass * g * CoM height)"
        own = [s.name for s in specs if s.kp is not None or s.kv is not None]
        if own:
            why += f"; {name_list(own)} keep their own servo gains"
        self.log.decide(f"servo gains kp = {gains.kp:g} N*m/rad, kv = {gains.kv:g} {why}")
        for site in plan.sites:
            src.spec.body(site.body).add_site(name=site.name, pos=site.pos, size=[0.005, 0, 0], group=5)
        mjcf.write_text(src.spec.to_xml(), encoding="utf-8")

        config = parse_config(self._toml(src, specs, couplings, gains, plan, stand={}), folder)
        scene = compile_scene(config)
        outcome = self._stand(src, tree, config, scene, plain, plan)
        diagnosis: list[str] = []
        if not outcome.stands:
            diagnosis = diagnose(tree, config, outcome.pose, support_of(config, plain), outcome.result.fall_reason,
                                 outcome.result.fall_time_s, _horizontal_joints(plain), height)
            self.log.warn(f"the robot does not pass the {STAND_TEST_S:g} s stand test (best pose: {outcome.kind}, "
                          f"{outcome.result.fall_reason} at {outcome.result.fall_time_s:.2f} s); installed anyway. "
                          f"Why: {'; '.join(diagnosis)}")
        else:
            self.log.decide(f"stand pose: {outcome.kind}; stood {STAND_TEST_S:g} s in simulation "
                            f"(CoM {1000 * outcome.com_margin_m:.1f} mm inside the support polygon)")
        stand = {k: round(v, 6) for k, v in outcome.pose.items() if abs(v) > 1e-9 and k in config.joint_names}
        data = self._toml(src, specs, couplings, gains, plan, stand=stand, outcome=outcome)
        if diagnosis:
            data["import"]["stand_test"]["diagnosis"] = diagnosis
        (folder / "robot.toml").write_text(tomli_w.dumps(data), encoding="utf-8")
        robot = robot_with_stand(load_config(folder), stand, scene)
        return ImportResult(
            name=self.name, path=self.target, source=self.source, dof=len(specs), joints=[s.name for s in specs],
            coupled=[c.name for c in couplings], chains={k: list(v) for k, v in plan.chains.items()},
            mass_kg=robot.mass_kg, height_m=robot.height_m, stands=outcome.stands, stand_kind=outcome.kind,
            fall_time_s=outcome.result.fall_time_s, fall_reason=outcome.result.fall_reason,
            warnings=list(self.log.warnings), decisions=list(self.log.decisions), diagnosis=diagnosis,
            facing=dict(self.facing),
        )

    def _orient(self, src: SourceRobot, mjcf: Path, tree: KinematicTree, plain: mujoco.MjModel,
                coupled: set[str]) -> bool:
        """Find which way the robot faces; if its root frame is not x forward, y left, z up, turn the root's
        contents so that it is (:mod:`choreo.importer.orientation`). True if the model changed."""
        given = self.overrides.frame
        try:
            frame = given if given is not None else find_body_frame(tree, plain, coupled, self.log)
        except RobotImportError:
            if not self.overrides.has_legs:
                raise
            self.log.decide("the robot's facing could not be found; its root frame is taken as x forward, z up")
            self.facing = {"turned": None, "up": "assumed: the root's +z", "forward": "assumed: the root's +x"}
            return False
        if given is not None:
            self.log.decide(f"body frame from the mapping file: {', '.join(frame.reasons)}")
        else:
            self.log.decide(f"facing: up, as {frame.reasons[0]}; forward, as {frame.reasons[1]}")
        turned = None if frame.is_identity else rotation_words(frame.rotation)
        self.facing = {"turned": turned, "up": frame.reasons[0], "forward": frame.reasons[1]}
        if frame.is_identity:
            return False
        mjcf.write_text(turned_root(src.spec.to_xml(), frame.rotation), encoding="utf-8")
        src.spec = mujoco.MjSpec.from_file(str(mjcf))
        self.log.decide(f"the robot's forward/left/up are not its root frame's x/y/z: a new root body {UPRIGHT_ROOT} "
                        f"carries it turned {rotation_words(frame.rotation)}, so that x points forward, y left, z up")
        return True

    def _plan(self, tree: KinematicTree, plain: mujoco.MjModel, coupled: set[str]) -> BodyPlan:
        user = self.overrides
        joints = {j for n in tree.nodes for j in tree.node_joints[n]} - coupled
        frames = {mujoco.mj_id2name(plain, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, plain.nbody)}
        frames |= {mujoco.mj_id2name(plain, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(plain.nsite)}
        try:
            plan = find_body_plan(tree, plain, coupled, self.log)
        except RobotImportError:
            if not user.has_legs:
                raise
            plan = BodyPlan(chains={}, left_foot=user.feet[0], right_foot=user.feet[1])
            self.log.decide("limb detection failed; using the chains and feet of the mapping file")
        frames |= {s.name for s in plan.sites}
        check_names(user, joints, frames)
        if user.path is not None:
            plan.chains.update(user.chains)
            plan.mapping.update(user.mapping)
            if user.feet is not None:
                plan.left_foot, plan.right_foot = user.feet
            self.log.decide(f"mapping file {user.path.name} overrides: "
                            + ", ".join(k for k, v in (("chains", user.chains), ("mapping", user.mapping),
                                                       ("stand", user.stand), ("feet", user.feet)) if v))
        if not plan.leg_length_m:  # user-given legs: hip joint height above the lowest geometry
            first = plan.chains["left_leg"][0]
            node = next(n for n in tree.nodes if first in tree.node_joints[n])
            low = body_points(plain, _zero_model_data(plain), set(range(1, plain.nbody)))[:, 2].min()
            plan.leg_length_m = float(tree.joint_positions(tree.q_from({}))[node][2] - low)
        return plan

    def _stand(self, src: SourceRobot, tree: KinematicTree, config: RobotConfig, scene: mujoco.MjModel,
               plain: mujoco.MjModel, plan: BodyPlan) -> StandOutcome:
        if self.overrides.stand is not None:
            pose = {j.name: 0.0 for j in config.joints}
            pose.update(self.overrides.stand)
            result = stand_test(robot_with_stand(config, pose, scene), pose, self.hold_pose)
            return StandOutcome(pose, "from the mapping file", result, float("nan"))
        legs = list(plan.chains.get("left_leg", [])) + list(plan.chains.get("right_leg", []))
        return find_stand_pose(tree, config, scene, plain, legs, plan.leg_length_m, self.hold_pose, src.keyframes)

    def _toml(self, src: SourceRobot, specs, couplings, gains, plan: BodyPlan, stand: dict[str, float],
              outcome: StandOutcome | None = None) -> dict[str, Any]:
        data: dict[str, Any] = {
            "name": self.name,
            "display_name": src.display_name,
            "mjcf": MJCF_NAME,
            "control_period_s": self.control_period_s,
            "timestep_s": _timestep(self.control_period_s),
            "joints": [_joint_table(s) for s in specs],
        }
        if couplings:
            data["coupled"] = [{"name": c.name, "source": c.source, "multiplier": c.multiplier, "offset": c.offset}
                               for c in couplings]
        data["actuation"] = {"kp": gains.kp, "kv": gains.kv}
        data["stand"] = dict(stand)
        data["feet"] = {"left": plan.left_foot, "right": plan.right_foot}
        data["fall"] = {"min_height_ratio": FallCriteria.min_height_ratio, "max_tilt_deg": FallCriteria.max_tilt_deg,
                        "ignore_contact_bodies": list(plan.ignore_contact)}
        data["chains"] = {k: list(v) for k, v in plan.chains.items()}
        data["mapping"] = {k: list(v) for k, v in plan.mapping.items()}
        data["sources"] = {
            "model": f"imported by choreo add-robot from {self.source.name} ({self.format.upper()})",
            "limits": "joint limits, velocities and efforts from the source where given; "
                      "fallbacks in [import].warnings",
            "rules": "fallbacks, motor model and gains: docs/add-robot.md",
        }
        record: dict[str, Any] = {
            "source": str(self.source), "format": self.format, "sha256": _sha256(self.source),
            "date": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "choreo_version": choreo.__version__,
            "self_collision": src.self_collision,
        }
        if self.package_dirs:
            record["package_dirs"] = {k: str(v) for k, v in self.package_dirs.items()}
        if self.overrides.path is not None:
            record["mapping_file"] = str(self.overrides.path)
        if outcome is not None:
            record["stands"] = outcome.stands
            record["stand_pose"] = outcome.kind
            test = {"duration_s": STAND_TEST_S, "fell": outcome.result.fell}
            if outcome.result.fell:
                test.update(fall_time_s=round(outcome.result.fall_time_s, 4), fall_reason=outcome.result.fall_reason)
            if np.isfinite(outcome.com_margin_m):
                test["com_margin_m"] = round(outcome.com_margin_m, 5)
            record["stand_test"] = test
        if plan.unassigned:
            record["unassigned_joints"] = list(plan.unassigned)
        record["warnings"] = list(self.log.warnings)
        record["decisions"] = list(self.log.decisions)
        data["import"] = record
        return data


def import_robot(source: Path, name: str | None = None, package_dirs: dict[str, Path] | None = None,
                 mapping_file: Path | None = None, force: bool = False,
                 control_period_s: float = DEFAULT_CONTROL_PERIOD_S, *, hold_pose: HoldPose) -> ImportResult:
    """Import a URDF/MJCF humanoid into ``$CHOREO_HOME/robots/NAME`` (see the module docstring);
    ``hold_pose`` runs the stand test (:func:`choreo.motion.simulation.hold_pose`)."""
    return RobotImporter(source, name, package_dirs, mapping_file, force, control_period_s, hold_pose=hold_pose).run()

