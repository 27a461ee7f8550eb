"""Choregraphe project (``.pml``): a folder Choregraphe opens, with the dance's timeline and its song.

``write_project("show.pml", ...)`` writes the project folder ``show/`` beside the path asked for, as
Choregraphe's own projects are laid out (robot-formats.md 1.6; docs/export-formats.md 4b)::

    show/show.pml                 <Package name="show" format_version="5">: the manifest, one
                                  BehaviorDescription (src="behavior_1", xar="behavior.xar"), the song
                                  as a Resources File
    show/manifest.xml             <package uuid=... version="1.0.0">: names, languages, description,
                                  contents (behaviorContent path="behavior_1"), requirements
    show/behavior_1/behavior.xar  the timeline of choreo.export.choregraphe, its Play Sound box on the song
    show/behavior_1/SONG          the song the user gave, copied byte for byte (only with ``audio``)

The whole folder is built in a temporary sibling and renamed into place (:func:`choreo.fileio.atomic_dir`),
so nothing is ever half-written. An existing ``show/`` is replaced only with ``force`` and only if it is
a Choregraphe project (it holds ``show.pml`` and ``manifest.xml``). The song is copied only if it is a
regular file (no link, no device) and, if the dance records the SHA-256 of its song, only if its bytes
are that song. The manifest's uuid is the project's name and 6 hex digits of the SHA-256 of the
``behavior.xar``: the same dance exports to the same bytes, another dance is another application.

``read_project`` follows the ``.pml`` to its first behavior and reads that ``behavior.xar``; a project
that names a file outside its own folder (``../../etc/passwd``, an absolute path, a link out) is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import stat
import xml.etree.ElementTree as ET
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from choreo.errors import AudioError, ExportError, OutputExistsError, TrajectoryError
from choreo.export import choregraphe
from choreo.export.base import ExportPlan, ExportResult, file_metadata, robot_named_in_text, song_name
from choreo.export.keyframes import DEFAULT_TOLERANCE_RAD, keyframes_to_trajectory
from choreo.fileio import atomic_dir
from choreo.inputs import file_kind, read_bytes
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot

FORMAT = "choregraphe-project"
BEHAVIOR_DIR = "behavior_1"  # the name Choregraphe gives a project's first behavior
XAR_NAME = "behavior.xar"
MANIFEST_NAME = "manifest.xml"
PML_FORMAT_VERSION = "5"  # as in debug92/vangelis_dance, whose behavior.xar namespace the timeline uses
VERSION = "1.0.0"  # qipkg's validator wants a version above 0.0.0.0
NAOQI_MIN_VERSION = "2.1"  # NAO V5's NAOqi; NAO6 runs 2.8
LANGUAGE = "en_US"
ROBOT_MODELS = {"nao": "NAO"}  # choreo robot -> manifest robotRequirement model
MAX_PML_BYTES = 1 << 20
MAX_SONG_BYTES = 2 << 30  # 60 min of 96 kHz 24-bit stereo wav is about 2 GB
_DECLARATION = '<?xml version="1.0" encoding="UTF-8" ?>\n'


# --- where the project goes ----------------------------------------------------------------------
def project_folder(path: Path) -> Path:
    """The folder a project asked for as ``path`` is written to: ``show.pml`` -> ``show/``."""
    path = Path(path)
    return path.with_suffix("") if path.suffix else path


def project_file(path: Path) -> Path:
    """The ``.pml`` that a write to ``path`` creates: ``show.pml`` -> ``show/show.pml``."""
    folder = project_folder(path)
    return folder / f"{folder.name}.pml"


def check_project_path(path: Path, force: bool, audio: Path | None = None) -> Path:
    """Check, before any work, that the project for ``path`` can be written; its ``.pml`` path.

    Raises :class:`OutputExistsError` for an existing project folder without ``force`` or a file at
    ``path`` itself (``choreo simulate`` would read that one), :class:`ExportError` for a folder that
    is not a Choregraphe project (never replaced, even with ``force``), and :class:`AudioError` for
    a song that cannot be copied.
    """
    path, folder = Path(path), project_folder(path)
    if path != folder and (path.exists() or path.is_symlink()):
        raise OutputExistsError(f"{path} already exists; choreo writes the project into {folder}/ and would "
                                f"not read it back as {path}: move the file or choose another name")
    _check_parent(folder)
    if folder.exists() or folder.is_symlink():
        _check_replaceable(folder, force)
    if audio is not None:
        _check_song(Path(audio))
    return project_file(path)


def _check_parent(folder: Path) -> None:
    parent = folder.parent if str(folder.parent) else Path(".")
    if not parent.is_dir():
        raise ExportError(f"folder {parent} does not exist; create it first or choose another output path")
    if not os.access(parent, os.W_OK):
        raise ExportError(f"folder {parent} is not writable; choose another output path")


def _check_replaceable(folder: Path, force: bool) -> None:
    """An existing ``folder`` may be replaced only with ``force`` and only if it is a Choregraphe project."""
    if not force:
        raise OutputExistsError(f"{folder} already exists; pass --force to replace the project")
    is_project = (not folder.is_symlink() and folder.is_dir() and (folder / f"{folder.name}.pml").is_file()
                  and (folder / MANIFEST_NAME).is_file())
    if not is_project:
        raise ExportError(f"{folder} exists and is not a Choregraphe project (no {folder.name}.pml and "
                          f"{MANIFEST_NAME} in it); choreo replaces only a project, even with --force: "
                          "move it away or choose another name")


def _check_song(audio: Path) -> os.stat_result:
    """The ``lstat`` of the song to copy: a non-empty regular file, not a link, not too large."""
    try:
        info = os.lstat(audio)
    except OSError as exc:
        raise AudioError(f"cannot read the song {audio} ({exc.strerror or exc}); give the song file") from None
    if stat.S_ISLNK(info.st_mode):
        raise AudioError(f"the song {audio} is a symbolic link; choreo copies only a song file itself into "
                         f"the project: give the file it points to ({os.path.realpath(audio)})")
    if not stat.S_ISREG(info.st_mode):
        raise AudioError(f"the song {audio} is not a regular file ({file_kind(info.st_mode)}); give the song file")
    if info.st_size == 0 or info.st_size > MAX_SONG_BYTES:
        raise AudioError(f"the song {audio} is {info.st_size} bytes; a song to copy has 1 to {MAX_SONG_BYTES}")
    if audio.name == XAR_NAME:
        raise AudioError(f"the song {audio} has the name of the behavior's own file; rename it")
    return info


# --- writing -------------------------------------------------------------------------------------
def plan_project(robot: Robot, trajectory: Trajectory, tolerance_rad: float = DEFAULT_TOLERANCE_RAD) -> ExportPlan:
    """The keys of the project's timeline: exactly the ``.xar`` plan (:func:`choregraphe.plan_choregraphe`)."""
    return dataclasses.replace(choregraphe.plan_choregraphe(robot, trajectory, tolerance_rad), format=FORMAT)


