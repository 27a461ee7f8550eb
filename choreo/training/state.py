"""The training state (``train_state.pt``): what ``--resume`` needs to continue a training exactly,
and the rules for the folder a training writes to.

A training state is one dict (:func:`training_state`, read back by :func:`restore`):

- the header: ``format``, ``kind``, ``version``, ``robot``, ``joint_names``, ``config`` (the
  :class:`~choreo.training.config.TrainConfig`) and ``dataset`` (:func:`dataset_signature`);
- the :data:`PARTS`: G, D, their three Adam optimizers, numpy's and torch's random states and the
  replay buffer;
- the fields of :class:`Progress`, the loop's own counters and bookkeeping, under their names.

Each saved thing is listed once, in :data:`PARTS` or in :class:`Progress`, so saving and restoring
cannot drift apart.

Folder rules (:func:`check_training_folder`): a new training does not replace one already saved
in its folder without ``force``; a resume needs a saved training of the same robot
(:func:`load_for_resume`: and of the same dances).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from choreo.errors import CheckpointError, OutputExistsError
from choreo.model import checkpoint as ckpt
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance
from choreo.training.replay import ReplayBuffer

METRICS_FILE = "metrics.jsonl"
PLOT_FILE = "training.png"
FALL_PLOT_FILE = "fall_prediction.png"  # D's reliability on held-out frames


def _identity(value: Any) -> Any:
    return value


def _kept(load: Callable[[Any], Any] = _identity, save: Callable[[Any], Any] = _identity,
          optional: bool = False) -> dict[str, Any]:
    """A :class:`Progress` field's metadata: how its value is read back (``load``) and written
    (``save``); ``optional`` fields may be missing from states saved before they existed (their
    default is then used)."""
    return {"load": load, "save": save, "optional": optional}


def _falls_to_file(falls: list[int | None]) -> list[int]:
    return [-1 if f is None else int(f) for f in falls]


def _falls_from_file(falls: list[int]) -> list[int | None]:
    return [None if f < 0 else int(f) for f in falls]


def _key_to_file(key: tuple[float, ...] | None) -> list[float] | None:
    return None if key is None else list(key)


def _key_from_file(key: list[float] | None) -> tuple[float, ...] | None:
    return None if key is None else tuple(key)


@dataclass
class Progress:
    """Where a training stands: all the loop changes besides the :data:`PARTS`, saved in the
    training state under these names."""

    history: list[dict[str, Any]] = field(default_factory=list, metadata=_kept(list))  # one metrics record an epoch
    pretrain_done: int = field(default=0, metadata=_kept(int))
    adversarial_done: int = field(default=0, metadata=_kept(int))
    stable_epochs: int = field(default=0, metadata=_kept(int))
    # per training dance, then stability song: the first fallen frame of its last simulation (None: it stood)
    last_falls: list[int | None] = field(default_factory=list, metadata=_kept(_falls_from_file, _falls_to_file))
    g_only: dict[str, torch.Tensor] | None = field(default=None, metadata=_kept())  # G after pre-training
    best: dict[str, torch.Tensor] | None = field(default=None, metadata=_kept())  # G of the "dancehat" model
    # the best epoch's (0 if stable else 1, -mean completion ratio, MSE): lower is better
    best_key: tuple[float, ...] | None = field(default=None, metadata=_kept(_key_from_file, _key_to_file))
    best_epoch: int | None = field(default=None, metadata=_kept())
    elapsed_s: float = field(default=0.0, metadata=_kept(float))  # training time so far, s (saving excluded)
    leg_scale: float = field(default=1.0, metadata=_kept(float))  # the variants' leg perturbation range
    blend_share: float = field(default=1.0, metadata=_kept(float))  # the variants' blend toward p^H
    base_fraction: float = field(default=0.0, metadata=_kept(float))  # the base pose's share of the human posture
    # the share of the dancer's motion outside the legs, and of the projected leg motion, that stood on the base
    body_share: float = field(default=1.0, metadata=_kept(float, optional=True))
    leg_margin: float | None = field(default=None, metadata=_kept(optional=True))
    start_note: str = field(default="", metadata=_kept(str, optional=True))  # why the body share is below 1
    # whether the stages after G hold the upper body back where the feet cannot (choreo.body.reaction)
    limit_reaction: bool = field(default=False, metadata=_kept(bool, optional=True))
    stop_reason: str = field(default="", metadata=_kept(str, optional=True))  # why the training stopped early
    leg_gate_start: float | None = field(default=None, metadata=_kept(optional=True))
    body_gate_start: float | None = field(default=None, metadata=_kept(optional=True))
    # G and its optimizer at the last stable epoch ({"generator", "opt_g"}), what a rollback returns to
    anchor: dict[str, Any] | None = field(default=None, metadata=_kept(optional=True))
    step_scale: float = field(default=1.0, metadata=_kept(float, optional=True))  # G's step scale (rollbacks shrink it)
    stability_boost: float = field(default=1.0, metadata=_kept(float, optional=True))  # factor on the stability term
    # D's held-out predictions of the last epochs (choreo.training.fall_prediction.histogram, as lists)
    d_histograms: list[list[list[int]]] = field(default_factory=list, metadata=_kept(list, optional=True))

    def to_state(self) -> dict[str, Any]:
        """The fields as the training state stores them."""
        return {f.name: f.metadata["save"](getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Progress:
        """The fields read back from a training state (a missing required field: ``KeyError``)."""
        kept = {}
        for f in fields(cls):
            if f.name in state or not f.metadata["optional"]:
                kept[f.name] = f.metadata["load"](state[f.name])
        return cls(**kept)


class Trainable(Protocol):
    """What a training state is made of (:class:`choreo.training.trainer.Trainer`)."""

    robot: Any  # choreo.robot.model.Robot
    config: TrainConfig
    dances: list[TrainingDance]
    progress: Progress
    G: torch.nn.Module
    D: torch.nn.Module
    opt: Any  # choreo.training.networks.Optimizers
    rng: np.random.Generator
    buffer: ReplayBuffer


@dataclass(frozen=True)
class Part:
    """One saved part of a training: its key in the state, how it is saved, how it is restored."""

    key: str
    save: Callable[[Trainable], Any]
    load: Callable[[Trainable, Any], Any]


def _set(name: str, read: Callable[[Any], Any]) -> Callable[[Trainable, Any], None]:
    return lambda trainer, value: setattr(trainer, name, read(value))


def optimizer_state_cpu(opt: torch.optim.Optimizer) -> dict[str, Any]:
    """A copy of an optimizer's state dict with its tensors on the CPU."""
    state = copy.deepcopy(opt.state_dict())
    for s in state["state"].values():
        for k, v in list(s.items()):
            if isinstance(v, torch.Tensor):
                s[k] = v.detach().cpu()
    return state


