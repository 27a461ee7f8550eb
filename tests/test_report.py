"""The HTML pages (issue 26): a real short dance on NAO and an evaluation, parsed, then opened in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from choreo.cli.main import main
from choreo.dance.page import write_dance_page
from choreo.dance.pipeline import dance_ensemble, make_dance
from choreo.errors import OutputExistsError
from choreo.model.checkpoint import ModelCheckpoint, default_checkpoint, load_model
from choreo.model.generator import Generator, GeneratorConfig
from choreo.report.html import INLINE_VIDEO_MAX_BYTES, video_block
from choreo.training.evaluation_page import write_evaluation_page
from choreo.training.report import write_metrics_log

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class _Page(HTMLParser):
    """What a page holds: tables' header cells, images, videos, every src/href, the visible text."""

    def __init__(self) -> None:
        super().__init__()
        self.headers, self.images, self.videos, self.links, self.text = [], [], [], [], []
        self.tables, self._in_th = 0, False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.links += [v for k, v in attrs.items() if k in ("src", "href") and v]
        self.tables += tag == "table"
        self._in_th = tag == "th"
        if tag == "img":
            self.images.append(attrs)
        if tag == "video":
            self.videos.append(attrs)

    def handle_endtag(self, tag):
        self._in_th = self._in_th and tag != "th"

    def handle_data(self, data):
        if self._in_th:
            self.headers.append(data)
        self.text.append(data)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _self_contained(page: _Page, source: str) -> None:
    """No resource from the network: every image is a data: URI, nothing names http(s)."""
    assert all(i["src"].startswith("data:image/png;base64,") for i in page.images)
    assert not [link for link in page.links if link.startswith(("http:", "https:", "//"))]
    assert "http://" not in source and "https://" not in source
    assert "<script" not in source and "<link" not in source


def _chromium(page: Path, out: Path) -> tuple[np.ndarray, str]:
    """The page opened in headless Chromium: its screenshot (H, W, 3) and the DOM it built."""
    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,2000"]
    url = page.resolve().as_uri()
    subprocess.run([*args, f"--screenshot={out}", url], check=True, capture_output=True, timeout=120)
    dom = subprocess.run([*args, "--dump-dom", url], check=True, capture_output=True, text=True, timeout=120).stdout
    from PIL import Image

    return np.asarray(Image.open(out).convert("RGB")), dom


def _shows_the_page(shot: np.ndarray, dom: str, header: str, title: str) -> None:
    assert shot.shape[0] >= 1000 and shot.shape[1] == 1200
    assert shot.std() > 20  # not a blank page: text, plots, tables
    rows = shot.reshape(shot.shape[0], -1).std(axis=1)
    assert (rows > 5).mean() > 0.3  # drawn down the page, not one line
    assert f"<title>{title}</title>" in dom and header in dom and "<table>" in dom


needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (Debian: apt-get install chromium; "
                                                              ".ci/system-packages.txt)")


# --- a dance -------------------------------------------------------------------------------------
def _short_song(path: Path) -> Path:
    """5 s: a hum with a click every 0.5 s (120 BPM), for the beats."""
    sr = 22050
    t = np.arange(5 * sr) / sr
    y = 0.1 * np.sin(2 * np.pi * 220 * t)
    for beat in np.arange(0.25, 5.0, 0.5):
        k = (t >= beat) & (t < beat + 0.05)
        y[k] += 0.8 * np.sin(2 * np.pi * 1000 * t[k]) * np.exp(-(t[k] - beat) * 60)
    sf.write(path, y.astype(np.float32), sr)
    return path


def _calm_checkpoint(robot, folder: Path) -> Path:
    """An untrained G near the stand pose: a real, cheap dance (as tests/test_dance.py makes one)."""
    torch.manual_seed(0)
    config = GeneratorConfig(joints=robot.dof, channels=16)
    g = Generator(config, robot.lower, robot.upper, init_pose=robot.stand_pose)
    ModelCheckpoint(robot=robot.name, joint_names=robot.joint_names, lower=robot.lower, upper=robot.upper,
                    stand_pose=robot.stand_pose, velocity_limit=robot.velocity_limit, feature_mean=np.zeros(18),
                    feature_std=np.ones(18), generator_config=config.to_dict(),
                    generators={"dancehat": g.state_dict(), "g_only": g.state_dict()}).save(folder / "model.pt")
    return folder / "model.pt"


@pytest.fixture(scope="module")
def short_dance(nao, tmp_path_factory):
    folder = tmp_path_factory.mktemp("dance")
    song = _short_song(folder / "song.wav")
    ckpt = _calm_checkpoint(nao, folder)
    run = make_dance(song, nao, folder / "show.json", checkpoint=ckpt)
    return folder, song, ckpt, run


def _renders() -> bool:
    from choreo.preview import gl

    try:
        gl.select_backend()
    except Exception:
        return False
    return True


