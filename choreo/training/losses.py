"""DanceHAT's losses: Eq. 9 for the generator, Eq. 10 for the discriminator, Eq. 11 for beta_t.

Shapes: B dances, T frames, J joints. Angles in rad, so the similarity term is in rad^2.
``mask`` (B, T) marks real frames (1) against padding (0); each dance is averaged over its own
frames (the paper's 1/T_i), then dances are averaged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional as F

OMEGA = 0.2
DELTA = 0.4
EPSILON = 1e-3


@dataclass(frozen=True)
class BetaRule:
    """Eq. 11: ``beta_t = omega * (1(D_t > delta) * D_t + epsilon)``."""

    omega: float = OMEGA
    delta: float = DELTA
    epsilon: float = EPSILON

    def __call__(self, fall_probability: torch.Tensor) -> torch.Tensor:
        """beta (same shape as ``fall_probability``), detached: a weight, not a path for gradients."""
        d = fall_probability.detach()
        return self.omega * (torch.where(d > self.delta, d, torch.zeros_like(d)) + self.epsilon)


def _per_dance_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean over frames of each dance (B, T) -> (B,), counting only masked-in frames."""
    if mask is None:
        return values.mean(dim=1)
    mask = mask.to(values.dtype)
    return (values * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1.0)


def similarity_loss(generated: torch.Tensor, human: torch.Tensor, mask: torch.Tensor | None = None,
                    alpha: torch.Tensor | float = 1.0) -> torch.Tensor:
    """First term of Eq. 9: mean over dances of (1 / (J T_i)) sum_t alpha_t sum_j (G - p^H)^2 (rad^2)."""
    per_frame = ((generated - human) ** 2).mean(dim=-1) * alpha
    return _per_dance_mean(per_frame, mask).mean()


def stability_loss(fall_probability: torch.Tensor, mask: torch.Tensor | None = None,
                   beta: BetaRule | torch.Tensor | None = None, logits: torch.Tensor | None = None) -> torch.Tensor:
    """Second term of Eq. 9: -mean over dances of (1/T_i) sum_t beta_t log(1 - D(G(m))_t).

    Give ``logits`` (pre-sigmoid D output) as well for a numerically safe ``log(1 - D)``.
    """
    rule = beta if beta is not None else BetaRule()
    weight = rule(fall_probability) if isinstance(rule, BetaRule) else rule
    log_stable = -F.softplus(logits) if logits is not None else torch.log1p(-fall_probability.clamp(max=1 - 1e-6))
    return -_per_dance_mean(weight * log_stable, mask).mean()


def mean_similarity(generated: Sequence[torch.Tensor], human: Sequence[torch.Tensor]) -> torch.Tensor:
    """L_sim of dances of their own lengths, (T_i, J) each: each dance's :func:`similarity_loss`,
    then the mean over dances (each counts once)."""
    return torch.stack([similarity_loss(o[None], t[None]) for o, t in zip(generated, human)]).mean()


def generator_loss(generated: torch.Tensor | Sequence[torch.Tensor], human: torch.Tensor | Sequence[torch.Tensor],
                   fall_probability: torch.Tensor, mask: torch.Tensor | None = None,
                   logits: torch.Tensor | None = None, beta: BetaRule | torch.Tensor | None = None, *,
                   fall_mask: torch.Tensor | None = None,
                   stability_weight: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. 9 with alpha_t = 1: (total, similarity, stability), ``total = similarity + stability``.

    ``generated`` and ``human``: (B, T, J) tensors with ``mask`` (B, T), or lists of dances (T_i, J)
    of their own lengths (:func:`mean_similarity`). ``fall_probability`` (and ``logits``) (B', T'):
    D on G's dances or on windows of them, masked by ``fall_mask`` (default: ``mask``).
    ``stability_weight`` multiplies the stability term (the trainer's rollback boost).
    """
    if isinstance(generated, torch.Tensor):
        sim = similarity_loss(generated, human, mask)
    else:
        sim = mean_similarity(generated, human)
    stab_mask = mask if fall_mask is None else fall_mask
    stab = stability_weight * stability_loss(fall_probability, stab_mask, beta=beta, logits=logits)
    return sim + stab, sim, stab


def discriminator_loss(logits: torch.Tensor, fallen: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 10: per-frame binary cross entropy between D's prediction and the simulated F_t (B, T)."""
    bce = F.binary_cross_entropy_with_logits(logits, fallen.to(logits.dtype), reduction="none")
    return _per_dance_mean(bce, mask).mean()


def fall_labels(fall_frames: torch.Tensor, frames: int) -> torch.Tensor:
    """F_t (B, T) from each dance's first fallen frame (B,) (Eq. 2); ``frames`` or more means it never fell."""
    t = torch.arange(frames, device=fall_frames.device)[None, :]
    return (t >= fall_frames[:, None]).to(torch.float32)


@dataclass(frozen=True)
class GeneratorLoss:
    """Eq. 9 on one epoch's dances and windows, and what the log reports of it."""

    total: torch.Tensor  # Eq. 9
    similarity: torch.Tensor  # its L_sim term, on the whole dances
    stability: torch.Tensor  # its stability term, on the windows through D
    mse: float  # the MSE to p^H, rad^2
    bce: float  # the stability term with beta_t = 1 (D's BCE toward "stands")