PARTS = (
    Part("generator", lambda t: ckpt.state_to_cpu(t.G.state_dict()), lambda t, v: t.G.load_state_dict(v)),
    Part("discriminator", lambda t: ckpt.state_to_cpu(t.D.state_dict()), lambda t, v: t.D.load_state_dict(v)),
    Part("opt_pre", lambda t: optimizer_state_cpu(t.opt.pre), lambda t, v: t.opt.pre.load_state_dict(v)),
    Part("opt_g", lambda t: optimizer_state_cpu(t.opt.g), lambda t, v: t.opt.g.load_state_dict(v)),
    Part("opt_d", lambda t: optimizer_state_cpu(t.opt.d), lambda t, v: t.opt.d.load_state_dict(v)),
    Part("numpy_rng", lambda t: ckpt.rng_state(t.rng), _set("rng", ckpt.restore_rng)),
    Part("torch_rng", lambda t: torch.get_rng_state(), lambda t, v: torch.set_rng_state(v)),
    Part("buffer", lambda t: t.buffer.state(), _set("buffer", ReplayBuffer.from_state)),
)
"""The networks, optimizers, random states and replay buffer, in the order they are restored."""


def dataset_signature(dances: list[TrainingDance]) -> list[list[Any]]:
    """What a resume checks the dances against: ``[name, frames]`` of each dance, in order."""
    return [[d.name, d.frames] for d in dances]


