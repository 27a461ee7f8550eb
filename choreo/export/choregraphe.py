"""Choregraphe ``.xar``: a timeline behavior (robot-formats.md 1.6).

Layout (``xar_version="3"``): a root Box whose flow diagram holds one Box, ``choreo_dance``, with
a ``Timeline`` (``fps="25"``, ``start_frame="1"``). Its ``ActuatorList`` has one ``ActuatorCurve``
per joint (``unit="0"``, degrees) with ``Key frame value`` elements and two ``Tangent`` children
each (``interpType="bezier"``, ``abscissaParam`` in frames, ``ordinateParam`` in degrees, relative
to the key), the layout of Aldebaran's xarconverter writer. A key at frame f plays at
(f - start_frame) / fps s. If the metadata names a song, a ``BehaviorLayer`` named ``music`` holds
a ``Play Sound`` box started at frame 1 with the file name as its ``File name`` parameter (put the
file into the Choregraphe project beside the behavior; :mod:`choreo.export.choregraphe_project`
writes the whole project, the song copied in, with this writer's :func:`xar_bytes`). Metadata is a
JSON comment (``<!-- choreo {...} -->``) and the robot name an attribute of the dance box. Degrees
and handle frames are rounded to 1e-4.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from choreo.errors import TrajectoryError
from choreo.export.base import (
    ExportPlan,
    ExportResult,
    file_metadata,
    finish_plan,
    metadata_json,
    output_joints,
    safe_input,
    select_joints,
    song_name,
)
from choreo.export.keyframes import (
    DEFAULT_TOLERANCE_RAD,
    Keyframes,
    fit_keyframes,
    keyframes_to_trajectory,
    monotone_slopes,
    with_bezier_handles,
)
from choreo.fileio import check_output_path, write_bytes_atomic
from choreo.inputs import optional_json_object, read_bytes
from choreo.motion.safety import FIRST_KEY_TIME_S
from choreo.motion.trajectory import MAX_DANCE_FILE_BYTES, Trajectory
from choreo.robot.model import Robot

FORMAT = "choregraphe"
NAMESPACE = "http://www.ald.softbankrobotics.com/schema/choregraphe/project.xsd"
FPS = 25
START_FRAME = 1
_DECIMALS = 4
_COMMENT_TAG = "choreo "

# The Play Sound box's script (Python 2, NAOqi box API); written for choreo, not copied.
_PLAY_SOUND_SCRIPT = """class MyClass(GeneratedClass):
    def __init__(self):
        GeneratedClass.__init__(self)

    def onLoad(self):
        self.player = ALProxy("ALAudioPlayer")
        self.frames = ALProxy("ALFrameManager")
        self.sound = None

    def onUnload(self):
        if self.sound is not None:
            try:
                self.player.stop(self.sound)
            except Exception:
                pass
            self.sound = None

    def onInput_onStart(self):
        name = self.getParameter("File name")
        path = self.frames.getBehaviorPath(self.behaviorId) + name
        self.sound = self.player.post.playFile(path)
        self.player.wait(self.sound, 0)
        self.sound = None
        self.onStopped()

    def onInput_onStop(self):
        self.onUnload()
        self.onStopped()