def test_the_dance_page_holds_the_verdict_the_plots_and_the_stills(nao, short_dance, tmp_path):
    folder, song, _, run = short_dance
    page = write_dance_page(tmp_path / "show.html", nao, folder / "show.json", run=run)
    source = page.read_text(encoding="utf-8")
    parsed = _parse(page)
    _self_contained(parsed, source)
    assert parsed.tables == 1 and parsed.headers == ["robot model", "figures", "completion"]  # the ensemble
    text = " ".join(parsed.text)
    assert "song.wav on SoftBank NAO V6" in text and f"verified on {len(dance_ensemble(nao))} robot models" in text
    assert "Joint angles and beats" in text and "Fall margin" in text and "lowest margin" in text
    alts = [i["alt"] for i in parsed.images]
    assert "joint angles over time" in alts and "fall margin over time" in alts
    stills = [a for a in alts if a.startswith("the robot at")]
    if _renders():
        assert len(stills) == 4
    else:
        assert not stills and "no stills: rendering failed" in text
    assert "no beats drawn" not in text  # the song is beside the dance: its beats are drawn
    with pytest.raises(OutputExistsError, match="already exists"):
        write_dance_page(page, nao, folder / "show.json")


@pytest.mark.slow
@needs_chromium
def test_chromium_shows_the_dance_page(nao, short_dance, tmp_path):
    folder, *_ = short_dance
    page = write_dance_page(tmp_path / "show.html", nao, folder / "show.json")
    shot, dom = _chromium(page, tmp_path / "show.png")
    _shows_the_page(shot, dom, "robot model", "song.wav on SoftBank NAO V6")


def test_a_small_video_is_inlined_and_a_large_one_linked(tmp_path):
    small = tmp_path / "small.mp4"
    small.write_bytes(b"\x00" * 1000)
    assert video_block(small, tmp_path / "page.html").src.startswith("data:video/mp4;base64,")
    large = tmp_path / "media" / "large.mp4"
    large.parent.mkdir()
    with open(large, "wb") as f:
        f.truncate(INLINE_VIDEO_MAX_BYTES + 1)
    linked = video_block(large, tmp_path / "page.html")
    assert linked.src == "media/large.mp4" and "keep it beside the page" in linked.caption


