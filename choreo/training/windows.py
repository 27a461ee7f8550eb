"""Short simulated windows of the generated dances: dense, cheap fall labels for D.

A window is ``ramp + length`` frames cut from G's output for one dance:

- a *start* window begins at the dance's first frame with no ramp, exactly like the full-dance
  simulation (the robot is placed in the first pose on the floor), so its labels are exact;
- a *mid* window begins at frame ``t0 > 0``: the robot is placed in the stand pose and a
  smooth-step ramp of ``ramp`` frames moves it to G's pose at ``t0`` before the dance goes on.
  It starts from a physically consistent state (standing still) rather than from the state the
  full dance would have reached at ``t0``;
- a *hard* window is a mid (or start) window placed so that a fall seen in the last full-dance
  simulation lies inside it;
- a *fall* window (:func:`fall_windows`) is cut from a whole dance that fell, around its fall,
  with no ramp: the whole dance's own rollout labels it, so its F_t is that fall's, where a hard
  window played from a stand often stands (the state the dance had reached is what fell).

:func:`perturb` makes variants of a window scaled toward (or away from) G's base pose, and
:func:`blend_toward` variants moved part of the way toward the human dance, legs and the rest of
the body separately, so D sees both classes near its decision boundary along the two directions G
moves in: closing its amplitude gate (toward the base) and imitating the human (toward p^H);
:func:`adapt_range` keeps about half the variants standing. A :class:`WindowBatch` holds one
epoch's dances, windows and variants as MuJoCo plays them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from choreo.motion.trajectory import Trajectory


@dataclass(frozen=True)
class Window:
    """Where a window comes from: dance index, first dance frame, and whether it starts with a ramp."""

    dance: int
    start: int
    ramp: bool


def smoothstep_weights(frames: int) -> np.ndarray:
    """Ramp weights (frames,) rising smoothly from 0 (stand pose) toward 1 (the dance)."""
    w = np.arange(frames, dtype=np.float64) / max(1, frames)
    return w * w * (3 - 2 * w)


def sample_windows(rng: np.random.Generator, dance_frames: list[int], count: int, ramp: int, length: int,
                   start_fraction: float, hard_fraction: float, falls: list[int | None]) -> list[Window]:
    """``count`` windows over the dances (frames each), a share of them at starts and around ``falls``.

    ``falls[i]`` is the first fallen frame of dance ``i`` in the last full-dance simulation (None: it stood).
    """
    fallen = [i for i, f in enumerate(falls) if f is not None]
    out: list[Window] = []
    for _ in range(count):
        u = rng.random()
        i = int(rng.integers(len(dance_frames)))
        if u < hard_fraction and fallen:
            i = int(fallen[rng.integers(len(fallen))])
            t0 = int(falls[i]) - int(rng.uniform(0.3, 0.9) * length)  # type: ignore[arg-type]
        elif hard_fraction <= u < hard_fraction + start_fraction:
            t0 = 0
        else:
            t0 = int(rng.integers(0, max(1, dance_frames[i] - length)))
        t0 = min(t0, max(0, dance_frames[i] - length))
        out.append(Window(i, t0, True) if t0 >= ramp else Window(i, 0, False))
    return out


def fall_windows(rng: np.random.Generator, falls: list[int | None], count: int, ramp: int,
                 length: int) -> tuple[list[Window], np.ndarray]:
    """``count`` *fall* windows of each whole dance that fell (``falls[i]``: its first fallen frame
    in this epoch's rollout; None: it stood), and where each fall lies in its window (N,) frames.

    A window is the dance's own frames ``[start, start + ramp + length)`` with no ramp (:class:`Window`
    with ``ramp=False``), placed so that the fall lies ``ramp + u length`` frames in, ``u`` uniform in
    [0.3, 0.9) (as a hard window's), or earlier for a fall within that of the dance's start.
    """
    windows, at = [], []
    for i, fall in enumerate(falls):
        for _ in range(count if fall is not None else 0):
            start = max(0, int(fall) - ramp - int(rng.uniform(0.3, 0.9) * length))  # type: ignore[arg-type]
            windows.append(Window(i, start, False))
            at.append(int(fall) - start)  # type: ignore[arg-type]
    return windows, np.asarray(at, dtype=np.int64)


def build_windows(outputs: list[torch.Tensor], windows: list[Window], stand: torch.Tensor, ramp: int,
                  length: int) -> tuple[torch.Tensor, np.ndarray]:
    """Window angles (N, ramp + length, J) (differentiable in ``outputs``) and valid frame counts (N,).

    ``outputs[i]`` (T_i, J) is G's dance for dance ``i``; a window with a ramp starts at the stand
    pose, one without is the dance's frames from ``start`` on. Short windows are padded with their
    last frame.
    """
    total = ramp + length
    w = torch.as_tensor(smoothstep_weights(ramp), dtype=stand.dtype, device=stand.device)[:, None]
    rows, valid = [], []
    for win in windows:
        dance = outputs[win.dance]
        if win.ramp:
            first = dance[win.start:win.start + 1]
            lead = stand[None, :] * (1 - w) + first * w
            body = dance[win.start:win.start + length]
            seq = torch.cat([lead, body], dim=0)
        else:
            seq = dance[win.start:win.start + total]
        n = seq.shape[0]
        if n < total:
            seq = torch.cat([seq, seq[-1:].expand(total - n, -1)], dim=0)
        rows.append(seq)
        valid.append(n)
    return torch.stack(rows), np.asarray(valid, dtype=np.int64)


def perturb(rng: np.random.Generator, windows: np.ndarray, base: np.ndarray, lower: np.ndarray,
            upper: np.ndarray, leg_mask: np.ndarray, copies: int = 1,
            leg_scale: tuple[float, float] = (0.0, 1.3), body_scale: tuple[float, float] = (0.3, 1.5)) -> np.ndarray:
    """Variants (N * copies, W, J) of windows (N, W, J): ``base + s (p - base)``, clipped to the limits.

    Half the variants scale all leg joints (``leg_mask`` (J,) bool) by one factor and the rest of the
    body by another; the other half scale every leg joint by its own factor, so D also learns which
    leg joints matter.
    """
    n, _, J = windows.shape
    out = []
    for _ in range(copies):
        s_leg = rng.uniform(*leg_scale, size=(n, 1, 1))
        per_joint = rng.uniform(*leg_scale, size=(n, 1, J))
        s_leg = np.where(rng.random((n, 1, 1)) < 0.5, s_leg, per_joint)
        s_body = rng.uniform(*body_scale, size=(n, 1, 1))
        scale = np.where(leg_mask[None, None, :], s_leg, s_body)
        out.append(np.clip(base + scale * (windows - base), lower, upper))
    return np.concatenate(out, axis=0) if out else np.zeros((0,) + windows.shape[1:])


def blend_toward(rng: np.random.Generator, windows: np.ndarray, targets: np.ndarray, leg_mask: np.ndarray,
                 leg_share: float = 1.0) -> np.ndarray:
    """Variants (N, W, J): ``p + u (p^H - p)`` for windows ``p`` and the human's ``p^H`` (N, W, J).

    ``u`` is drawn per variant, in [0, ``leg_share``] for the leg joints and in [0, 1] for the rest.
    """
    n = windows.shape[0]
    u_leg = rng.uniform(0.0, leg_share, size=(n, 1, 1))
    u_body = rng.uniform(0.0, 1.0, size=(n, 1, 1))
    u = np.where(leg_mask[None, None, :], u_leg, u_body)
    return windows + u * (targets - windows)


def adapt_range(value: float, stood: np.ndarray, low: float, high: float) -> float:
    """A variants' range (``leg_scale``, ``blend_share``) that keeps about half of them standing:
    shrunk by 0.75 when fewer than 35 % of ``stood`` (bool) stood, widened by 1.25 when more than
    65 % did, kept in [``low``, ``high``]; unchanged without variants."""
    if stood.size == 0:
        return value
    share = float(np.mean(stood))
    if share < 0.35:
        value *= 0.75
    elif share > 0.65:
        value *= 1.25
    return float(np.clip(value, low, high))


@dataclass(frozen=True)
class WindowBatch:
    """One adversarial epoch's simulations: G's whole dances, N windows of them and one variant of each.

    F is ``ramp + length`` frames; angles are rad at 100 frames/s."""

    full: list[np.ndarray]  # (T_i, J) float64: the training dances, then the stability songs
    windows: torch.Tensor  # (N, F, J) G's windows, differentiable (the stability term)
    valid: np.ndarray  # (N,) int64: the frames of each window that hold the dance
    angles: np.ndarray  # (N, F, J) float64: ``windows`` as numpy
    variants: np.ndarray  # (N, F, J) float64: one perturbed copy of each window
    kind: np.ndarray  # (N,) int: 0 a variant scaled toward the base pose, 1 one blended toward p^H

    def trajectories(self, joint_names: tuple[str, ...]) -> list[Trajectory]:
        """What MuJoCo plays, in one batch: the whole dances, the windows, the variants (dance frames only)."""
        trajs = [Trajectory.from_fps(joint_names, a) for a in self.full]
        trajs += [Trajectory.from_fps(joint_names, w[:n]) for w, n in zip(self.angles, self.valid)]
        trajs += [Trajectory.from_fps(joint_names, w[:n]) for w, n in zip(self.variants, self.valid)]
        return trajs


@dataclass(frozen=True)
class Rollouts:
    """What MuJoCo's batch of one epoch showed (N windows, N variants)."""

    completion: list[float]  # completion ratio (0-1) of each training dance
    song_completion: list[float]  # ... of each stability song
    stable: bool  # every whole dance and song stood
    window_fall_rate: float  # share of G's windows that fell
    slots: np.ndarray  # (2N,) the replay buffer slots of the windows, then the variants
    motion: dict[str, float]  # the training dances' motion ratio: all joints, legs, rest (metrics.motion_parts)