def training_state(trainer: Trainable) -> dict[str, Any]:
    """The training state of ``trainer`` (module docstring), its tensors on the CPU."""
    header = {"format": ckpt.FORMAT, "kind": "training state", "version": ckpt.VERSION,
              "robot": trainer.robot.name, "joint_names": list(trainer.robot.joint_names),
              "config": trainer.config.to_dict(), "dataset": dataset_signature(trainer.dances)}
    return {**header, **{part.key: part.save(trainer) for part in PARTS}, **trainer.progress.to_state()}


def restore(trainer: Trainable, state: dict[str, Any]) -> Progress:
    """Load the :data:`PARTS` of ``state`` into ``trainer``; returns its :class:`Progress`."""
    for part in PARTS:
        part.load(trainer, state[part.key])
    return Progress.from_state(state)


def training_files(folder: Path) -> dict[str, Path]:
    """The files a training writes into its folder, by what they hold."""
    folder = Path(folder)
    return {"model": folder / ckpt.MODEL_FILE, "training_state": folder / ckpt.STATE_FILE,
            "metrics": folder / METRICS_FILE, "plot": folder / PLOT_FILE,
            "fall_plot": folder / FALL_PLOT_FILE}


def check_training_folder(folder: Path, robot: Any, resume: bool, force: bool) -> None:
    """Refuse a folder a training cannot use, before any data is prepared: a file in its place; with
    ``resume`` a folder with no training state, or one of another robot; without ``resume`` a folder
    that holds a training, unless ``force`` (the new training then replaces it as it saves)."""
    folder = Path(folder)
    state_file = folder / ckpt.STATE_FILE
    if folder.exists() and not folder.is_dir():
        raise OutputExistsError(f"{folder} is a file; give a folder for the checkpoints")
    if resume and not state_file.is_file():
        raise CheckpointError(f"nothing to resume: {state_file} does not exist; start a training without --resume")
    if not resume and state_file.exists() and not force:
        raise OutputExistsError(f"{folder} already holds a training; pass --resume to continue it "
                                "or --force to start over")
    if resume:
        ckpt.load_training_state(folder, robot)  # another robot's training


def load_for_resume(folder: Path, robot: Any, dances: list[TrainingDance]) -> dict[str, Any]:
    """The training state saved in ``folder``, checked to belong to ``robot`` and ``dances``."""
    state = ckpt.load_training_state(Path(folder), robot)
    if state["dataset"] != dataset_signature(dances):
        raise CheckpointError(
            f"the training in {folder} used other dances ({len(state['dataset'])}); "
            "resume with the same --data or start a new training with --force"
        )
    return state


def resolved_config(state: dict[str, Any] | None, config: TrainConfig | None, epochs: int | None = None,
                    threads: int | None = None, time_limit_s: float | None = None) -> TrainConfig:
    """The config a training runs with: a resumed one's own (``state``), else a copy of ``config``
    (default: :class:`TrainConfig`'s); ``epochs``, ``threads`` and ``time_limit_s`` override its
    adversarial epochs, MuJoCo threads and time limit. Its torch threads are fixed here and stored, so a resume computes the same way."""
    if state is not None:
        cfg = TrainConfig.from_dict(state["config"])
    else:
        cfg = copy.deepcopy(config) if config is not None else TrainConfig()
    if epochs is not None:
        cfg.epochs = int(epochs)
    if threads is not None:
        cfg.threads = int(threads)
    if time_limit_s is not None:
        cfg.time_limit_s = float(time_limit_s)
    cfg.torch_threads = cfg.resolved_torch_threads()
    return cfg