def write_project(path: Path, robot: Robot, trajectory: Trajectory | ExportPlan,
                  metadata: dict[str, Any] | None = None, force: bool = False,
                  audio: Path | None = None) -> ExportResult:
    """Write the Choregraphe project for ``path`` atomically (module docstring); ``audio``: the song to copy in."""
    pml = check_project_path(path, force, audio)
    folder = pml.parent
    plan = trajectory if isinstance(trajectory, ExportPlan) else plan_project(robot, trajectory)
    with atomic_dir(folder, force=force) as tmp:
        song = _fill(tmp, folder.name, robot, plan, dict(metadata or {}), audio)
    files = [MANIFEST_NAME, f"{BEHAVIOR_DIR}/{XAR_NAME}"] + ([f"{BEHAVIOR_DIR}/{song}"] if song else [])
    return ExportResult(pml, FORMAT, plan, extra_paths=tuple(folder / f for f in files))


def _fill(tmp: Path, name: str, robot: Robot, plan: ExportPlan, meta: dict[str, Any],
          audio: Path | None) -> str | None:
    """Write the project ``name``'s files into the (temporary) folder ``tmp``; the song's file name, if copied."""
    behavior = tmp / BEHAVIOR_DIR
    behavior.mkdir()
    song = None
    if audio is not None:
        song = Path(audio).name
        meta.pop("song_path", None)  # the song is the copy: named and hashed, never a path of this machine
        meta["song_sha256"] = _copy_song(Path(audio), behavior / song, meta.get("song_sha256"))
        meta["song_file"] = song
    xar = choregraphe.xar_bytes(robot, plan, file_metadata(robot, plan, meta), song)
    (behavior / XAR_NAME).write_bytes(xar)
    (tmp / MANIFEST_NAME).write_bytes(manifest_bytes(name, package_uuid(name, xar), robot, song))
    (tmp / f"{name}.pml").write_bytes(pml_bytes(name, song))
    return song


