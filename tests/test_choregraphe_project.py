"""The Choregraphe project export (``.pml``): the layout real projects have, the song copied in, read back.

The written ``.pml``, ``manifest.xml`` and ``behavior.xar`` are parsed with ``xml.etree`` (not with
choreo's reader) and checked against the structure of public Choregraphe projects
(docs/export-formats.md 4b), the timeline's keys (frames, degrees) against the export plan. Then:
``choreo dance --export x.pml`` and ``choreo simulate x.pml`` on the command line, no overwrite without
``--force``, a song that is a link or a FIFO refused, and a ``.pml`` that names a file outside its folder
refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from test_dance import _checkpoint

from choreo.cli.main import main
from choreo.errors import AudioError, ExportError, OutputExistsError, TrajectoryError
from choreo.export import plan_export, read_dance, write_dance
from choreo.export.base import find_song
from choreo.motion.safety import make_safe
from choreo.motion.trajectory import Trajectory

NS = "{http://www.ald.softbankrobotics.com/schema/choregraphe/project.xsd}"
UUID = re.compile(r"[_\-a-z0-9]{1,50}\Z")  # what qipkg's manifest validator accepts


def dance(robot, seconds: float = 2.0) -> Trajectory:
    t = np.arange(int(seconds * 100))[:, None] / 100.0
    return make_safe(robot, robot.stand_pose + 0.2 * np.sin(2 * np.pi * 0.5 * t + np.arange(robot.dof)))


def song_file(folder: Path, name: str = "song.wav", seconds: float = 4.0) -> Path:
    """A real audio file: clicks at 120 bpm over a quiet tone (loud and long enough for the features)."""
    sr = 22_050
    t = np.arange(int(seconds * sr)) / sr
    y = 0.1 * np.sin(2 * np.pi * 220 * t) + 0.6 * (np.mod(t, 0.5) < 0.02) * np.sin(2 * np.pi * 1000 * t)
    path = folder / name
    sf.write(path, y.astype(np.float32), sr)
    return path


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def files_under(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


def check_project(robot, pml: Path, song: Path | None) -> ET.Element:
    """Check the project's three XML files as the public projects lay them out; the xar's root."""
    folder = pml.parent
    package = ET.parse(pml).getroot()
    assert package.tag == "Package" and package.get("name") == folder.name and package.get("format_version")
    assert [c.tag for c in package] == ["Manifest", "BehaviorDescriptions", "Dialogs", "Resources", "Topics",
                                        "IgnoredPaths"]
    assert (folder / package.find("Manifest").get("src")).is_file()
    (behavior,) = package.find("BehaviorDescriptions")
    assert behavior.tag == "BehaviorDescription" and behavior.get("name") == "behavior"
    xar = folder / behavior.get("src") / behavior.get("xar")
    assert xar.is_file() and xar.name == "behavior.xar"
    resources = package.find("Resources").findall("File")
    manifest = ET.parse(folder / "manifest.xml").getroot()
    assert manifest.tag == "package" and UUID.match(manifest.get("uuid")) and manifest.get("version") == "1.0.0"
    assert manifest.find("names/name[@lang='en_US']").text == folder.name
    assert manifest.find("supportedLanguages/language").text == "en_US"
    assert manifest.find("descriptions/description[@lang='en_US']").text
    (content,) = manifest.find("contents")
    assert content.tag == "behaviorContent" and content.get("path") == behavior.get("src")
    assert content.find("nature").text == "interactive" and content.find("permissions") is not None
    assert manifest.find("requirements/robotRequirement").get("model") == "NAO"
    assert manifest.find("requirements/naoqiRequirement").get("minVersion")
    root = ET.parse(xar).getroot()
    assert root.tag == NS + "ChoregrapheProject" and root.get("xar_version") == "3"
    (timeline,) = [t for t in root.iter(NS + "Timeline") if t.find(NS + "ActuatorList") is not None]
    assert timeline.get("fps") == "25" and timeline.get("start_frame") == "1"
    curves = {c.get("actuator"): c for c in timeline.iter(NS + "ActuatorCurve")}
    assert set(curves) == set(robot.joint_names) | {c.name for c in robot.config.coupled}  # NAO's actuators
    frames = [int(k.get("frame")) for c in curves.values() for k in c.findall(NS + "Key")]
    assert min(frames) >= 2 and max(frames) <= int(timeline.get("end_frame"))
    sounds = [b for b in root.iter(NS + "Box") if b.get("name") == "Play Sound"]
    if song is None:
        assert not resources and not sounds and files_under(folder / behavior.get("src")) == {"behavior.xar"}
        return root
    (resource,) = resources
    assert resource.get("src") == f"{behavior.get('src')}/{song.name}" and resource.get("name") == song.stem
    assert (folder / resource.get("src")).read_bytes() == song.read_bytes()  # the song, byte for byte
    (sound,) = sounds
    value = {p.get("name"): p.get("value") for p in sound.iter(NS + "Parameter")}["File name"]
    assert (xar.parent / value.lstrip("/")).read_bytes() == song.read_bytes()  # relative to the behavior
    return root


def check_keys(robot, xar: Path, plan) -> None:
    """The timeline's ``Key`` elements, parsed with xml.etree, against the plan's keys: a key at time t s is
    at frame round(25 t) + 1 (start_frame 1, 25 fps), its value in degrees (rounded to 1e-4); a coupled
    joint (NAO RHipYawPitch) holds its source's keys through its multiplier and offset."""
    root = ET.parse(xar).getroot()
    (timeline,) = [t for t in root.iter(NS + "Timeline") if t.find(NS + "ActuatorList") is not None]
    curves = {c.get("actuator"): c.findall(NS + "Key") for c in timeline.iter(NS + "ActuatorCurve")}
    keys = plan.keyframes
    assert list(keys.joint_names) == list(robot.joint_names)
    sources = {name: (name, 1.0, 0.0) for name in robot.joint_names}
    sources.update({c.name: (c.source, c.multiplier, c.offset) for c in robot.config.coupled})
    assert set(curves) == set(sources)
    for name, (source, multiplier, offset) in sources.items():
        j = robot.joint_names.index(source)
        frames = [int(k.get("frame")) for k in curves[name]]
        degrees = np.array([float(k.get("value")) for k in curves[name]])
        assert frames == [round(t * 25) + 1 for t in keys.times[j]], name
        assert np.allclose(degrees, np.degrees(multiplier * keys.angles[j] + offset), atol=6e-5, rtol=0), name


