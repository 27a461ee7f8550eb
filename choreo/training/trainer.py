"""DanceHAT training with MuJoCo in the loop (paper Sec. III-B, III-C-3, IV-C).

Two phases, one epoch at a time, each epoch saved so a training can be resumed exactly:

1. **Pre-training** (``pretrain_epochs``): G learns L_sim alone (MSE to the human dances p^H),
   one full-batch step over every training dance per epoch. The result is the paper's "G-only".
2. **Adversarial training** (``epochs``). Each epoch:

   a. G generates every training dance (whole songs, with gradients).
   b. MuJoCo plays, in one multi-threaded batch that stops each rollout at its fall: every whole
      dance (the epoch's completion ratios and "stable epoch" flag, Fig. 4-5; stable means they
      stand on the nominal servos and on ``margin_servos`` small servo variants too), plus short windows
      of G's dances (start, random and around the last falls; see :mod:`choreo.training.windows`)
      and perturbed variants of those windows (``judge_as_exported``: all inside ``make_safe``'s bounds).
      Their F_t labels (Eq. 1-2) go into a replay buffer, with ``fall_windows`` windows cut from each
      whole dance that fell, labelled by its rollout.
   c. D takes ``d_steps`` steps of Eq. 10 (BCE) on batches of new and replayed windows.
   d. G takes one step of Eq. 9 (alpha_t = 1, beta_t by Eq. 11) on the whole dances (MSE) and
      the windows (stability term through D). In an epoch whose dances fall, L_sim does not move
      the amplitude gate; once an epoch has been stable, a fall instead returns G to the last
      stable state and halves its step (``fall_rollback``).

The G state of the stable epoch with the lowest MSE is kept as the "dancehat" model.

The rooms: the hyper-parameters in :mod:`choreo.training.config`, G, D and their optimizers built in
:mod:`choreo.training.networks`, the dances as tensors in :mod:`choreo.training.tensors`, the base
pose and the gate's start in :mod:`choreo.training.start`, the saved state and the folder rules in
:mod:`choreo.training.state`; this module runs the loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from choreo.body.stages import build_stages
from choreo.body.support import leg_mask, support_projector
from choreo.errors import ChoreoError
from choreo.model import checkpoint as ckpt
from choreo.motion.safety import limit_dynamics
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot
from choreo.runtime import Stopwatch, seed_everything
from choreo.training import fall_prediction, start, state
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance
from choreo.training.margin import Margin
from choreo.training.metrics import motion_parts
from choreo.training.losses import (BetaRule, GeneratorLoss, discriminator_loss, generator_loss, mean_similarity,
                                    stability_loss)
from choreo.training.networks import Optimizers, build_discriminator, build_generator, default_device, gate_parameters
from choreo.training.replay import ReplayBuffer
from choreo.training.report import EpochRecord, training_summary, write_metrics_log, write_plot, write_reliability_plot
from choreo.training.tensors import DanceTensors
from choreo.training.windows import (Rollouts, WindowBatch, adapt_range, blend_toward, build_windows, fall_windows,
                                     perturb, sample_windows)

D_VALIDATION_EPOCHS = 20
"""D's held-out predictions of this many last adversarial epochs make the training's fall-prediction figures."""


class Trainer:
    """Trains G and D for one robot on a list of dances; writes checkpoints to ``out_dir``.

    Its parts: ``config``; ``G``, ``D`` and their optimizers ``opt``; the dances as tensors ``data``; the
    replay ``buffer``; numpy's ``rng``; ``progress`` (the loop's counters, :class:`choreo.training.state.Progress`);
    the ``stand`` and ``base`` poses (J,) rad, the leg joints ``legs`` (J,) bool, the stages after G
    (``stages``, built as ``stabilizer``)."""

    def __init__(self, robot: Robot, dances: list[TrainingDance], out_dir: Path, config: TrainConfig | None = None,
                 device: torch.device | str | None = None, resume: bool = False, epochs: int | None = None,
                 threads: int | None = None, time_limit_s: float | None = None) -> None:
        """A new training with ``config``, or with ``resume`` the one saved in ``out_dir`` (its own
        config; ``epochs``, ``threads`` and ``time_limit_s`` may override the number of adversarial
        epochs, the threads and the time limit)."""
        if not dances:
            raise ChoreoError("no training dances; give a dataset with at least one dance")
        self.robot, self.dances, self.out_dir = robot, dances, Path(out_dir)
        self.device = torch.device(device) if device is not None else default_device()
        saved = state.load_for_resume(self.out_dir, robot, dances) if resume else None
        self.config = cfg = state.resolved_config(saved, config, epochs, threads, time_limit_s)
        seed_everything(cfg.seed, threads=cfg.torch_threads)  # deterministic kernels, fixed threads
        self.rng = np.random.default_rng(cfg.seed)
        self.beta = BetaRule(cfg.omega, cfg.delta, cfg.epsilon)
        self.stand = robot.stand_pose.astype(np.float64)
        self.legs = leg_mask(robot)
        self.G = build_generator(robot, cfg, dances, self.device)
        self.D = build_discriminator(robot, cfg, self.device)
        self.opt = Optimizers.build(self.G, self.D, cfg)
        self.buffer = ReplayBuffer(cfg.buffer_size, cfg.ramp_frames + cfg.window_frames, robot.dof,
                                   features=self.D.support.size if self.D.support is not None else 0)
        self.data = DanceTensors.build(dances, self.stand, cfg, self.device, self.G.smooth)
        self.progress = state.Progress(last_falls=[None] * (len(dances) + len(self.data.stability_features)))
        self._gate_means = (math.nan, math.nan)  # the gate's mean on the legs and elsewhere, last generated
        self._upper_share: float | None = None  # the reaction limit's mean factor on the dances, last stabilized
        self._sim: Simulator | None = None
        self.margin = Margin(robot, cfg.margin_servos, cfg.best_margin_servos, cfg.margin_share, cfg.seed,
                             cfg.best_noise_copies, cfg.best_noise_rad)
        if saved is not None:
            self.progress = state.restore(self, saved)
        else:
            self._start_at_base_pose()
        self.stages = cfg.stage_config(self.progress.limit_reaction)  # as the start search left it; saved beside G
        self.base = self.G.base_pose.detach().cpu().numpy().astype(np.float64)
        self.stabilizer = build_stages(robot, self.stages, self.base, guards=False)
        self.saved_epochs = self.done_epochs

    def _start_at_base_pose(self) -> None:
        """Close G's gate onto the base pose of :func:`choreo.training.start.choose_base_pose`, its
        leg motion through the support map there (``double_support``; a stepping G keeps the feet's moves)."""
        if not self.config.base_search:  # the paper's G: no base pose, no gate
            return
        begin = time.perf_counter()
        choice = start.choose_base_pose(self.robot, self.dances, self.config, self.G, self.simulator)
        progress = self.progress
        progress.base_fraction, progress.body_share, progress.leg_margin = choice.fraction, choice.body_share, \
            choice.leg_margin
        progress.start_note, progress.limit_reaction = choice.note, choice.limit_reaction
        progress.elapsed_s += time.perf_counter() - begin  # the search is part of the training's time
        self.G.set_base_pose(choice.base)
        if self.config.double_support and not self.config.step_feet:
            self.G.set_support(support_projector(self.robot, self.G.base_pose.cpu().numpy().astype(np.float64)))

    def _stabilize(self, outs: list[torch.Tensor]) -> tuple[list[torch.Tensor], list[np.ndarray]]:
        """The correction (T_i, J) of each of G's dances by the stages outside G (zeros without them), as
        constants: added to G's output, gradients pass to G unchanged; and the dances MuJoCo judges (T_i, J)
        float64 rad, bit for bit what :func:`choreo.model.generate.dance_angles` makes of this G (a dance near
        the edge stands or falls on float32's rounding), then with ``judge_as_exported`` in the export's bounds."""
        dances = [o.detach().cpu().numpy().astype(np.float64) for o in outs]
        if self.stabilizer is None:
            return [torch.zeros_like(o) for o in outs], self._as_exported(dances)
        pairs = [(self.stabilizer.apply(a), getattr(self.stabilizer, "last_share", None)) for a in dances]
        done, shares = [d for d, _ in pairs], [x for _, x in pairs]  # x: the reaction limit's factor (T,)
        self._upper_share = None if any(x is None for x in shares) else \
            round(float(np.mean([x.mean() for x in shares])), 4)
        return [torch.from_numpy(d - a).to(o.device, o.dtype) for d, a, o in zip(done, dances, outs)], \
            self._as_exported(done)

    def _as_exported(self, dances: list[np.ndarray]) -> list[np.ndarray]:
        """``dances`` inside ``make_safe``'s speed and acceleration bounds if ``judge_as_exported`` (as
        exported, less the ramps), else as they are."""
        return [limit_dynamics(self.robot, d) for d in dances] if self.config.judge_as_exported else dances

    # --- the loop ------------------------------------------------------------------------------
    @property
    def simulator(self) -> Simulator:
        if self._sim is None:
            self._sim = Simulator(self.robot, nthread=self.config.resolved_threads())
        return self._sim

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    @property
    def total_epochs(self) -> int:
        return self.config.pretrain_epochs + self.config.epochs

    @property
    def done_epochs(self) -> int:
        return self.progress.pretrain_done + self.progress.adversarial_done

    @property
    def pretraining(self) -> bool:
        """Whether the next epoch is a pre-training one."""
        return self.progress.pretrain_done < self.config.pretrain_epochs

    def run(self, callback: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Train to ``pretrain_epochs`` + ``epochs``, saving after every epoch; returns the summary."""
        self.progress.stop_reason = ""  # a resume with more time or epochs continues
        try:
            while self.done_epochs < self.total_epochs and not self._out_of_time():
                begin = time.perf_counter()
                record = self.pretrain_epoch() if self.pretraining else self.adversarial_epoch()
                self.progress.elapsed_s += time.perf_counter() - begin
                record["elapsed_s"] = round(self.progress.elapsed_s, 3)
                self.progress.history.append(record)
                t_save = time.perf_counter()
                self.save()
                self.saved_epochs = self.done_epochs
                record.setdefault("timing", {})["save"] = round(time.perf_counter() - t_save, 4)
                if callback is not None:
                    callback(record)
                progress = self.progress  # after 10 pre-training epochs, the pre-training fits its time share
                self.config.pretrain_epochs = self.config.pretraining_for_time(progress.pretrain_done, progress.history,
                                                                               progress.elapsed_s)
            if self.progress.stop_reason and self.progress.history:
                self.save()  # the model's summary says why it stopped
        finally:
            self.close()
        return self.summary()

    def _out_of_time(self) -> bool:
        """Whether the training has used its ``time_limit_s`` (then ``progress.stop_reason`` says so; a
        resume with a larger limit, ``choreo train --time-limit``, continues it)."""
        limit = self.config.time_limit_s
        if limit <= 0 or self.progress.elapsed_s < limit:
            return False
        self.progress.stop_reason = (f"time limit: {self.progress.elapsed_s / 60:.1f} min of {limit / 60:.0f}, "
                                     f"{self.progress.adversarial_done} of {self.config.epochs} adversarial epochs")
        return True

    def generate_all(self) -> list[torch.Tensor]:
        """G's dance (T_i, J) for every training dance, differentiable."""
        return [self.G(f)[0] for f in self.data.features]

    def generate_for_training(self) -> tuple[list[torch.Tensor], list[torch.Tensor], list[np.ndarray]]:
        """G's dances twice, equal in value: for L_sim, and for the stability term, whose gradient
        reaches the pose head only with weight ``pose_stability_weight`` (the amplitude gate fully);
        and the dances MuJoCo judges (:meth:`_stabilize`; the stability songs too)."""
        w = self.config.pose_stability_weight
        sim_outs, stab_outs, gates = [], [], []
        for f in self.data.features + self.data.stability_features:
            pose, gate = self.G.parts(f)
            if gate is None:
                sim_outs.append(self.G.compose(pose, None)[0])
                stab_outs.append(sim_outs[-1])
                continue
            sim_outs.append(self.G.compose(pose, gate)[0])
            gates.append(gate[0].detach())
            pose_s = pose.detach() + w * (pose - pose.detach()) if w != 1.0 else pose
            stab_outs.append(self.G.compose(pose_s, gate)[0])
        if gates:
            g = torch.cat(gates, dim=0)
            legs = torch.from_numpy(self.legs).to(g.device)
            self._gate_means = (float(g[:, legs].mean()) if legs.any() else math.nan, float(g[:, ~legs].mean()))
        shifts, dances = self._stabilize(stab_outs)  # equal in value: one pass of the stages serves both
        if self.stabilizer is not None:
            sim_outs = [o + shift for o, shift in zip(sim_outs, shifts)]
            stab_outs = [o + shift for o, shift in zip(stab_outs, shifts)]
        if self.config.judge_as_exported:  # D's windows are of the dances MuJoCo plays; L_sim's are not
            stab_outs = [o + torch.from_numpy(d - o.detach().cpu().numpy()).to(o.device, o.dtype)
                         for o, d in zip(stab_outs, dances)]
        return sim_outs[:len(self.data.features)], stab_outs, dances

    def pretrain_epoch(self) -> dict[str, Any]:
        self.G.train()
        for group in self.opt.pre.param_groups:
            group["lr"] = self.config.pretrain_lr_at(self.progress.pretrain_done)
        outs = self.generate_all()
        loss = mean_similarity(outs, self.data.similarity_targets)
        mse_value = self._mse_to_human(outs, loss)
        self.opt.pre.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.G.parameters(), self.config.grad_clip)
        self.opt.pre.step()
        self.progress.pretrain_done += 1
        if self.progress.pretrain_done == self.config.pretrain_epochs:
            self._end_pretraining()
        return EpochRecord("pretrain", self.done_epochs, mse_value, 0.0).to_dict()

    def _mse_to_human(self, outs: list[torch.Tensor], loss: torch.Tensor) -> float:
        """The reported MSE: to p^H itself, whatever L_sim's targets (``loss`` when they are p^H)."""
        if self.data.similarity_targets is self.data.targets:
            return float(loss.detach())
        with torch.no_grad():
            return float(mean_similarity(outs, self.data.targets))

    def _end_pretraining(self) -> None:
        """Keep G-only, then start the gate where G's own dances stand
        (:func:`choreo.training.start.find_gate_start`)."""
        self.progress.g_only = ckpt.state_to_cpu(self.G.state_dict())
        found = None if not self.config.base_search or self.G.gate_head is None else start.find_gate_start(
            self.G, self.legs, self.config, self._gate_stands, body_share=self.progress.body_share,
            leg_margin=self.progress.leg_margin)
        if found is not None:
            self.progress.leg_gate_start, self.progress.body_gate_start = found

    def _gate_stands(self, body: float, legs: float) -> bool:
        """Set G's gate to the shares ``body`` and ``legs`` (:func:`choreo.training.start.set_gate`),
        then whether MuJoCo keeps the robot standing through every training dance and stability
        song as G generates it, on the nominal servos and the margin variants (a stable epoch's test)."""
        start.set_gate(self.G, self.legs, body, legs)
        with torch.no_grad():
            _, dances = self._stabilize([self.G(f)[0] for f in self.data.features + self.data.stability_features])
        trajectories = [Trajectory.from_fps(self.robot.joint_names, a) for a in dances]
        margin = self.margin.plays(trajectories)  # the start must be stable as the epochs count it
        return self.simulator.all_stand(trajectories + [t for t, _ in margin],
                                        models=[None] * len(trajectories) + [m for _, m in margin])

    def adversarial_epoch(self) -> dict[str, Any]:
        """One epoch of the adversarial phase (module docstring, steps a-d); returns its metrics record."""
        if self.progress.g_only is None:
            self._end_pretraining()
        self.G.train()
        self.D.train()
        clock = Stopwatch(digits=4)  # seconds in each stage of the epoch (for the log and the benchmark)
        outs, stab_outs, dances = self.generate_for_training()
        batch = self._sample_windows(stab_outs, dances)
        clock.lap("generate")
        trajs = batch.trajectories(self.robot.joint_names)
        margin = self.margin.plays(trajs[:len(batch.full)])
        results = self.simulator.play_many(trajs + [t for t, _ in margin],
                                           models=[None] * len(trajs) + [m for _, m in margin])
        clock.lap("simulate")
        rollouts = self._label(batch, results[:len(trajs)], results[len(trajs):])
        fall_win, fall_valid, fall_slots = self._fall_windows(stab_outs)
        slots = np.concatenate([rollouts.slots, fall_slots])
        d_accuracy, d_auc = self._held_out(slots)  # on the new windows before D learns them
        d_loss = self._train_discriminator(slots)
        clock.lap("discriminator")
        windows, valid = torch.cat([batch.windows, fall_win]), np.concatenate([batch.valid, fall_valid])
        loss = self._generator_loss(outs, windows, valid)
        if rollouts.stable:
            self.progress.stable_epochs += 1
        self._keep_best(rollouts, loss.mse, trajs[:len(batch.full)])
        rolled_back = self._track_stability(rollouts.stable)
        if self.progress.adversarial_done >= self.config.d_warmup_epochs and not rolled_back:
            self._step_generator(loss, rollouts.stable)  # D first learns G-only's dances
        clock.lap("generator_step")
        self.progress.adversarial_done += 1
        return self._adversarial_record(loss, rollouts, d_loss, d_accuracy, d_auc, rolled_back, clock.laps)

    def _sample_windows(self, stab_outs: list[torch.Tensor], dances: list[np.ndarray]) -> WindowBatch:
        """The epoch's windows of G's dances ``stab_outs`` (:func:`choreo.training.windows.sample_windows`;
        ``dances``: the whole dances as MuJoCo judges them) and one
        variant each: scaled toward the base pose (kind 0), or, for a share ``human_variant_share``
        of them spread evenly (0.5: the odd ones), blended toward p^H (kind 1)."""
        cfg, ramp, length = self.config, self.config.ramp_frames, self.config.window_frames
        frames = [d.frames for d in self.dances] + [f.shape[1] for f in self.data.stability_features]
        windows = sample_windows(self.rng, frames, cfg.windows_per_epoch, ramp, length, cfg.start_fraction,
                                 cfg.hard_fraction, self.progress.last_falls)
        win, valid = build_windows(stab_outs, windows, self.data.stand, ramp, length)
        win_np = win.detach().cpu().numpy().astype(np.float64)
        i = np.arange(len(win_np))
        kind = (np.floor((i + 1) * cfg.human_variant_share) > np.floor(i * cfg.human_variant_share)).astype(int)
        variants = perturb(self.rng, win_np, self.base, self.robot.lower, self.robot.upper, self.legs,
                           leg_scale=(0.0, self.progress.leg_scale))
        if kind.any():
            with torch.no_grad():
                human, _ = build_windows(self.data.targets, windows, self.data.stand, ramp, length)
            blended = blend_toward(self.rng, win_np, human.cpu().numpy().astype(np.float64), self.legs,
                                   leg_share=self.progress.blend_share)
            variants = np.where(kind[:, None, None] == 0, variants, blended)
        return WindowBatch(dances, win, valid, win_np, variants, kind)

    def _label(self, batch: WindowBatch, results: list[Any], margin: list[Any]) -> Rollouts:
        """Read MuJoCo's results for ``batch``: the whole dances give the completion ratios, the
        stable flag (with the ``margin`` results: the whole dances on the margin variants) and the
        falls the next windows look at; the windows' and variants' F_t go into the replay buffer;
        the variants' ranges adapt to keep about half of them standing."""
        progress, frames = self.progress, self.buffer.frames
        full_res, win_res = results[:len(batch.full)], results[len(batch.full):]
        progress.last_falls = [None if not r.fell else int(np.argmax(r.fallen)) for r in full_res]
        falls = np.array([int(np.argmax(r.fallen)) if r.fell else frames for r in win_res], dtype=np.int64)
        slots = self._store(np.concatenate([batch.angles, batch.variants]), np.concatenate([batch.valid, batch.valid]),
                            falls)
        stood = falls[len(batch.angles):] >= frames
        progress.leg_scale = adapt_range(progress.leg_scale, stood[batch.kind == 0], 0.02, 1.5)
        progress.blend_share = adapt_range(progress.blend_share, stood[batch.kind == 1], 0.02, 1.0)
        dances = len(self.dances)
        return Rollouts(completion=[r.completion_ratio for r in full_res[:dances]],
                        song_completion=[r.completion_ratio for r in full_res[dances:]],
                        stable=all(not r.fell for r in full_res + list(margin)),
                        window_fall_rate=float(np.mean(falls[:len(batch.angles)] < frames)), slots=slots,
                        motion=motion_parts(batch.full[:dances], [d.angles for d in self.dances], self.legs))

    def _store(self, windows: np.ndarray, valid: np.ndarray, falls: np.ndarray) -> np.ndarray:
        """Put ``windows`` (N, F, J) rad, their ``valid`` frames and first fallen frames (N,) into the
        replay buffer, with D's support features; returns their slots (N,)."""
        windows = windows.astype(np.float32)
        support = None if self.D.support is None else \
            self.D.support_inputs(torch.from_numpy(windows).to(self.device)).detach().cpu().numpy()
        return self.buffer.add(windows, valid, falls, support)

    def _fall_windows(self, stab_outs: list[torch.Tensor]) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
        """``fall_windows`` windows (N, F, J) of each whole dance that fell in this epoch's rollout
        (``progress.last_falls``, :func:`choreo.training.windows.fall_windows`), differentiable in
        ``stab_outs``; their valid frames (N,) and replay buffer slots (N,), labelled by that rollout."""
        cfg = self.config
        picked, falls = fall_windows(self.rng, self.progress.last_falls, cfg.fall_windows, cfg.ramp_frames,
                                     cfg.window_frames)
        if not picked:
            empty = stab_outs[0].new_zeros((0, cfg.ramp_frames + cfg.window_frames, self.robot.dof))
            return empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        win, valid = build_windows(stab_outs, picked, self.data.stand, cfg.ramp_frames, cfg.window_frames)
        return win, valid, self._store(win.detach().cpu().numpy(), valid, falls)

    def _generator_loss(self, outs: list[torch.Tensor], windows: torch.Tensor, valid: np.ndarray) -> GeneratorLoss:
        """Eq. 9: L_sim on the whole dances ``outs``, the stability term through D on the ``windows``
        (N, F, J) of them, their ``valid`` (N,) frames."""
        logits = self.D.logits(windows)
        prob = torch.sigmoid(logits)
        dance_frames = np.arange(windows.shape[1])[None, :] < valid[:, None]
        mask = torch.from_numpy(dance_frames.astype(np.float32)).to(self.device)
        total, sim_loss, stab = generator_loss(outs, self.data.similarity_targets, prob, logits=logits, beta=self.beta,
                                               fall_mask=mask, stability_weight=self.progress.stability_boost)
        mse_value = self._mse_to_human(outs, sim_loss)
        with torch.no_grad():
            bce = stability_loss(prob, mask, beta=torch.ones_like(prob), logits=logits)
        return GeneratorLoss(total, sim_loss, stab, mse_value, float(bce))

    def _keep_best(self, rollouts: Rollouts, mse: float, dances: list[Trajectory]) -> None:
        """Keep G's state as the "dancehat" model if this epoch beats the best so far: stable first
        (and, before a stable epoch is kept, its whole ``dances`` must stand on ``best_margin_servos``
        more variants, else it ranks below every epoch that did), then the highest completion ratio,
        then the lowest MSE (the state that made this dance)."""
        progress = self.progress
        key = (0.0 if rollouts.stable else 1.0, -float(np.mean(rollouts.completion)), mse)
        if key[0] == 0.0 and (progress.best_key is None or key < progress.best_key) \
                and not self.margin.stands_for_best(self.simulator, dances, ckpt.state_digest(self.G.state_dict())):
            key = (0.5, *key[1:])
        if progress.best_key is None or key < progress.best_key:
            progress.best_key = key
            progress.best = ckpt.state_to_cpu(self.G.state_dict())
            progress.best_epoch = self.done_epochs + 1

    def _step_generator(self, loss: GeneratorLoss, stable: bool) -> None:
        """G's step on Eq. 9. In an epoch whose dances fell (``gate_yields_when_falling``), L_sim keeps
        shaping the pose but may not open the gate further. D's gradients from this step are discarded."""
        self._set_g_learning_rates()
        self.opt.g.zero_grad(set_to_none=True)
        gate = gate_parameters(self.G)
        if stable or not gate or not self.config.gate_yields_when_falling:
            loss.total.backward()
        else:
            loss.similarity.backward(retain_graph=True)
            for p in gate:
                p.grad = None
            loss.stability.backward()
        torch.nn.utils.clip_grad_norm_(self.G.parameters(), self.config.grad_clip)
        self.opt.g.step()
        self.opt.d.zero_grad(set_to_none=True)

    def _adversarial_record(self, loss: GeneratorLoss, rollouts: Rollouts, d_loss: float, d_accuracy: float,
                            d_auc: float, rolled_back: bool, timing: dict[str, float]) -> dict[str, Any]:
        """The metrics log's line for the adversarial epoch just done."""
        progress, completion, songs = self.progress, rollouts.completion, rollouts.song_completion
        return EpochRecord(
            "adversarial", self.done_epochs, loss.mse, 0.0, bce=loss.bce, stability_loss=float(loss.stability.detach()),
            d_loss=d_loss, d_accuracy=d_accuracy, d_auc=None if math.isnan(d_auc) else round(d_auc, 4),
            completion_ratio=float(np.mean(completion)),
            min_completion_ratio=float(np.min(completion)), stable=rollouts.stable,
            stable_epochs=progress.stable_epochs, window_fall_rate=rollouts.window_fall_rate,
            leg_scale=round(progress.leg_scale, 4), blend_share=round(progress.blend_share, 4),
            gate_legs=round(self._gate_means[0], 4), gate_body=round(self._gate_means[1], 4),
            completion=[round(c, 5) for c in completion], timing=timing,
            stability_song_completion=float(np.mean(songs)) if songs else None,
            rolled_back=rolled_back, step_scale=round(progress.step_scale, 4),
            stability_boost=round(progress.stability_boost, 4), upper_share=self._upper_share,
            **{f"motion_{k}": None if math.isnan(v) else round(v, 4) for k, v in rollouts.motion.items()},
        ).to_dict()

    def _track_stability(self, stable: bool) -> bool:
        """Keep G at its last stable state (``fall_rollback``); True when G was just rolled back.

        A stable epoch becomes the anchor (G and its optimizer before this epoch's step) and lets
        the step scale grow back; a fall after it restores the anchor, shrinks the step scale and
        skips the G step, so the next tries start from a dance known to stand with smaller steps:
        the gate settles at the fall boundary instead of swinging across it. The scale stays at or
        above ``rollback_min_scale``: at the boundary a fall can follow any step however small
        (measured: NAO kept falling after steps scaled down to 1e-4), so shrinking further only stalls.
        Each rollback also doubles the weight of the stability term (``rollback_stability_gain``;
        it decays by 0.9 a stable epoch, down to 1): the step from the anchor then leans toward
        what D predicts stands, instead of repeating the step that fell.
        """
        cfg, progress = self.config, self.progress
        if not cfg.fall_rollback:
            return False
        if stable:
            if progress.anchor is not None:
                progress.step_scale = min(1.0, progress.step_scale * cfg.rollback_grow)
                progress.stability_boost = max(1.0, progress.stability_boost * cfg.rollback_stability_decay)
            progress.anchor = {"generator": ckpt.state_to_cpu(self.G.state_dict()),
                               "opt_g": state.optimizer_state_cpu(self.opt.g)}
            return False
        if progress.anchor is None:
            return False
        self.G.load_state_dict(progress.anchor["generator"])
        self.opt.g.load_state_dict(progress.anchor["opt_g"])
        progress.step_scale = max(cfg.rollback_min_scale, progress.step_scale * cfg.rollback_shrink)
        progress.stability_boost *= cfg.rollback_stability_gain
        return True

    def _set_g_learning_rates(self) -> None:
        """G's Adam rates: the configured ones (the gate's at ``gate_lr_after_stable`` once an epoch
        has been stable: it then moves more slowly along the boundary), times the step scale."""
        gate_share = self.config.gate_lr_after_stable if self.progress.stable_epochs > 0 else 1.0
        self.opt.set_g_rates(gate_share, self.progress.step_scale)

    def _held_out(self, slots: np.ndarray) -> tuple[float, float]:
        """D on buffer ``slots`` it has not been fitted to: its per-frame accuracy (threshold 0.5) and
        ROC AUC; the predictions join the pool of the last ``D_VALIDATION_EPOCHS`` epochs."""
        self.D.eval()
        with torch.no_grad():
            x, y, m = self.buffer.batch(slots, self.device)
            logits = self.D.logits(x, support=self.buffer.features_of(slots, self.device))
            acc = float((((logits > 0).float() == y).float() * m).sum() / m.sum().clamp_min(1))
            hist = fall_prediction.histogram(torch.sigmoid(logits).cpu().numpy(), y.cpu().numpy(), m.cpu().numpy())
        self.D.train()
        self.progress.d_histograms = [*self.progress.d_histograms, hist.tolist()][-D_VALIDATION_EPOCHS:]
        return acc, fall_prediction.auc_from_histogram(hist)

    def _train_discriminator(self, recent: np.ndarray) -> float:
        """``d_steps`` steps of Eq. 10 on batches of the ``recent`` slots and replayed ones; the mean loss."""
        losses = []
        for _ in range(self.config.d_steps):
            slots = self.buffer.sample(self.rng, self.config.d_batch, recent=recent)
            x, y, m = self.buffer.batch(slots, self.device)
            loss = discriminator_loss(self.D.logits(x, support=self.buffer.features_of(slots, self.device)), y, m)
            self.opt.d.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.D.parameters(), self.config.grad_clip)
            self.opt.d.step()
            losses.append(float(loss.detach()))
        return float(np.mean(losses)) if losses else math.nan

    # --- saving --------------------------------------------------------------------------------
    def model_checkpoint(self) -> ckpt.ModelCheckpoint:
        latest = ckpt.state_to_cpu(self.G.state_dict())
        gens = {"latest": latest, "g_only": self.progress.g_only or latest, "dancehat": self.progress.best or latest}
        return ckpt.ModelCheckpoint(
            robot=self.robot.name, joint_names=tuple(self.robot.joint_names),
            lower=self.robot.lower, upper=self.robot.upper, stand_pose=self.stand,
            velocity_limit=self.robot.velocity_limit,
            feature_mean=self.G.feature_mean.cpu().numpy(), feature_std=self.G.feature_std.cpu().numpy(),
            generator_config=self.G.config.to_dict(), generators=gens, stages=self.stages,
            discriminator_config=self.D.config.to_dict(), discriminator_state=ckpt.state_to_cpu(self.D.state_dict()),
            summary=self.summary(),
        )

    def training_state(self) -> dict[str, Any]:
        """Everything ``--resume`` needs (:func:`choreo.training.state.training_state`)."""
        return state.training_state(self)

    def save(self) -> None:
        """Write ``train_state.pt``, ``model.pt``, the metrics log and the plot (each atomically)."""
        files = state.training_files(self.out_dir)
        history = self.progress.history
        self.out_dir.mkdir(parents=True, exist_ok=True)
        ckpt.save_torch_atomic(files["training_state"], self.training_state())
        self.model_checkpoint().save(files["model"])
        write_metrics_log(files["metrics"], history)
        last = history[-1] if history else None
        if last is None or last["epoch"] % 10 == 0 or self.done_epochs >= self.total_epochs:
            write_plot(files["plot"], history, title=f"DanceHAT training, {self.robot.name}")
            write_reliability_plot(files["fall_plot"], self.progress.d_histograms,
                                   title=f"D's fall prediction, {self.robot.name}")

    def summary(self) -> dict[str, Any]:
        """The training's outcome so far (:func:`choreo.training.report.training_summary`)."""
        return training_summary(self.progress, self.robot.name, [d.name for d in self.dances], self.config)