def _copy_song(source: Path, target: Path, expected_sha256: Any) -> str:
    """Copy the song ``source`` to ``target`` (never through a link); its SHA-256, checked against the dance's."""
    _check_song(source)
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(source, flags)  # a link swapped in since the check fails here (ELOOP)
    except OSError as exc:
        raise AudioError(f"cannot read the song {source} ({exc.strerror or exc}); give the song file") from None
    digest, size = hashlib.sha256(), 0
    with os.fdopen(fd, "rb") as src, open(target, "xb") as out:
        if not stat.S_ISREG(os.fstat(src.fileno()).st_mode):
            raise AudioError(f"the song {source} is not a regular file; give the song file")
        for block in iter(lambda: src.read(1 << 20), b""):
            size += len(block)
            if size > MAX_SONG_BYTES:
                raise AudioError(f"the song {source} grew past {MAX_SONG_BYTES} bytes while it was copied")
            digest.update(block)
            out.write(block)
    sha = digest.hexdigest()
    if isinstance(expected_sha256, str) and expected_sha256 and expected_sha256 != sha:
        raise AudioError(f"{source} is not the dance's song (its SHA-256 differs from the one the dance "
                         "records); give the song the dance was made for")
    return sha


def package_uuid(name: str, xar: bytes) -> str:
    """``<name>-<6 hex>``: the project's name in the characters a uuid allows, and the timeline's hash."""
    slug = re.sub(r"[^a-z0-9_-]+", "_", name.lower()).strip("_-")[:40] or "dance"
    return f"{slug}-{hashlib.sha256(xar).hexdigest()[:6]}"


def manifest_bytes(name: str, uuid: str, robot: Robot, song: str | None) -> bytes:
    """``manifest.xml``: what the robot's package manager and Choregraphe read about the application."""
    package = ET.Element("package", {"uuid": uuid, "version": VERSION})
    ET.SubElement(ET.SubElement(package, "names"), "name", {"lang": LANGUAGE}).text = name
    for tag in ("supportedLanguages", "descriptionLanguages"):
        ET.SubElement(ET.SubElement(package, tag), "language").text = LANGUAGE
    with_song = f" to {song}" if song else ""
    ET.SubElement(ET.SubElement(package, "descriptions"), "description", {"lang": LANGUAGE}).text = \
        f"A dance{with_song} generated by choreo for {robot.name}."
    content = ET.SubElement(ET.SubElement(package, "contents"), "behaviorContent", {"path": BEHAVIOR_DIR})
    ET.SubElement(content, "nature").text = "interactive"
    ET.SubElement(content, "permissions")
    requirements = ET.SubElement(package, "requirements")
    ET.SubElement(requirements, "naoqiRequirement", {"minVersion": NAOQI_MIN_VERSION})
    if robot.name in ROBOT_MODELS:
        ET.SubElement(requirements, "robotRequirement", {"model": ROBOT_MODELS[robot.name]})
    return _xml_bytes(package, " ")


