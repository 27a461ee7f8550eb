"""The pages' plots, drawn with matplotlib's object API (no pyplot, no global backend) as PNG bytes.

- :func:`joint_timeline`: joint angles (rad) over time, one panel per chain, the beats as vertical lines;
- :func:`margin_plot`: the fall margin (:mod:`choreo.motion.margin`, m; drawn in mm) over time;
- :func:`completion_bars`: completion ratios (0-1, drawn in %) per dance, one bar per method.

Times are in s, arrays as documented on each function; NaN values leave gaps.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

DPI = 100
BEAT_COLOR = "#b0b8d0"
FALL_COLOR = "tab:red"


def to_png(fig: Figure, dpi: int = DPI) -> bytes:
    """The figure as PNG bytes."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def _beats(ax, beat_times: np.ndarray | None) -> None:
    if beat_times is not None and len(beat_times):
        ax.vlines(beat_times, 0, 1, transform=ax.get_xaxis_transform(), colors=BEAT_COLOR, lw=0.8, zorder=0)


def _fall(ax, fall_time_s: float | None) -> None:
    if fall_time_s is not None:
        ax.axvline(fall_time_s, color=FALL_COLOR, lw=1.5, ls="--", label="fall")


def _groups(joint_names: Sequence[str], chains: Mapping[str, Sequence[str]]) -> list[tuple[str, list[int]]]:
    """(chain, column indices) for every chain with joints in ``joint_names``; the rest as ``other``."""
    index = {n: i for i, n in enumerate(joint_names)}
    out, seen = [], set()
    for chain, joints in chains.items():
        columns = [index[j] for j in joints if j in index and index[j] not in seen]
        seen.update(columns)
        if columns:
            out.append((chain, columns))
    rest = [i for i in range(len(joint_names)) if i not in seen]
    if rest:
        out.append(("other", rest))
    return out


def joint_timeline(times: np.ndarray, angles: np.ndarray, joint_names: Sequence[str],
                   chains: Mapping[str, Sequence[str]], beat_times: np.ndarray | None = None,
                   fall_time_s: float | None = None) -> bytes:
    """``angles`` (N, J) rad at ``times`` (N,) s, columns named by ``joint_names`` (J,), one panel
    per chain of ``chains`` (chain -> joint names); ``beat_times`` (B,) s as vertical lines."""
    groups = _groups(joint_names, chains)
    fig = Figure(figsize=(11, 1.9 * len(groups) + 0.6))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (chain, columns) in zip(axes, groups):
        _beats(ax, beat_times)
        for j in columns:
            ax.plot(times, angles[:, j], lw=1.0, label=joint_names[j])
        _fall(ax, fall_time_s)
        ax.set_ylabel(f"{chain}\n(rad)", fontsize=9)
        ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
        ax.grid(alpha=0.25)
    axes[-1].set_xlabel("time (s); grey lines: the music's beats")
    axes[-1].set_xlim(float(times[0]), float(times[-1]))
    fig.tight_layout()
    return to_png(fig)


def margin_plot(times: np.ndarray, margin_m: np.ndarray, beat_times: np.ndarray | None = None,
                fall_time_s: float | None = None) -> bytes:
    """The fall margin ``margin_m`` (N,) m at ``times`` (N,) s; 0 is the edge of the feet's support."""
    fig = Figure(figsize=(11, 3.0))
    ax = fig.subplots()
    _beats(ax, beat_times)
    mm = 1000.0 * np.asarray(margin_m, dtype=np.float64)
    ax.plot(times, mm, color="tab:blue", lw=1.0, label="CoP to the edge of the support")
    ax.axhline(0.0, color="0.3", lw=1.0)
    ax.fill_between(times, 0, mm, where=np.isfinite(mm) & (mm <= 2.0), color=FALL_COLOR, alpha=0.35, lw=0,
                    label="on the edge (≤ 2 mm)")
    _fall(ax, fall_time_s)
    ax.set_ylabel("fall margin (mm)")
    ax.set_xlabel("time (s); grey lines: the music's beats")
    ax.set_xlim(float(times[0]), float(times[-1]))
    ax.set_ylim(bottom=min(-5.0, float(np.nanmin(mm)) if np.isfinite(mm).any() else 0.0))
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    return to_png(fig)


def completion_bars(dances: Sequence[str], series: Mapping[str, Sequence[float | None]],
                    title: str = "completion ratio per dance") -> bytes:
    """Horizontal bars: for each of ``dances`` (D,), one bar per ``series`` (label -> D ratios in
    0-1, None: not measured), in %."""
    labels = list(series)
    height = 0.8 / max(1, len(labels))
    fig = Figure(figsize=(9, 0.5 + 0.3 * max(1, len(labels)) * len(dances) + 0.8))
    ax = fig.subplots()
    rows = np.arange(len(dances))
    for k, label in enumerate(labels):
        values = np.array([np.nan if v is None else 100.0 * v for v in series[label]], dtype=np.float64)
        ax.barh(rows + (k - (len(labels) - 1) / 2) * height, values, height=height * 0.95, label=label)
    ax.set_yticks(rows, list(dances), fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("completion ratio t_f / T (%)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower left", bbox_to_anchor=(1.0, 0.0), fontsize=8, frameon=False)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return to_png(fig)