# --- the library ------------------------------------------------------------------------------------
def test_a_project_holds_the_timeline_and_the_song_and_reads_back(nao, tmp_path):
    song = song_file(tmp_path)
    plan = plan_export(nao, dance(nao), "choregraphe-project")
    meta = {"seed": 3, "song_file": song.name, "song_sha256": sha256(song)}
    (tmp_path / "a").mkdir()
    result = write_dance(tmp_path / "a" / "show.pml", nao, plan, metadata=meta, audio=song)
    folder = tmp_path / "a" / "show"
    assert result.path == folder / "show.pml" and result.format == "choregraphe-project"
    assert files_under(tmp_path / "a") == {"show", "show/show.pml", "show/manifest.xml", "show/behavior_1",
                                           "show/behavior_1/behavior.xar", "show/behavior_1/song.wav"}
    assert set(result.extra_paths) == {folder / "manifest.xml", folder / "behavior_1" / "behavior.xar",
                                       folder / "behavior_1" / "song.wav"}
    check_project(nao, result.path, song)
    xar_path = folder / "behavior_1" / "behavior.xar"
    check_keys(nao, xar_path, plan)
    wrong = tmp_path / "wrong.xar"  # the check sees one key off by 0.01 degree
    wrong.write_text(re.sub(r'(<Key frame="\d+" value=")(-?[\d.]+)"',
                            lambda m: f'{m[1]}{float(m[2]) + 0.01:g}"', xar_path.read_text(), count=1))
    with pytest.raises(AssertionError):
        check_keys(nao, wrong, plan)
    # read back by the path asked for and by the .pml: the motion of the timeline, and of a bare .xar
    bare = write_dance(tmp_path / "bare.xar", nao, plan_export(nao, dance(nao), "choregraphe"), metadata=meta)
    xar = read_dance(folder / "behavior_1" / "behavior.xar", nao)
    for back in (read_dance(tmp_path / "a" / "show.pml", nao), read_dance(result.path)):
        assert np.array_equal(back.times, xar.times) and np.array_equal(back.angles, xar.angles)
        assert np.max(np.abs(back.angles - read_dance(bare.path, nao).angles)) == 0
        assert np.max(np.abs(back.angles - plan.played.angles)) < 1e-9
        assert back.metadata["format"] == "choregraphe-project" and back.metadata["seed"] == 3
        assert back.metadata["song_sha256"] == sha256(song)
        assert Path(back.metadata["song_path"]) == (folder / "behavior_1" / "song.wav").resolve()
        assert find_song(back.metadata) == (Path(back.metadata["song_path"]), None)  # choreo preview plays it
    # the same dance exports to the same bytes (the uuid comes from the timeline)
    (tmp_path / "b").mkdir()
    again = write_dance(tmp_path / "b" / "show.pml", nao, plan, metadata=meta, audio=song)
    for name in files_under(folder):
        if (folder / name).is_file():
            assert (folder / name).read_bytes() == (again.path.parent / name).read_bytes(), name