def pml_bytes(name: str, song: str | None) -> bytes:
    """``NAME.pml``: the project file Choregraphe opens, listing the manifest, the behavior and the song."""
    package = ET.Element("Package", {"name": name, "format_version": PML_FORMAT_VERSION})
    ET.SubElement(package, "Manifest", {"src": MANIFEST_NAME})
    ET.SubElement(ET.SubElement(package, "BehaviorDescriptions"), "BehaviorDescription",
                  {"name": "behavior", "src": BEHAVIOR_DIR, "xar": XAR_NAME})
    ET.SubElement(package, "Dialogs")
    resources = ET.SubElement(package, "Resources")
    if song:
        ET.SubElement(resources, "File", {"name": Path(song).stem, "src": f"{BEHAVIOR_DIR}/{song}"})
    for tag in ("Topics", "IgnoredPaths"):
        ET.SubElement(package, tag)
    return _xml_bytes(package, "    ")


def _xml_bytes(root: ET.Element, indent: str) -> bytes:
    tree = ET.ElementTree(root)
    ET.indent(tree, space=indent)
    return (_DECLARATION + ET.tostring(root, encoding="unicode") + "\n").encode("utf-8")


# --- reading -------------------------------------------------------------------------------------
def read_project(path: Path, robot: Robot) -> Trajectory:
    """The motion NAO plays from the project's first behavior (its ``behavior.xar`` timeline).

    The metadata names the project (``format``) and, where the behavior folder holds the song the
    timeline plays, its absolute path (``song_path``), so ``choreo preview`` plays it.
    """
    xar, src = behavior_xar(path)
    keys, meta = choregraphe.read_choregraphe_keyframes(xar, robot)
    meta["format"] = FORMAT
    song = _song_in_project(Path(path), src, song_name(meta))
    if song is not None:
        meta["song_path"] = str(song.resolve())
    return keyframes_to_trajectory(keys, metadata=meta)


def _song_in_project(pml: Path, src: str, name: str | None) -> Path | None:
    """The song the timeline plays, if the behavior folder holds it (a name leading out of it: none)."""
    if not name:
        return None
    try:
        candidate = _inside(pml, f"{src}/{name}")
    except TrajectoryError:
        return None
    return candidate if candidate.is_file() else None


def robot_named_in(path: Path) -> str | None:
    """The robot the project's ``behavior.xar`` names in its choreo metadata (None without one)."""
    return robot_named_in_text(behavior_xar(path)[0])


def behavior_xar(path: Path) -> tuple[Path, str]:
    """The ``behavior.xar`` of the first behavior a ``.pml`` lists, and that behavior's folder (``src``)."""
    path = Path(path)
    root = _read_pml(path)
    for node in root.iter():
        if _local(node.tag) == "BehaviorDescription":
            src = node.get("src") or "."
            return _inside(path, f"{src}/{node.get('xar') or XAR_NAME}"), src
    raise TrajectoryError(f"{path} lists no behavior (BehaviorDescription); give a Choregraphe project with one")


def _read_pml(path: Path) -> ET.Element:
    data = read_bytes(path, "a Choregraphe project (.pml)", TrajectoryError, MAX_PML_BYTES)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise TrajectoryError(f"{path} is not an XML file: {exc}") from None
    if _local(root.tag) != "Package":
        raise TrajectoryError(f"{path} is not a Choregraphe project (its root is <{_local(root.tag)}>, not <Package>)")
    return root


def _inside(pml: Path, relative: str) -> Path:
    """``relative`` (as a .pml writes it) in the .pml's folder; refused if it leads anywhere outside it."""
    folder = pml.parent
    posix = PurePosixPath(relative.replace("\\", "/"))
    if posix.is_absolute() or PureWindowsPath(relative).anchor or ".." in posix.parts:
        raise TrajectoryError(f"{pml} names {relative!r}, outside its folder; choreo reads only the project's "
                              "own files")
    target = folder.joinpath(*posix.parts)
    if not target.resolve().is_relative_to(folder.resolve()):
        raise TrajectoryError(f"{pml} names {relative!r}, a link out of its folder; choreo reads only the "
                              "project's own files")
    return target


def _local(tag: Any) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""
