"""The training's metrics log (JSON lines, one :class:`EpochRecord` an epoch) and its plot (MSE and
BCE curves, stable epochs shaded).

The plot follows the paper's Fig. 4-5: G's MSE loss and BCE loss per epoch, with the "stable
epochs" (every training dance completed in MuJoCo) shaded green. Pre-training epochs are shaded grey.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from choreo.fileio import atomic_path, write_text_atomic
from choreo.training import fall_prediction
from choreo.training.metrics import MOTION_RATIO_TARGET

if TYPE_CHECKING:
    from choreo.training.config import TrainConfig
    from choreo.training.state import Progress


@dataclass
class EpochRecord:
    """One line of the metrics log: an epoch's losses, D's fit, MuJoCo's completion ratios (0-1) and
    the loop's bookkeeping; ``elapsed_s`` and ``timing`` in s."""

    phase: str
    epoch: int
    mse: float
    elapsed_s: float
    bce: float | None = None
    stability_loss: float | None = None
    d_loss: float | None = None
    d_accuracy: float | None = None
    d_auc: float | None = None  # D's per-frame ROC AUC on the epoch's new windows, before it is fitted to them
    completion_ratio: float | None = None
    min_completion_ratio: float | None = None
    stable: bool = False
    stable_epochs: int = 0
    window_fall_rate: float | None = None
    leg_scale: float | None = None
    blend_share: float | None = None
    gate_legs: float | None = None
    gate_body: float | None = None
    completion: list[float] = field(default_factory=list)
    stability_song_completion: float | None = None
    timing: dict[str, float] = field(default_factory=dict)
    rolled_back: bool = False
    step_scale: float | None = None
    stability_boost: float | None = None
    motion_all: float | None = None  # the training dances' motion ratio (metrics.motion_parts): all joints,
    motion_legs: float | None = None  # ... the legs
    motion_rest: float | None = None  # ... the other joints
    upper_share: float | None = None  # the reaction limit's mean factor on the motion outside the legs

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def training_summary(progress: Progress, robot: str, dances: list[str], config: TrainConfig) -> dict[str, Any]:
    """What a training reached (``choreo train --json``, the model's ``summary``): epochs done, the
    G-only and DanceHAT models' MSE (rad^2) and completion ratio, the first stable epoch, times in s."""
    adv = [h for h in progress.history if h["phase"] == "adversarial"]
    pre = [h for h in progress.history if h["phase"] == "pretrain"]
    first_stable = next((h for h in adv if h["stable"]), None)
    best = next((h for h in adv if h["epoch"] == progress.best_epoch), None)
    return {
        "robot": robot, "dances": dances,
        "pretrain_epochs": progress.pretrain_done, "adversarial_epochs": progress.adversarial_done,
        "stable_epochs": progress.stable_epochs,
        "g_only_mse": pre[-1]["mse"] if pre else None,
        "dancehat_epoch": progress.best_epoch, "base_fraction": progress.base_fraction,
        "leg_gate_start": progress.leg_gate_start, "body_gate_start": progress.body_gate_start,
        "dancehat_mse": best["mse"] if best else None,
        "dancehat_completion_ratio": best["completion_ratio"] if best else None,
        "dancehat_stable": bool(best["stable"]) if best else False,
        "dancehat_motion_ratio": best.get("motion_all") if best else None,
        "first_stable_epoch": first_stable["epoch"] if first_stable else None,
        "first_stable_elapsed_s": first_stable["elapsed_s"] if first_stable else None,
        "elapsed_s": round(progress.elapsed_s, 3),
        "body_share": progress.body_share, "leg_margin": progress.leg_margin, "start_note": progress.start_note,
        "limit_reaction": progress.limit_reaction, "stop_reason": progress.stop_reason, "verdict": verdict(progress, best),
        "motion_note": motion_note(best, progress.leg_gate_start),
        "fall_prediction": fall_prediction_summary(progress.d_histograms),
        "config": config.to_dict(),
    }


def verdict(progress: Progress, best: dict[str, Any] | None) -> str:
    """One line on whether the training reached a stable epoch and, if not, what was measured: the
    best epoch's completion and what fell when the start was searched ('' while pre-training)."""
    if best is None:
        return ""
    if best["stable"]:
        limited = f"; {progress.start_note}" if progress.start_note else ""
        return f"stable: {progress.stable_epochs} stable epochs{limited}"
    fallen = sum(c < 1.0 for c in best.get("completion", []))
    line = (f"no stable epoch in {progress.adversarial_done} adversarial epochs: at best {fallen} of "
            f"{len(best.get('completion', []))} dances still fall (mean completion "
            f"{100 * best['completion_ratio']:.1f} %, the lowest {100 * best['min_completion_ratio']:.1f} %)")
    return line + (f"; the start search: {progress.start_note}" if progress.start_note else "")


def motion_note(best: dict[str, Any] | None, leg_gate_start: float | None) -> str:
    """Where the kept model's dances keep less motion than :data:`~choreo.training.metrics.MOTION_RATIO_TARGET`
    of the dancer's, what was measured on them: the legs' and the rest's ratios, G's leg gate and
    the reaction limit's factor ('' where the target is met or nothing was measured)."""
    ratio = None if best is None else best.get("motion_all")
    if ratio is None or not ratio < MOTION_RATIO_TARGET:
        return ""
    gate = best.get("gate_legs")
    start = "" if leg_gate_start is None else f"; it started at {leg_gate_start:.2f}, where wider starts fell"
    legs = "legs -" if best.get("motion_legs") is None else f"legs {best['motion_legs']:.2f}"
    legs += "" if gate is None or math.isnan(gate) else f" (G's leg gate {gate:.2f}{start})"
    share = best.get("upper_share")
    held = "" if share is None or share >= 1.0 else (f" (the reaction limit kept a factor of {share:.2f} of it on "
                                                    "average, where the planted feet cannot give the floor "
                                                    "reaction it asks for)")
    return (f"motion ratio {ratio:.2f} of the dancer's, below the target {MOTION_RATIO_TARGET}: {legs}, "
            f"the rest {'-' if best.get('motion_rest') is None else format(best['motion_rest'], '.2f')}{held}")