def test_a_project_without_a_song_is_valid(nao, tmp_path):
    result = write_dance(tmp_path / "plain.pml", nao, dance(nao), metadata={"song_file": "elsewhere.mp3"})
    assert result.path == tmp_path / "plain" / "plain.pml"
    check_project(nao, result.path, None)
    check_keys(nao, result.path.parent / "behavior_1" / "behavior.xar", result.plan)
    back = read_dance(tmp_path / "plain.pml", nao)
    assert back.metadata["song_file"] == "elsewhere.mp3" and "song_path" not in back.metadata


def test_never_overwritten_without_force_and_only_a_project_is_replaced(nao, tmp_path):
    first = write_dance(tmp_path / "show.pml", nao, dance(nao, 2.0))
    before = {p: p.read_bytes() for p in first.path.parent.rglob("*") if p.is_file()}
    with pytest.raises(OutputExistsError, match="--force"):
        write_dance(tmp_path / "show.pml", nao, dance(nao, 3.0))
    assert {p: p.read_bytes() for p in first.path.parent.rglob("*") if p.is_file()} == before
    forced = write_dance(tmp_path / "show.pml", nao, dance(nao, 3.0), force=True)
    assert forced.path == first.path and forced.path.read_bytes() == before[first.path]  # same name, same .pml
    assert read_dance(forced.path, nao).duration_s == pytest.approx(forced.played.duration_s)  # the new dance
    assert forced.played.duration_s > first.played.duration_s + 0.5
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "cat.jpg").write_bytes(b"\xff\xd8 a cat")
    with pytest.raises(ExportError, match="not a Choregraphe project"):
        write_dance(tmp_path / "photos.pml", nao, dance(nao), force=True)
    assert files_under(photos) == {"cat.jpg"}
    (tmp_path / "loose.pml").write_text("keep me")  # a file where the project is asked for
    with pytest.raises(OutputExistsError, match="loose"):
        write_dance(tmp_path / "loose.pml", nao, dance(nao), force=True)
    assert (tmp_path / "loose.pml").read_text() == "keep me" and not (tmp_path / "loose").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_only_the_song_file_itself_is_copied(nao, tmp_path):
    song = song_file(tmp_path)
    link = tmp_path / "link.wav"
    link.symlink_to(song)
    fifo = tmp_path / "pipe.wav"
    os.mkfifo(fifo)
    cases = ((link, "symbolic link"), (fifo, "FIFO"), (tmp_path, "not a regular file"),
             (tmp_path / "none.wav", "cannot read"))
    for audio, needle in cases:
        with pytest.raises(AudioError, match=needle):
            write_dance(tmp_path / "show.pml", nao, dance(nao), audio=audio)
    with pytest.raises(AudioError, match="not the dance's song"):  # other bytes than the song the dance records
        write_dance(tmp_path / "show.pml", nao, dance(nao), metadata={"song_sha256": "ab" * 32}, audio=song)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.wav", "pipe.wav", "song.wav"]