"""


def plan_choregraphe(robot: Robot, trajectory: Trajectory, tolerance_rad: float = DEFAULT_TOLERANCE_RAD) -> ExportPlan:
    """Fit keys on the 25 fps frame grid, add Bezier tangents and round them as the file stores them."""
    dense = safe_input(robot, trajectory)
    frame_s = 1.0 / FPS
    keys = fit_keyframes(dense, robot.stand_pose, period_s=frame_s, tolerance_rad=tolerance_rad,
                         first_time_s=FIRST_KEY_TIME_S, control_period_s=robot.config.control_period_s)
    keys = with_bezier_handles(keys, dense, robot.velocity_limit, tolerance_rad)
    keys = _as_stored(keys)
    return finish_plan(robot, FORMAT, dense, keys, tolerance_rad, frame_s)


def _as_stored(keys: Keyframes) -> Keyframes:
    """Keys exactly as the file stores them: integer frames, degrees and frame handles rounded."""
    times, angles, handles = [], [], []
    for t, q, h in zip(keys.times, keys.angles, keys.handles):
        frames = np.round(t * FPS)
        times.append(frames / FPS)
        angles.append(np.radians(np.round(np.degrees(q), _DECIMALS)))
        stored = np.empty_like(h)
        stored[:, :, 0] = np.round(h[:, :, 0] * FPS, _DECIMALS) / FPS
        stored[:, :, 1] = np.radians(np.round(np.degrees(h[:, :, 1]), _DECIMALS))
        handles.append(stored)
    return Keyframes(keys.joint_names, tuple(times), tuple(angles), "bezier", keys.start_pose,
                     keys.control_period_s, handles=tuple(handles))


def xar_tree(robot: Robot, plan: ExportPlan, meta: dict[str, Any], song: str | None = None) -> ET.ElementTree:
    """The ``behavior.xar`` element tree for ``plan``; with ``song`` (a file name) a Play Sound box plays it."""
    keys = plan.keyframes
    last_frame = int(round(keys.end_time_s * FPS)) + START_FRAME
    project = ET.Element("ChoregrapheProject", {"xmlns": NAMESPACE, "xar_version": "3"})
    project.append(ET.Comment(" " + _COMMENT_TAG + metadata_json(meta) + " "))
    root = _box(project, "root", "-1", "Root box of the choreo dance behavior.", 0, 0)
    outer = ET.SubElement(root, "Timeline", {"enable": "0"})
    layer = ET.SubElement(outer, "BehaviorLayer", {"name": "behavior_layer1"})
    diagram = ET.SubElement(ET.SubElement(layer, "BehaviorKeyframe", {"name": "keyframe1", "index": "1"}), "Diagram")
    dance = _box(diagram, "choreo_dance", "1", f"Dance generated by choreo for {robot.name}.", 200, 100)
    dance.set("robot", robot.name)
    timeline = ET.SubElement(dance, "Timeline", {
        "enable": "1", "fps": str(FPS), "start_frame": str(START_FRAME), "end_frame": str(last_frame),
        "size": str(last_frame)})
    if song:
        _music_layer(timeline, song)
    actuators = ET.SubElement(timeline, "ActuatorList", {"model": ""})
    index = {n: i for i, n in enumerate(robot.joint_names)}
    for name, source, mult, offset in output_joints(robot):
        j = index[source]
        curve = ET.SubElement(actuators, "ActuatorCurve", {"name": "value", "actuator": name, "mute": "0",
                                                            "unit": "0"})
        frames = np.round(keys.times[j] * FPS).astype(int) + START_FRAME
        values = np.round(np.degrees(mult * keys.angles[j] + offset), _DECIMALS)
        h = keys.handles[j]
        for k in range(frames.size):
            key = ET.SubElement(curve, "Key", {"frame": str(frames[k]), "value": _num(values[k])})
            for side, s in (("left", 0), ("right", 1)):
                ET.SubElement(key, "Tangent", {
                    "side": side, "interpType": "bezier",
                    "abscissaParam": _num(round(h[k, s, 0] * FPS, _DECIMALS)),
                    "ordinateParam": _num(round(math.degrees(mult * h[k, s, 1]), _DECIMALS))})
    ET.SubElement(diagram, "Link", {"inputowner": "1", "indexofinput": "2", "outputowner": "0", "indexofoutput": "2"})
    ET.SubElement(diagram, "Link", {"inputowner": "0", "indexofinput": "4", "outputowner": "1", "indexofoutput": "4"})
    tree = ET.ElementTree(project)
    ET.indent(tree, space="")
    return tree


def _num(x: float) -> str:
    text = f"{float(x):.{_DECIMALS}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _box(parent: ET.Element, name: str, box_id: str, tooltip: str, x: int, y: int) -> ET.Element:
    """A Box with the four standard ports (onLoad, onStart, onStop, onStopped) and an empty script."""
    box = ET.SubElement(parent, "Box", {"name": name, "id": box_id, "localization": "8", "tooltip": tooltip,
                                        "x": str(x), "y": str(y)})
    ET.SubElement(box, "bitmap").text = "media/images/box/box-timeLine.png"
    ET.SubElement(ET.SubElement(box, "script", {"language": "4"}), "content").text = ""
    _ports(box)
    return box


def _ports(box: ET.Element) -> None:
    for tag, name, nature, inner, port in (("Input", "onLoad", "0", "1", "1"), ("Input", "onStart", "2", "0", "2"),
                                           ("Input", "onStop", "3", "0", "3"), ("Output", "onStopped", "1", "0", "4")):
        ET.SubElement(box, tag, {"name": name, "type": "1", "type_size": "1", "nature": nature, "inner": inner,
                                 "tooltip": name, "id": port})


def _music_layer(timeline: ET.Element, file_name: str) -> None:
    layer = ET.SubElement(timeline, "BehaviorLayer", {"name": "music"})
    diagram = ET.SubElement(ET.SubElement(layer, "BehaviorKeyframe", {"name": "music", "index": "1"}), "Diagram")
    box = ET.SubElement(diagram, "Box", {"name": "Play Sound", "id": "2", "localization": "8",
                                         "tooltip": "Plays the song of the dance (file in the project).",
                                         "x": "100", "y": "60"})
    ET.SubElement(box, "bitmap").text = "media/images/box/interaction/play_music.png"
    ET.SubElement(ET.SubElement(box, "script", {"language": "4"}), "content").text = _PLAY_SOUND_SCRIPT
    _ports(box)
    ET.SubElement(box, "Parameter", {"name": "File name", "inherits_from_parent": "0", "content_type": "4",
                                     "value": "/" + file_name, "default_value": "", "tooltip": "Song file",
                                     "id": "5"})
    # the keyframe's onLoad (output 1 of the parent) starts the song at frame 1
    ET.SubElement(diagram, "Link", {"inputowner": "2", "indexofinput": "2", "outputowner": "0", "indexofoutput": "1"})


def write_choregraphe(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan,
                      metadata: dict[str, Any] | None = None, force: bool = False) -> ExportResult:
    """Write a Choregraphe ``.xar`` atomically (never over an existing file unless ``force``)."""
    path = check_output_path(Path(path), force)
    plan = trajectory if isinstance(trajectory, ExportPlan) else plan_choregraphe(robot, trajectory)
    meta = file_metadata(robot, plan, metadata)
    write_bytes_atomic(path, xar_bytes(robot, plan, meta, song_name(meta)), force=force)
    return ExportResult(path, FORMAT, plan)


def xar_bytes(robot: Robot, plan: ExportPlan, meta: dict[str, Any], song: str | None) -> bytes:
    """The bytes of a ``behavior.xar`` (:func:`xar_tree`), UTF-8 with its XML declaration."""
    body = ET.tostring(xar_tree(robot, plan, meta, song).getroot(), encoding="unicode")
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n' + body + "\n").encode("utf-8")


def read_choregraphe_keyframes(path: Path, robot: Robot) -> tuple[Keyframes, dict[str, Any]]:
    """Keys and metadata of the first timeline with motion curves in a ``.xar``.

    Keys without tangents get smooth automatic slopes (PCHIP-like, as choreo writes them), an
    approximation of Choregraphe's own auto tangents. Hand curves (``unit="1"``) are ignored.
    """
    root = _read_xml(path)
    meta = _comment_metadata(root)
    timeline, fps, start = _motion_timeline(root, path)
    curves, skipped = _read_curves(timeline, fps, start, path)
    index, missing, ignored = select_joints(robot, list(curves), str(path))
    ignored = ignored + [n for n in skipped if n not in robot.joint_names]
    period = robot.config.control_period_s
    kt, ka, kh = [], [], []
    for j, name in enumerate(robot.joint_names):
        if name in index:
            t, q, h = _played_keys(curves[name], name, period, path)
        else:  # a joint the file leaves out holds its stand pose
            t, q = np.array([FIRST_KEY_TIME_S]), np.array([robot.stand_pose[j]])
            h = np.array([[[-FIRST_KEY_TIME_S / 3, 0.0], [period / 3, 0.0]]])
        kt.append(t), ka.append(q), kh.append(h)
    meta.update({"format": FORMAT, "missing_joints": missing, "ignored_joints": ignored, "source_path": str(path)})
    keys = Keyframes(robot.joint_names, tuple(kt), tuple(ka), "bezier", robot.stand_pose, period,
                     handles=tuple(kh), metadata=meta)
    return keys, meta


#: One curve as read: key times (K,) s from the start frame, angles (K,) rad, and the tangents
#: (K, 2, 2) ``[left, right] x [dt s, dq rad]`` relative to the key, or None where a key has none.
_Curve = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]


def _read_xml(path: Path) -> ET.Element:
    """The root element of the file (comments kept: the metadata is one), size bounded."""
    data = read_bytes(path, "a dance file", TrajectoryError, MAX_DANCE_FILE_BYTES)
    try:
        parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
        parser.feed(data)
        return parser.close()
    except ET.ParseError as exc:
        raise TrajectoryError(f"{path} is not an XML file: {exc}") from None


def _comment_metadata(root: ET.Element) -> dict[str, Any]:
    """The metadata of the first ``<!-- choreo {...} -->`` comment ({} without one)."""
    for node in root.iter():
        if node.tag is ET.Comment and (node.text or "").strip().startswith(_COMMENT_TAG.strip()):
            return optional_json_object(node.text.strip()[len(_COMMENT_TAG):])
    return {}


def _motion_timeline(root: ET.Element, path: Path) -> tuple[ET.Element, float, int]:
    """The first Timeline with a non-empty ActuatorList, its frames per second and start frame."""
    timeline = None
    for node in root.iter():
        if _local(node.tag) == "Timeline" and any(_local(c.tag) == "ActuatorList" and len(c) for c in node):
            timeline = node
            break
    if timeline is None:
        raise TrajectoryError(f"{path} has no timeline with motion curves (ActuatorList)")
    try:
        fps = float(timeline.get("fps", FPS))
        start = int(timeline.get("start_frame", START_FRAME) or START_FRAME)
    except ValueError as exc:
        raise TrajectoryError(f"{path}: malformed Timeline fps or start_frame ({exc})") from None
    if not (math.isfinite(fps) and fps > 0):
        raise TrajectoryError(f"{path}: Timeline fps {fps:g} is not a positive number (Choregraphe uses {FPS:g})")
    return timeline, fps, start


def _read_curves(timeline: ET.Element, fps: float, start: int, path: Path) -> tuple[dict[str, _Curve], list[str]]:
    """The motion curves by actuator name, and the names of the curves skipped (muted, hands)."""
    curves: dict[str, _Curve] = {}
    skipped: list[str] = []
    try:
        for curve in (c for c in timeline.iter() if _local(c.tag) == "ActuatorCurve"):
            name = curve.get("actuator", "")
            unit = curve.get("unit", "0")
            if curve.get("mute", "0") == "1" or unit == "1" or name.endswith("Hand"):
                skipped.append(name)
                continue
            read = _read_curve(curve, fps, start)
            if read is not None:
                curves[name] = read
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{path}: malformed Key or Tangent ({exc})") from None
    return curves, skipped


def _read_curve(curve: ET.Element, fps: float, start: int) -> _Curve | None:
    """One ActuatorCurve's keys sorted by frame (None without keys); degrees and frames converted."""
    frames, values, handles, complete = [], [], [], True
    for key in (k for k in curve if _local(k.tag) == "Key"):
        frames.append(int(key.get("frame")))
        values.append(float(key.get("value")))
        tangents = {t.get("side"): t for t in key if _local(t.tag) == "Tangent"}
        if "left" in tangents and "right" in tangents:
            handles.append([[float(tangents[s].get("abscissaParam")) / fps,
                             math.radians(float(tangents[s].get("ordinateParam")))] for s in ("left", "right")])
        else:
            complete = False
            handles.append([[0.0, 0.0], [0.0, 0.0]])
    if not frames:
        return None
    order = np.argsort(frames, kind="stable")
    t = (np.asarray(frames, dtype=np.float64)[order] - start) / fps
    return t, np.radians(np.asarray(values)[order]), np.asarray(handles)[order] if complete else None