def write_metrics_log(path: Path, history: list[dict[str, Any]]) -> None:
    """One JSON object per epoch, rewritten atomically from the full history (replaces ``path``)."""
    write_text_atomic(Path(path), "".join(json.dumps(h, sort_keys=True) + "\n" for h in history), force=True)


def read_metrics_log(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]


def _spans(epochs: list[int], flags: list[bool]) -> list[tuple[float, float]]:
    """Contiguous runs of flagged epochs as (start, end) x-ranges."""
    spans: list[tuple[float, float]] = []
    start: int | None = None
    for k, (e, f) in enumerate(zip(epochs, flags)):
        if f and start is None:
            start = e
        if not f and start is not None:
            spans.append((start - 0.5, epochs[k - 1] + 0.5))
            start = None
    if start is not None:
        spans.append((start - 0.5, epochs[-1] + 0.5))
    return spans


def fall_prediction_summary(histograms: list[list[list[int]]]) -> dict[str, Any] | None:
    """D as a fall predictor on the pooled held-out ``histograms`` (one an epoch, the last ones): its
    per-frame ROC AUC, the frames and the share of them fallen, the epochs pooled and the reliability
    table (:mod:`choreo.training.fall_prediction`); None before the adversarial phase."""
    if not histograms:
        return None
    pooled = np.sum(np.asarray(histograms, dtype=np.int64), axis=0)
    frames = int(pooled.sum())
    auc = fall_prediction.auc_from_histogram(pooled)
    return {"auc": None if math.isnan(auc) else round(auc, 4), "frames": frames,
            "fallen_share": round(float(pooled[1].sum()) / max(frames, 1), 4), "epochs": len(histograms),
            "reliability": fall_prediction.reliability(pooled)}


def write_reliability_plot(path: Path, histograms: list[list[list[int]]], title: str = "D's fall prediction") -> None:
    """A PNG reliability diagram of D's pooled held-out predictions (observed fall rate against the
    predicted probability, frame counts below); nothing is written without predictions."""
    summary = fall_prediction_summary(histograms)
    if summary is None or not summary["frames"]:
        return
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib import pyplot as plt

    rows = summary["reliability"]
    fig, (ax, ax_n) = plt.subplots(2, 1, figsize=(5.5, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
    ax.plot([r["predicted"] for r in rows], [r["observed"] for r in rows], "o-", color="tab:red", label="D")
    ax.set_ylabel("observed fall rate (MuJoCo F_t)")
    auc = "-" if summary["auc"] is None else f"{summary['auc']:.3f}"
    ax.set_title(f"{title}\nROC AUC {auc} on {summary['frames']} held-out frames, last {summary['epochs']} epochs")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    ax_n.bar([r["predicted"] for r in rows], [r["frames"] for r in rows], width=0.08, color="tab:gray")
    ax_n.set_yscale("log")
    ax_n.set_xlabel("D's predicted fall probability")
    ax_n.set_ylabel("frames")
    ax_n.set_xlim(0, 1)
    fig.tight_layout()
    with atomic_path(Path(path), suffix=".png", force=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def training_figure(history: list[dict[str, Any]], title: str = "DanceHAT training"):  # -> matplotlib Figure
    """MSE (top) and BCE (bottom) against the epoch, stable epochs shaded green, pre-training grey;
    a matplotlib ``Figure`` (no pyplot: ``choreo evaluate --report`` draws it into a page)."""
    from matplotlib.figure import Figure

    epochs = [h["epoch"] for h in history]
    fig = Figure(figsize=(8, 5.5))
    ax_mse, ax_bce = fig.subplots(2, 1, sharex=True)
    ax_mse.plot(epochs, [h["mse"] for h in history], color="tab:blue", lw=1.2)
    ax_mse.set_ylabel("MSE loss (rad$^2$)")
    ax_mse.set_yscale("log")
    adv = [h for h in history if h.get("bce") is not None]
    if adv:
        ax_bce.plot([h["epoch"] for h in adv], [h["bce"] for h in adv], color="tab:red", lw=1.2)
    ax_bce.set_ylabel("BCE loss of G")
    ax_bce.set_xlabel("epoch")
    for ax in (ax_mse, ax_bce):
        for a, b in _spans(epochs, [h.get("stable", False) for h in history]):
            ax.axvspan(a, b, color="tab:green", alpha=0.25, lw=0)
        for a, b in _spans(epochs, [h["phase"] == "pretrain" for h in history]):
            ax.axvspan(a, b, color="0.85", alpha=0.5, lw=0)
        ax.grid(alpha=0.3)
    ax_mse.set_title(f"{title} (green: stable epochs, grey: pre-training on L_sim)")
    fig.tight_layout()
    return fig


def write_plot(path: Path, history: list[dict[str, Any]], title: str = "DanceHAT training") -> None:
    """A PNG of :func:`training_figure`; nothing is written for an empty history."""
    if not history:
        return
    fig = training_figure(history, title)
    with atomic_path(Path(path), suffix=".png", force=True) as tmp:  # redrawn every epoch
        fig.savefig(tmp, format="png", dpi=110)