def test_the_commands_check_the_page_before_any_work(short_dance, tmp_path, capsys):
    folder, song, ckpt, _ = short_dance
    out = tmp_path / "never.json"
    code = main(["dance", str(song), "--robot", "nao", "--export", str(out), "--checkpoint", str(ckpt),
                 "--report", str(tmp_path / "missing" / "show.html")])
    assert code == 2 and not out.exists()
    assert capsys.readouterr().err.strip().startswith("error: folder")
    assert main(["evaluate", "--robot", "nao", str(tmp_path), "--report", str(tmp_path / "missing" / "e.html")]) == 2
    (tmp_path / "taken.html").write_text("mine")
    assert main(["report", str(folder / "show.json"), "--robot", "nao", "-o", str(tmp_path / "taken.html")]) == 2
    assert (tmp_path / "taken.html").read_text() == "mine"
    assert main(["report", str(folder / "show.json"), "--robot", "nao", "-o", str(tmp_path / "p.txt")]) == 2
    capsys.readouterr()
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\x00" * 100)
    assert main(["report", str(folder / "show.json"), "--robot", "nao", "-o", str(tmp_path / "p.html"),
                 "--video", str(video), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["output"] == str(tmp_path / "p.html")
    assert len(_parse(tmp_path / "p.html").videos) == 1


def _title(source: str) -> str:
    (title,) = re.findall(r"<title>(.*?)</title>", source)
    return title


def test_choreo_dance_writes_its_page(short_dance, tmp_path, capsys):
    """``choreo dance ... --report show.html`` through the typer app: the dance, then its page beside it."""
    _, song, ckpt, _ = short_dance
    out, page = tmp_path / "show.json", tmp_path / "show.html"
    args = ["dance", str(song), "--robot", "nao", "--export", str(out), "--checkpoint", str(ckpt),
            "--report", str(page), "--json"]  # verified on the ensemble: the page's table
    assert main(args) == 0, capsys.readouterr().err
    report = json.loads(capsys.readouterr().out)
    assert report["output"] == str(out) and report["report"] == str(page) and out.is_file()
    source = page.read_text(encoding="utf-8")
    parsed = _parse(page)
    _self_contained(parsed, source)
    assert _title(source) == "song.wav on SoftBank NAO V6"
    assert parsed.tables == 1 and parsed.headers == ["robot model", "figures", "completion"]
    assert parsed.images and "joint angles over time" in [i["alt"] for i in parsed.images]
    assert "show.json" in " ".join(parsed.text)


# --- an evaluation -------------------------------------------------------------------------------
def _figures(completion: float) -> dict:
    return {"mse": 0.02, "completion_ratio": completion, "beat_alignment": 0.3, "motion_ratio": 0.8,
            "robust_completion": 0.9 * completion, "robust_complete": 0.5}


def _result(names: list[str]) -> dict:
    methods = {"direct": _figures(0.01), "g_only": _figures(1.0), "dancehat": _figures(0.95)}
    return {"robot": "nao", "dances": len(names), "methods": methods, "exported": _figures(0.9),
            "per_dance": [{"name": n, "methods": methods, "exported": _figures(0.9)} for n in names],
            "robust": {"copies": 4, "seed": 0, "ranges": {"friction": [0.7, 1.3]}}}


def test_the_evaluation_page_draws_the_training_curves_of_metrics_jsonl(nao, tmp_path):
    ckpt = load_model(_calm_checkpoint(nao, tmp_path), nao)
    history = [{"phase": "pretrain" if e < 5 else "adversarial", "epoch": e, "mse": 0.1 / e,
                "bce": None if e < 5 else 0.7, "stable": e > 7} for e in range(1, 11)]
    write_metrics_log(tmp_path / "metrics.jsonl", history)
    page = write_evaluation_page(tmp_path / "eval.html", ckpt, _result(["A", "B"]))
    parsed = _parse(page)
    _self_contained(parsed, page.read_text(encoding="utf-8"))
    assert {"MSE (rad²)", "completion", "robust completion", "robust complete"} <= set(parsed.headers)
    assert [i["alt"] for i in parsed.images] == ["completion per dance", "robust completion per dance", "training curves"]
    assert "from metrics.jsonl beside the model" in " ".join(parsed.text)


@pytest.fixture(scope="module")
def evaluated(nao, shared):
    """Table II and the ablation of the shipped NAO model on 4 s of one training dance (a few seconds)."""
    from choreo.training.ablation import ablation
    from choreo.training.data import load_many
    from choreo.training.evaluate import evaluate

    clip = load_many([shared / "reference" / "dance" / "tang2018" / "DANCE_C_4"], nao)[0].crop(10.0, 4.0)
    model = load_model(default_checkpoint("nao"), nao)
    return model, evaluate(nao, [clip], model, nthread=2, robust=2), ablation(nao, [clip], model, ("none", "all"), nthread=2)


def test_the_evaluation_page_of_the_shipped_model(evaluated, tmp_path):
    model, result, ablation = evaluated
    page = write_evaluation_page(tmp_path / "eval.html", model, result)
    parsed = _parse(page)
    _self_contained(parsed, page.read_text(encoding="utf-8"))
    text = " ".join(parsed.text)
    assert parsed.tables == 1 and "robust completion" in parsed.headers
    for label in ("Direct", "G-only", "DanceHAT", "DanceHAT, exported", "average", "Robustness: 2 perturbed robots"):
        assert label in text
    assert "its training.png" in text  # the shipped checkpoint keeps no metrics.jsonl, only its plot
    stages = write_evaluation_page(tmp_path / "stages.html", model, ablation=ablation)
    parsed = _parse(stages)
    assert parsed.headers[0] == "stages" and "none" in parsed.text and "all" in parsed.text
    assert "completion per dance and stage level" in [i["alt"] for i in parsed.images]


@pytest.fixture(scope="module")
def tang_cut(shared, tmp_path_factory) -> Path:
    """A sequence folder: the first 4 s (100 frames at 25 fps) of the shared DANCE_C_2 with a 5 s click song."""
    source = shared / "reference" / "dance" / "tang2018" / "DANCE_C_2"
    if not source.is_dir():
        pytest.skip(f"{source} not in the shared data")
    data = json.loads((source / "skeletons.json").read_text())
    folder = tmp_path_factory.mktemp("tang") / "DANCE_T_1"
    folder.mkdir()
    (folder / "skeletons.json").write_text(json.dumps(
        {"length": 100, "center": data["center"][:100], "skeletons": data["skeletons"][:100]}))
    (folder / "config.json").write_text(json.dumps({"start_position": 0, "end_position": 100}))
    _short_song(folder / "audio.wav")
    return folder


def test_choreo_evaluate_writes_its_page(nao, tang_cut, tmp_path, capsys):
    """``choreo evaluate ... --report eval.html`` through the typer app, on one 4 s dance with a calm model."""
    ckpt = _calm_checkpoint(nao, tmp_path)
    page = tmp_path / "eval.html"
    args = ["evaluate", "--robot", "nao", str(tang_cut), "--checkpoint", str(ckpt), "--threads", "2",
            "--report", str(page), "--json"]
    assert main(args) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert [d["name"] for d in result["per_dance"]] == ["DANCE_T_1"]
    source = page.read_text(encoding="utf-8")
    parsed = _parse(page)
    _self_contained(parsed, source)
    assert _title(source) == "nao: Table II" and parsed.tables == 1
    assert {"MSE (rad²)", "completion"} <= set(parsed.headers)
    assert "completion per dance" in [i["alt"] for i in parsed.images]
    text = " ".join(parsed.text)
    assert "DANCE_T_1" in text and "DanceHAT, exported" in text
    assert main(args) == 2  # the page is there: no overwrite without --force, before any work
    assert capsys.readouterr().err.strip().startswith("error:")


@pytest.mark.slow
@needs_chromium
def test_chromium_shows_the_evaluation_page(evaluated, tmp_path):
    model, result, _ = evaluated
    page = write_evaluation_page(tmp_path / "eval.html", model, result)
    shot, dom = _chromium(page, tmp_path / "eval.png")
    _shows_the_page(shot, dom, "beat alignment", "nao: Table II")
