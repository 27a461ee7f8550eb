"""The hyper-parameters of a DanceHAT training (:class:`TrainConfig`).

A training stores its config in the training state (``train_state.pt``); a resume keeps it, and
:meth:`TrainConfig.from_dict` gives configs saved before a field existed the behaviour they were
trained with. Times are in seconds, rates are Adam learning rates, frames are at 100 frames/s.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields
from typing import Any

from choreo.body.stages import StageConfig
from choreo.motion.trajectory import FPS


PAPER_FALL_WINDOWS = 4
"""Fall windows (``TrainConfig.fall_windows``) of each fallen whole dance in paper mode, where the whole
dances fall: there a window played from a stand mostly stands where its dance fell (docs/training.md)."""


@dataclass
class TrainConfig:
    """Hyper-parameters of a training (stored in the training state; a resume keeps them)."""

    seed: int = 0
    pretrain_epochs: int = 800
    epochs: int = 300
    pretrain_lr: float = 3e-3
    pretrain_lr_end: float = 0.1  # cosine decay of the pre-training lr to this share of pretrain_lr
    g_lr: float = 2e-4
    gate_weight_lr: float = 2e-3
    gate_bias_lr: float = 1.5e-2
    gate_momentum: float = 0.5
    gate_lr_after_stable: float = 0.3
    gate_yields_when_falling: bool = True  # in an epoch whose dances fall, only the stability term moves the gate
    fall_rollback: bool = True  # after a stable epoch, a fall returns G to the last stable state, with smaller steps
    rollback_shrink: float = 0.5  # G's step scale after a rollback is multiplied by this
    rollback_grow: float = 1.2  # ... and after each stable epoch by this (at most 1)
    rollback_min_scale: float = 0.1  # ... but stays at least this: falls this close to the boundary are chaotic
    rollback_stability_gain: float = 2.0  # each rollback multiplies the stability term's weight by this
    rollback_stability_decay: float = 0.9  # each stable epoch multiplies it by this (down to 1)
    pose_stability_weight: float = 0.0
    margin_servos: int = 1  # an epoch is stable if the whole dances stand on the nominal servos and on this many
    margin_share: float = 0.5  # ... variants from the robot's plausible servo ranges narrowed to this share
    best_margin_servos: int = 3  # a stable epoch becomes the kept model only if its dances stand on this many more
    best_noise_copies: int = 2  # ... and this many copies of each with angle noise on the nominal servos
    best_noise_rad: float = 1e-4  # ... of this standard deviation (rad)
    amplitude_gate: bool = True  # G scales its motion about a base pose by a learned gate (choreo.model.generator)
    base_search: bool = True  # MuJoCo picks that base pose and the gate's start (choreo.training.start)
    base_fractions: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25)
    base_margin: float = 0.5  # the base must stand with this share of the human leg motion on top
    body_share_search: bool = True  # where no base stands with the full motion, bisect the share of it that does
    body_share_steps: int = 4  # bisections of that share (training.start.search_body_share)
    reaction_limit: bool = True  # that search (and then the stages) hold the upper body back where the feet cannot hold it
    time_limit_s: float = 2700.0  # the training stops after the epoch that passes this (s, 0: none); resumable
    pretrain_time_share: float = 0.35  # pre-training is shortened to at most this share of time_limit_s
    double_support: bool = True  # G's leg motion keeps both soles planted, to first order (choreo.body.support)
    leg_smoothing_s: float = 0.1  # Gaussian sigma (s) on G's leg motion: -3 dB at 1.3 Hz; 0: none
    leg_filter_after_clip: bool = False  # low-pass the legs after the joint-limit clip (else before S)
    fade_in_s: float = 2.0  # G's leg motion rises from 0 over this long at each song's start; 0: none
    fade_body: bool = True  # ... and so does the rest of its motion: each dance starts at the base pose
    gate_start_refine_steps: int = 3  # bisections of the leg gate's start above the first share that stood
    gate_kernel: int = 0  # 0: the gate reads the music (decoder); k > 0: a k-tap conv over G's motion (25 fps)
    stability_tempos: tuple[float, ...] = ()  # tempo factors of the stability songs (training music resampled)
    stability_music: tuple[str, ...] = ()  # audio files G also dances: stability songs without a dancer
    stability_music_s: float = 60.0  # each of those cut to its first this many s (0: whole)
    stability_tail_s: float = 0.0  # each training song's music after its dance, up to this many s, danced too
    judge_as_exported: bool = False  # MuJoCo and D see the dances inside make_safe's speed and acceleration bounds
    leg_target_smoothing: bool = False  # L_sim's leg targets are p^H low-passed by G's leg filter
    leg_limit_fit: bool = True  # each frame's leg deviation scaled into the limits, not clipped joint by joint
    balance_filter: bool = True  # G's dances pass choreo.body.balance.BalanceFilter (ZMP kept under the feet)
    plant_feet: bool = True  # and before it choreo.body.support.plant_feet (the double support made exact)
    step_feet: bool = False  # instead: no support map in G, its dances through choreo.body.stepping.Stepper
    d_lr: float = 2e-3
    window_s: float = 4.0
    ramp_s: float = 1.0
    windows_per_epoch: int = 32
    start_fraction: float = 0.25
    hard_fraction: float = 0.35
    fall_windows: int = 0  # windows cut from each whole dance that fell, around its fall, labelled by its rollout
    buffer_size: int = 768
    human_variant_share: float = 0.0  # share of the variants blended toward p^H (the rest: toward the base)
    d_steps: int = 12
    d_batch: int = 64
    d_warmup_epochs: int = 10
    grad_clip: float = 1.0
    omega: float = 0.2
    delta: float = 0.4
    epsilon: float = 1e-3
    channels: int = 64
    d_hidden: int = 64
    d_support: bool = True  # D also reads the feet's and the CoM's places from the robot's kinematics
    threads: int = 0  # MuJoCo threads; 0: all cores
    torch_threads: int = 0  # 0: 1 on machines with up to 4 cores, else min(4, cores / 2); fixed at the start

    @classmethod
    def paper(cls, **overrides: Any) -> TrainConfig:
        """The paper's method alone (``choreo train --stages none``): G is the network without the
        amplitude gate, fitted to p^H and pushed by D (Eq. 9-11); no stages after G, no base pose or
        gate start searched in MuJoCo, no fade-in, leg filter or limit fit in G, no rollback of G
        after a fall. MuJoCo labels D's windows and judges the epochs (stable, the margin, the kept
        model), as the paper's training does."""
        paper = dict(amplitude_gate=False, base_search=False, double_support=False, plant_feet=False,
                     balance_filter=False, step_feet=False, reaction_limit=False, body_share_search=False,
                     fall_rollback=False, gate_yields_when_falling=False, fade_in_s=0.0, fade_body=False,
                     leg_smoothing_s=0.0, leg_limit_fit=False, gate_start_refine_steps=0,
                     fall_windows=PAPER_FALL_WINDOWS)
        return cls(**{**paper, **overrides})

    @property
    def is_paper(self) -> bool:
        """Whether nothing but G and D shapes the dances (:meth:`paper`)."""
        return not (self.amplitude_gate or self.base_search or self.stage_config().any or self.fall_rollback
                    or self.fade_in_s > 0 or self.leg_smoothing_s > 0 or self.leg_limit_fit)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        # saved before these existed: a constant pre-training rate, no gate yield, no rollback, no leg
        # filter, no fade-in, no start bisection, the joint-by-joint clip, no balance filter, feet not planted,
        # no body share search, no time limit, no reaction limit, the legs alone faded in,
        # stable on the nominal servos alone, D on joint angles and speeds alone
        d = {"pretrain_lr_end": 1.0, "d_support": False, "gate_yields_when_falling": False, "fall_rollback": False,
             "leg_smoothing_s": 0.0, "fade_in_s": 0.0, "gate_start_refine_steps": 0, "leg_limit_fit": False,
             "balance_filter": False, "plant_feet": False, "step_feet": False, "body_share_search": False,
             "time_limit_s": 0.0, "reaction_limit": False, "fade_body": False, "margin_servos": 0, "best_margin_servos": 0,
             "best_noise_copies": 0, **d}
        return cls(**{k: v for k, v in d.items() if k in names})

    def stage_config(self, limit_reaction: bool = False) -> StageConfig:
        """The stages after G this training asks for (:mod:`choreo.body.stages`): the steps, or with
        ``double_support`` the planted feet and the balance filter, and with ``limit_reaction`` (set
        by the start search, :func:`choreo.training.start.search_body_share`) the reaction limit."""
        planted = self.double_support and not self.step_feet
        return StageConfig(plant_feet=self.plant_feet and planted, balance_filter=self.balance_filter and planted,
                           step_feet=self.step_feet, limit_reaction=limit_reaction and planted)

    def pretrain_lr_at(self, epoch: int) -> float:
        """The pre-training lr of epoch ``epoch`` (0-based): ``pretrain_lr`` decayed on a half cosine
        to ``pretrain_lr_end * pretrain_lr`` at the last epoch, so G-only ends on a settled step."""
        progress = epoch / max(1, self.pretrain_epochs - 1)
        share = self.pretrain_lr_end + (1.0 - self.pretrain_lr_end) * 0.5 * (1.0 + math.cos(math.pi * progress))
        return self.pretrain_lr * share

    def pretraining_for_time(self, done: int, history: list[dict[str, Any]], elapsed_s: float) -> int:
        """The pre-training's length (epochs) once ``done`` epochs are in ``history`` (their
        ``elapsed_s``) and ``elapsed_s`` spent: after 10, ``pretrain_time_share`` of ``time_limit_s`` at
        the pace measured (the rest is for the adversarial phase; the cosine decay of its rate follows
        the new length), never longer than configured; otherwise ``pretrain_epochs`` as it is."""
        if self.time_limit_s <= 0 or done != 10 or done >= self.pretrain_epochs:
            return self.pretrain_epochs
        pace = (history[-1]["elapsed_s"] - history[-done]["elapsed_s"]) / (done - 1)  # s an epoch
        fits = done + int((self.pretrain_time_share * self.time_limit_s - elapsed_s) / max(pace, 1e-9))
        return max(done + 1, fits) if fits < self.pretrain_epochs else self.pretrain_epochs

    @property
    def ramp_frames(self) -> int:
        return int(round(self.ramp_s * FPS))

    @property
    def window_frames(self) -> int:
        return int(round(self.window_s * FPS))

    def resolved_threads(self) -> int:
        return self.threads if self.threads > 0 else max(1, os.cpu_count() or 1)

    def resolved_torch_threads(self) -> int:
        """Small convolutions and a GRU gain little from OpenMP threads and lose a lot when another
        process (or MuJoCo's own threads) shares the cores, so small machines use one."""
        if self.torch_threads > 0:
            return self.torch_threads
        cores = os.cpu_count() or 1
        return 1 if cores <= 4 else min(4, cores // 2)
