"""How well D predicts falls: per-frame ROC AUC and reliability against MuJoCo's F_t.

D gives each frame of a window the probability that the robot has fallen by then (Eq. 10's target is
MuJoCo's F_t, 0 before the fall and 1 from it on). Held-out predictions, made on rollouts before D
is fitted to them, are kept as a :func:`histogram`: counts (2, :data:`BINS`) of frames per probability
bin, row 0 the frames with F_t = 0, row 1 those with F_t = 1. From it:

- :func:`auc_from_histogram`: the ROC AUC, P(a fallen frame scores above a standing one), ties within
  a bin counted half (exact up to the bin width 1 / BINS);
- :func:`reliability`: for ``bins`` equal-width bins of predicted probability, the mean prediction,
  the observed fall rate and the frame count (a calibrated D lies on the diagonal).

:func:`roc_auc` is the exact AUC of raw scores (average ranks, ties half), the reference the
histogram form is tested against.
"""

from __future__ import annotations

import numpy as np

BINS = 1000


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC of ``scores`` (N,) for binary ``labels`` (N,); NaN if either class is absent."""
    scores, labels = np.asarray(scores, dtype=np.float64).ravel(), np.asarray(labels).ravel().astype(bool)
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if positives == 0 or negatives == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores), dtype=np.float64)
    sorted_scores = scores[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_scores)) + 1]
    ends = np.r_[starts[1:], len(scores)]
    for s, e in zip(starts, ends):  # average rank within ties (1-based)
        ranks[order[s:e]] = 0.5 * (s + e + 1)
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def histogram(probs: np.ndarray, labels: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(2, BINS) int64 frame counts of ``probs`` in [0, 1] per bin, row ``label``; ``mask`` picks the frames."""
    probs, labels = np.asarray(probs, dtype=np.float64).ravel(), np.asarray(labels).ravel() > 0.5
    if mask is not None:
        keep = np.asarray(mask).ravel() > 0.5
        probs, labels = probs[keep], labels[keep]
    index = np.clip((probs * BINS).astype(np.int64), 0, BINS - 1)
    out = np.zeros((2, BINS), dtype=np.int64)
    np.add.at(out, (labels.astype(np.int64), index), 1)
    return out


def auc_from_histogram(hist: np.ndarray) -> float:
    """The ROC AUC of a :func:`histogram` (NaN if a class is empty)."""
    negatives, positives = np.asarray(hist, dtype=np.float64)
    n_neg, n_pos = negatives.sum(), positives.sum()
    if n_neg == 0 or n_pos == 0:
        return float("nan")
    below = np.cumsum(negatives) - negatives  # standing frames in lower bins
    return float((positives * (below + 0.5 * negatives)).sum() / (n_pos * n_neg))


def reliability(hist: np.ndarray, bins: int = 10) -> list[dict[str, float]]:
    """Per equal-width bin of predicted probability (``bins`` of them, empty ones left out): ``predicted``
    (the bin's mean prediction, from the histogram's bin centres), ``observed`` (the share of fallen
    frames) and ``frames``."""
    hist = np.asarray(hist, dtype=np.float64)
    centres = (np.arange(hist.shape[1]) + 0.5) / hist.shape[1]
    group = np.minimum((centres * bins).astype(int), bins - 1)
    rows = []
    for b in range(bins):
        sel = group == b
        frames = hist[:, sel].sum()
        if frames == 0:
            continue
        rows.append({"predicted": float((hist[:, sel].sum(axis=0) * centres[sel]).sum() / frames),
                     "observed": float(hist[1, sel].sum() / frames), "frames": int(frames)})
    return rows
