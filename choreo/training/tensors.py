"""The training dances as tensors on the training device: G's inputs, L_sim's targets and the
*stability songs* (paper Sec. III-B; docs/training.md, *The training loop*).

All at 100 frames/s: music features (1, T, 18) float32, the human dances p^H (T, J) float32 rad.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from choreo.motion.trajectory import FPS
from choreo.music.features import change_tempo, features_for_file
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance


TAIL_GAP_S = 1.0
"""A song's tail (:func:`song_tail`) starts this long (s) after its dance's last frame."""


def song_tail(dance: TrainingDance, seconds: float) -> np.ndarray | None:
    """Music features (T', 18) of ``dance``'s song after the dance: from :data:`TAIL_GAP_S` past its
    last frame, at most ``seconds`` s; None where the song's file is not known or less than 2 s is left.
    Music of the training genre that G does not imitate."""
    if dance.audio_path is None or seconds <= 0:
        return None
    values = features_for_file(dance.audio_path).values
    first = int(round(dance.start_s * FPS)) + dance.frames + int(round(TAIL_GAP_S * FPS))
    tail = values[first:first + int(round(seconds * FPS))]
    return np.ascontiguousarray(tail) if tail.shape[0] >= 2 * FPS else None


def stability_songs(dances: list[TrainingDance], config: TrainConfig) -> list[np.ndarray]:
    """Music features (T', F) of the *stability songs*: training dance i's music resampled to the
    tempo factor ``stability_tempos[i % k]`` (:func:`choreo.music.features.change_tempo`), then each
    training song's music after its dance (:func:`song_tail`, ``stability_tail_s``), then the
    music of each file in ``stability_music`` (:func:`choreo.music.features.features_for_file`), its
    first ``stability_music_s`` s. G dances them in the adversarial phase for the stability term and
    the stable-epoch check only (they have no p^H), so the gate learns where to hold back on music it
    does not imitate."""
    tempos, music, tail_s = config.stability_tempos, config.stability_music, config.stability_tail_s
    if (tempos or music or tail_s > 0) and config.human_variant_share > 0:
        raise ValueError("stability songs and human_variant_share exclude each other (no p^H for the songs)")
    songs = [change_tempo(d.features, tempos[i % len(tempos)]) for i, d in enumerate(dances)] if tempos else []
    tails = [song_tail(d, tail_s) for d in dances] if tail_s > 0 else []
    frames = round(config.stability_music_s * FPS) if config.stability_music_s > 0 else None
    return songs + [t for t in tails if t is not None] + \
        [np.ascontiguousarray(features_for_file(path).values[:frames]) for path in music]


@dataclass(frozen=True)
class DanceTensors:
    """What the loop feeds G and compares it with, on one device."""

    features: list[torch.Tensor]  # (1, T_i, 18) per training dance
    stability_features: list[torch.Tensor]  # (1, T'_i, 18) per stability song
    targets: list[torch.Tensor]  # p^H (T_i, J) per training dance
    similarity_targets: list[torch.Tensor]  # L_sim's targets: ``targets`` itself, or its legs low-passed
    stand: torch.Tensor  # (J,) the robot's stand pose, float32 rad

    @classmethod
    def build(cls, dances: list[TrainingDance], stand: np.ndarray, config: TrainConfig, device: torch.device,
              smooth: Callable[[torch.Tensor], torch.Tensor]) -> DanceTensors:
        """``smooth`` is G's leg filter ((1, T, J) -> (1, T, J)): with ``leg_target_smoothing`` L_sim's
        leg targets are p^H through it. Fitted to raw p^H, G learns to undo its filter (its legs then
        carry the raw dance's 1-2 Hz motion, which is what topples the robot)."""
        features = [torch.from_numpy(d.features).to(device)[None] for d in dances]
        songs = [torch.from_numpy(f).to(device)[None] for f in stability_songs(dances, config)]
        targets = [torch.from_numpy(d.angles.astype(np.float32)).to(device) for d in dances]
        similarity = targets
        if config.leg_target_smoothing:
            with torch.no_grad():
                similarity = [smooth(t[None])[0] for t in targets]
        stand_t = torch.from_numpy(stand.astype(np.float32)).to(device)
        return cls(features, songs, targets, similarity, stand_t)
