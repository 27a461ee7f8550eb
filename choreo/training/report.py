"""The training's metrics log (JSON lines) and its plot (MSE and BCE curves, stable epochs shaded).

The plot follows the paper's Fig. 4-5: G's MSE loss and BCE loss per epoch, with the "stable
epochs" (every training dance completed in MuJoCo) shaded green. Pre-training epochs are shaded grey.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from choreo.fileio import atomic_path, write_text_atomic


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


def write_plot(path: Path, history: list[dict[str, Any]], title: str = "DanceHAT training") -> None:
    """A PNG of MSE (top) and BCE (bottom) against the epoch; nothing is written for an empty history."""
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib import pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (ax_mse, ax_bce) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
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
    with atomic_path(Path(path), suffix=".png", force=True) as tmp:  # redrawn every epoch
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