# --- hostile projects ---------------------------------------------------------------------------------
def _pml(folder: Path, src: str, xar: str = "behavior.xar", name: str = "evil") -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / f"{name}.pml"
    path.write_text(f'<?xml version="1.0" encoding="UTF-8" ?>\n<Package name="{name}" format_version="5">'
                    f'<BehaviorDescriptions><BehaviorDescription name="behavior" src="{src}" xar="{xar}" />'
                    "</BehaviorDescriptions></Package>\n")
    return path


def test_a_project_naming_files_outside_its_folder_is_refused(nao, tmp_path):
    (tmp_path / "outside").mkdir()
    outside = write_dance(tmp_path / "outside" / "behavior.xar", nao, dance(nao))  # a valid dance, not the project's
    project = tmp_path / "project"
    (project / "inner").mkdir(parents=True)
    (project / "inner" / "out").symlink_to(outside.path.parent)
    cases = [("../outside", "behavior.xar"), ("../../etc", "passwd"), ("behavior_1", "../../outside/behavior.xar"),
             ("/etc", "passwd"), ("C:\\Windows", "behavior.xar"), ("inner/out", "behavior.xar")]
    for i, (src, xar) in enumerate(cases):
        pml = _pml(project, src, xar, name=f"evil{i}")
        with pytest.raises(TrajectoryError, match="outside its folder|link out of its folder"):
            read_dance(pml, nao)
        with pytest.raises(TrajectoryError):
            read_dance(pml)  # nor for the robot's name
    broken = {"notxml.pml": "<Package", "other.pml": "<html><body/></html>", "empty.pml": "<Package name='x'/>"}
    for name, text in broken.items():
        (project / name).write_text(text)
        with pytest.raises(TrajectoryError, match="not an XML file|not a Choregraphe project|lists no behavior"):
            read_dance(project / name, nao)


# --- the command line -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def calm_checkpoint(nao, tmp_path_factory):
    return _checkpoint(nao, tmp_path_factory.mktemp("calm"), nao.stand_pose)


def test_choreo_dance_exports_a_project_and_simulate_reads_it(nao, calm_checkpoint, tmp_path, capsys):
    song = song_file(tmp_path, "my song.wav")
    out = tmp_path / "show.pml"
    args = ["dance", str(song), "--robot", "nao", "--export", str(out), "--checkpoint", str(calm_checkpoint),
            "--verify", "nominal"]
    assert main([*args, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    pml = tmp_path / "show" / "show.pml"
    assert report["output"] == str(pml) and report["format"] == "choregraphe-project" and report["verified"]
    check_project(nao, pml, song)
    xar = pml.parent / "behavior_1" / "behavior.xar"
    root = ET.parse(xar, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))).getroot()
    comment = next(n.text for n in root.iter() if n.tag is ET.Comment)
    assert json.loads(comment.strip()[len("choreo "):])["song_sha256"] == sha256(song) == report["song_sha256"]
    assert main(["simulate", str(out), "--robot", "nao", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["completion_ratio"] == 1.0
    before = pml.read_bytes()
    assert main(args) == 2  # no overwrite without --force: one error line, before any work
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--force" in err[0]
    assert pml.read_bytes() == before
    evil = _pml(tmp_path / "evil", "../show/behavior_1")
    assert main(["simulate", str(evil), "--robot", "nao"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error:") and "outside its folder" in err[-1] and "Traceback" not in "".join(err)
