"""The HTML page of an evaluation (``choreo evaluate --report``), from the results ``choreo evaluate`` prints.

- Table II (:func:`choreo.training.evaluate.evaluate`): each dance x method (Direct, G-only, DanceHAT,
  DanceHAT as exported) with the MSE (rad²), the completion ratio, the beat alignment and the motion
  ratio, and their averages; the robustness columns when it was measured (``--robust N``);
- the completion ratio of each dance as bars, one per method (and on the perturbed copies);
- or, for ``--stages``, the stages' ablation (:func:`choreo.training.ablation.ablation`) instead;
- the checkpoint's training: its summary, the curves of ``metrics.jsonl`` beside ``model.pt`` (else the
  ``training.png`` beside it), or a note that neither is there (the shipped checkpoints keep only the plot).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import choreo
from choreo.errors import ChoreoError
from choreo.fileio import write_text_atomic
from choreo.inputs import read_bytes
from choreo.model.checkpoint import ModelCheckpoint
from choreo.report import figures
from choreo.report.html import Facts, Image, Note, Section, Table, check_page_path, render_page
from choreo.training.ablation import GENERATORS
from choreo.training.evaluate import METHODS
from choreo.training.report import read_metrics_log, training_figure
from choreo.training.state import METRICS_FILE, PLOT_FILE

LABELS = {"direct": "Direct", "g_only": "G-only", "dancehat": "DanceHAT", "exported": "DanceHAT, exported"}
TABLE_II_COLUMNS = ("dance", "method", "MSE (rad²)", "completion", "beat alignment", "motion ratio")
ROBUST_COLUMNS = ("robust completion", "robust complete")
MAX_PLOT_BYTES = 32 << 20
"""Largest training.png (bytes) put on a page."""


def _num(value: float | None, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _pct(ratio: float | None, spec: str = ".1f") -> str:
    return "-" if ratio is None or math.isnan(ratio) else f"{format(100 * ratio, spec)} %"


def _cells(s: dict[str, Any], robust: bool) -> tuple[str, ...]:
    cells = (_num(s["mse"], ".4f"), _pct(s["completion_ratio"], ".2f"), _num(s["beat_alignment"], ".3f"),
             _num(s["motion_ratio"], ".2f"))
    return cells + ((_pct(s.get("robust_completion")), _pct(s.get("robust_complete"), ".0f")) if robust else ())


def _shown(result: dict[str, Any]) -> tuple[str, ...]:
    return (*METHODS, "exported") if "exported" in result else METHODS


def table_ii(result: dict[str, Any]) -> Table:
    """Table II of an :func:`~choreo.training.evaluate.evaluate` result: a group of rows per dance, then the averages."""
    robust = "robust" in result
    shown = _shown(result)
    rows = []
    named = [(r["name"], {**r["methods"], **({"exported": r["exported"]} if "exported" in r else {})})
             for r in result["per_dance"]]
    named.append(("average", {**result["methods"], **({"exported": result["exported"]} if "exported" in result else {})}))
    for name, methods in named:
        rows += [(name if k == 0 else "", LABELS[m], *_cells(methods[m], robust)) for k, m in enumerate(shown)]
    columns = TABLE_II_COLUMNS + (ROBUST_COLUMNS if robust else ())
    return Table(columns, tuple(rows), group=len(shown),
                 caption="MSE to the retargeted human dance p^H; completion t_f / T in MuJoCo; DanceHAT, exported: "
                         "the dance as 'choreo dance' writes it (inside the joint, velocity and acceleration limits)")


def _bars(result: dict[str, Any], key: str, title: str) -> bytes:
    names = [r["name"] for r in result["per_dance"]]
    series = {LABELS[m]: [(r["exported"] if m == "exported" else r["methods"][m]).get(key) for r in result["per_dance"]]
              for m in _shown(result)}
    return figures.completion_bars(names, series, title)


def _table_sections(result: dict[str, Any]) -> list[Section]:
    sections = [Section("Table II", [table_ii(result)]),
                Section("Completion per dance", [Image(_bars(result, "completion_ratio", "completion ratio per dance"),
                                                       "each dance's completion ratio, one bar per method",
                                                       alt="completion per dance")])]
    if "robust" in result:
        robust = result["robust"]
        ranges = tuple((name, f"{lo:g} to {hi:g}") for name, (lo, hi) in robust["ranges"].items())
        sections.append(Section(f"Robustness: {robust['copies']} perturbed robots (seed {robust['seed']})", [
            Facts(ranges),
            Image(_bars(result, "robust_completion", "mean completion on the perturbed robots"),
                  "each dance's mean completion ratio over the perturbed copies of the robot",
                  alt="robust completion per dance")]))
    return sections


def ablation_table(ablation: dict[str, Any]) -> Table:
    """The stages' ablation: a group of rows (G-only, DanceHAT) per level."""
    rows = []
    for level, row in ablation["levels"].items():
        rows += [(level if k == 0 else "", LABELS[which], *_cells(row[which], False)) for k, which in enumerate(GENERATORS)]
    return Table(("stages",) + TABLE_II_COLUMNS[1:], tuple(rows), group=len(GENERATORS),
                 caption="G-only and DanceHAT with the model-based stages added one at a time (docs/training.md, "
                         "The stages' ablation)")