def _played_keys(curve: _Curve, name: str, period: float, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The keys the player sends (after the start frame) with their tangents (automatic where missing)."""
    t, q, h = curve
    keep = t > 0  # the player drops keys before the start frame; a key on it would be sent at 0 s
    t, q = t[keep], q[keep]
    if t.size == 0 or np.any(np.diff(t) <= 0):
        raise TrajectoryError(f"{path}: {name} needs keys after the start frame in strictly increasing frames")
    h = _auto_handles(t, q, period) if h is None else h[keep]
    return t, q, h


def _auto_handles(t: np.ndarray, q: np.ndarray, period: float) -> np.ndarray:
    h = np.zeros((t.size, 2, 2))
    h[0, 0] = [-t[0] / 3, 0.0]
    h[-1, 1] = [period / 3, 0.0]
    if t.size > 1:
        gap = np.diff(t)
        m = monotone_slopes(gap, np.diff(q) / gap)
        h[:-1, 1] = np.column_stack([gap / 3, m[:-1] * gap / 3])
        h[1:, 0] = np.column_stack([-gap / 3, -m[1:] * gap / 3])
    return h


def read_choregraphe(path: Path, robot: Robot) -> Trajectory:
    """The motion NAO plays from a ``.xar`` timeline (Bezier keys sampled every control period)."""
    keys, meta = read_choregraphe_keyframes(path, robot)
    return keyframes_to_trajectory(keys, metadata=meta)


def _local(tag: Any) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""