def _ablation_sections(ablation: dict[str, Any]) -> list[Section]:
    names = [r["name"] for r in ablation["per_dance"]]
    series = {level: [r[level]["dancehat"]["completion_ratio"] for r in ablation["per_dance"]] for level in ablation["levels"]}
    png = figures.completion_bars(names, series, "DanceHAT's completion ratio at each stage level")
    return [Section("The stages' ablation", [ablation_table(ablation)]),
            Section("Completion per dance and level", [Image(png, "DanceHAT's completion ratio, one bar per level",
                                                             alt="completion per dance and stage level")])]


def _summary_value(key: str, value: Any) -> str:
    if key.endswith("ratio"):
        return _pct(value)
    return str(round(value, 4)) if isinstance(value, float) else str(value)


def _training(model: ModelCheckpoint) -> Section:
    summary = model.summary or {}
    keys = (("pretrain_epochs", "pre-training epochs"), ("adversarial_epochs", "adversarial epochs"),
            ("stable_epochs", "stable epochs"), ("dancehat_epoch", "DanceHAT model's epoch"),
            ("dancehat_mse", "its MSE (rad²)"), ("dancehat_completion_ratio", "its completion"),
            ("elapsed_s", "training time (s)"))
    facts = [(label, _summary_value(k, summary[k])) for k, label in keys if summary.get(k) is not None]
    blocks: list = [Facts(tuple(facts))] if facts else [Note("the checkpoint holds no training summary")]
    folder = model.path.parent if model.path is not None else None
    metrics = folder / METRICS_FILE if folder else None
    if metrics is not None and metrics.is_file():
        history = read_metrics_log(metrics)
        if history:
            png = figures.to_png(training_figure(history, f"DanceHAT training, {model.robot}"))
            blocks.append(Image(png, f"from {METRICS_FILE} beside the model", alt="training curves"))
            return Section("Training", blocks)
    plot = folder / PLOT_FILE if folder else None
    if plot is not None and plot.is_file():
        blocks.append(Note(f"no {METRICS_FILE} beside the model: the curves below are its {PLOT_FILE}, as drawn "
                           "when it was trained"))
        blocks.append(Image(read_bytes(plot, "a PNG", ChoreoError, MAX_PLOT_BYTES), PLOT_FILE, alt="training curves"))
    else:
        blocks.append(Note(f"no training curves: neither {METRICS_FILE} nor {PLOT_FILE} is beside the model", warning=True))
    return Section("Training", blocks)


def evaluation_page(model: ModelCheckpoint, result: dict[str, Any] | None = None,
                    ablation: dict[str, Any] | None = None) -> str:
    """The page's HTML: Table II from ``result`` (``evaluate``'s) or the ablation from ``ablation``, and ``model``'s training."""
    which = result if result is not None else ablation
    if which is None:
        raise ValueError("evaluation_page needs an evaluation result or an ablation")
    facts = [("robot", model.robot), ("checkpoint", model.path.name if model.path else "-"),
             ("folder", model.path.parent.name if model.path else "-"), ("dances", str(len(which["per_dance"])))]
    if result is not None and "robust" in result:
        facts.append(("perturbed robots", f"{result['robust']['copies']} (seed {result['robust']['seed']})"))
    sections = [Section("The evaluation", [Facts(tuple(facts))])]
    sections += _table_sections(result) if result is not None else _ablation_sections(ablation)
    sections.append(_training(model))
    title = f"{model.robot}: " + ("Table II" if result is not None else "the stages' ablation")
    n = len(which["per_dance"])
    return render_page(title, sections, subtitle=f"{n} dance{'' if n == 1 else 's'}, checkpoint "
                       f"{model.path.parent.name + '/' + model.path.name if model.path else '-'}",
                       footer=f"choreo {choreo.__version__}; made offline, no network needed to view it")


def write_evaluation_page(page: Path, model: ModelCheckpoint, result: dict[str, Any] | None = None,
                          ablation: dict[str, Any] | None = None, force: bool = False) -> Path:
    """Write :func:`evaluation_page` to ``page`` atomically (checked as :func:`~choreo.report.html.check_page_path`)."""
    check_page_path(page, force)
    write_text_atomic(Path(page), evaluation_page(model, result, ablation), force=force)
    return Path(page)
