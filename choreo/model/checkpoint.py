"""Checkpoints: the trained model (``model.pt``) and the full training state (``train_state.pt``).

A checkpoint folder (``choreo.paths.user_checkpoints_dir()/ROBOT/`` unless ``--out``) holds:

- ``model.pt``: what inference and ``choreo evaluate`` need. The robot's name, joint names,
  limits, stand pose and velocity limits; the feature normalisation; the generator's shape
  (``generator.config``, :class:`choreo.model.generator.GeneratorConfig`), the model-based stages its
  dances pass (``generator.stages``, :class:`choreo.body.stages.StageConfig`, one for the checkpoint:
  its three generators were trained with the same stages) and three generator states: ``g_only``
  (pre-trained on L_sim alone: the paper's "G-only"), ``dancehat`` (the stable epoch with the
  lowest MSE, else the latest) and ``latest``; the discriminator; a summary of the training.
  Format 1 (before 2026-12-24) had no ``stages`` entry: the three flags ``plant_feet``,
  ``balance_filter`` and ``step_feet`` sat in the generator's config; :func:`load_model` moves
  them into :attr:`ModelCheckpoint.stages` (the file is not rewritten). Format 2 is written so
  that an older choreo, which would read no stages, refuses the file instead.
- ``train_state.pt``: everything ``choreo train --resume`` needs to continue exactly: model and
  optimiser states, RNG states, the replay buffer of labelled dances, the metrics history.

Both are written atomically (a temporary file renamed into place) and read with
``torch.load(weights_only=True)``: they hold only tensors and plain Python values.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from choreo.body.stages import StageConfig
from choreo.errors import CheckpointError
from choreo.fileio import atomic_path
from choreo.model.discriminator import Discriminator
from choreo.model.generator import Generator
from choreo.paths import builtin_checkpoints_dir, user_checkpoints_dir

FORMAT = "choreo-dancehat"
VERSION = 1  # train_state.pt
MODEL_VERSION = 2  # model.pt: 2 holds the stage flags in "stages" beside G's config, 1 inside it
MODEL_FILE = "model.pt"
STATE_FILE = "train_state.pt"
GENERATOR_KINDS = ("dancehat", "g_only", "latest")


def save_torch_atomic(path: Path, obj: Any) -> None:
    """``torch.save`` through a temporary file and a rename; never leaves a half file.

    It replaces an existing ``path``: training rewrites its own checkpoint every epoch (``choreo
    train`` guards its ``--out`` folder with ``--force`` before it starts)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(obj, buffer)  # serialised here, written by Python: a full disk is an OSError, not torch's RuntimeError
    with atomic_path(path, force=True) as tmp:
        tmp.write_bytes(buffer.getbuffer())


def load_torch(path: Path, what: str) -> dict[str, Any]:
    """Read a file written by :func:`save_torch_atomic`; corrupt or foreign files raise CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist; train one with 'choreo train' or pass --checkpoint")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        raise CheckpointError(
            f"{path} is not a readable choreo {what} ({type(exc).__name__}); retrain or re-copy it") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("kind") != what:
        raise CheckpointError(f"{path} is not a choreo {what}; give a file written by 'choreo train'")
    if int(data.get("version", 0)) > (MODEL_VERSION if what == "model" else VERSION):
        raise CheckpointError(f"{path} was written by a newer choreo (format {data.get('version')}); upgrade choreo")
    return data


def state_digest(state: dict[str, torch.Tensor]) -> str:
    """The sha256 of a state dict's names, dtypes, shapes and values: equal exactly where the states are."""
    h = hashlib.sha256()
    for name in sorted(state):
        value = state[name].detach().cpu().contiguous()
        h.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
        h.update(value.numpy().tobytes())
    return h.hexdigest()


def state_to_cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in state.items()}


@dataclass
class ModelCheckpoint:
    """A loaded ``model.pt``. Arrays are (J,) in the order of :attr:`joint_names`."""

    robot: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    stand_pose: np.ndarray
    velocity_limit: np.ndarray
    feature_mean: np.ndarray
    feature_std: np.ndarray
    generator_config: dict[str, Any]
    generators: dict[str, dict[str, torch.Tensor]]
    stages: StageConfig = field(default_factory=StageConfig)  # the stages after G, for all its generators
    discriminator_config: dict[str, Any] | None = None
    discriminator_state: dict[str, torch.Tensor] | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def generator(self, which: str = "dancehat") -> Generator:
        """The generator ``which`` (``dancehat``, ``g_only`` or ``latest``), in eval mode on the CPU."""
        if which not in self.generators:
            raise CheckpointError(f"checkpoint {self.path} has no '{which}' generator (has {sorted(self.generators)})")
        return Generator.from_state(self.generator_config, self.generators[which])

    def discriminator(self) -> Discriminator:
        if self.discriminator_state is None or self.discriminator_config is None:
            raise CheckpointError(f"checkpoint {self.path} has no discriminator")
        return Discriminator.from_state(self.discriminator_config, self.discriminator_state)

    def check_robot(self, robot: Any) -> None:
        """Raise :class:`CheckpointError` unless this checkpoint was trained for ``robot``."""
        where = self.path or "the checkpoint"
        if self.robot != robot.name:
            raise CheckpointError(
                f"{where} was trained for robot '{self.robot}', not '{robot.name}'; "
                f"pass --robot {self.robot} or a checkpoint trained for {robot.name}"
            )
        if tuple(self.joint_names) != tuple(robot.joint_names):
            raise CheckpointError(
                f"{where} was trained for a robot '{self.robot}' with other joints; retrain it for the current robot"
            )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": FORMAT, "kind": "model", "version": MODEL_VERSION,
            "robot": self.robot, "joint_names": list(self.joint_names),
            "normalisation": {
                "lower": torch.as_tensor(self.lower, dtype=torch.float64),
                "upper": torch.as_tensor(self.upper, dtype=torch.float64),
                "stand_pose": torch.as_tensor(self.stand_pose, dtype=torch.float64),
                "velocity_limit": torch.as_tensor(self.velocity_limit, dtype=torch.float64),
                "feature_mean": torch.as_tensor(self.feature_mean, dtype=torch.float64),
                "feature_std": torch.as_tensor(self.feature_std, dtype=torch.float64),
            },
            "generator": {"config": self.generator_config, "stages": self.stages.to_dict(),
                          "states": self.generators},
            "summary": self.summary,
        }
        if self.discriminator_state is not None:
            out["discriminator"] = {"config": self.discriminator_config, "state": self.discriminator_state}
        return out

    def save(self, path: Path) -> None:
        save_torch_atomic(path, self.to_dict())


def model_path(path: Path) -> Path:
    """``path`` itself if it is a file, else ``path/model.pt``."""
    path = Path(path)
    return path / MODEL_FILE if path.is_dir() else path


def load_model(path: Path, robot: Any | None = None) -> ModelCheckpoint:
    """Read a ``model.pt`` (or a folder holding one); with ``robot``, check it matches."""
    path = model_path(path)
    data = load_torch(path, "model")
    try:
        norm = data["normalisation"]
        gen = data["generator"]
        disc = data.get("discriminator")
        config, stages = StageConfig.split(dict(gen["config"]))  # format 1: the flags in G's config
        if "stages" in gen:
            stages = StageConfig.from_dict(dict(gen["stages"]))
        ckpt = ModelCheckpoint(
            robot=str(data["robot"]),
            joint_names=tuple(str(n) for n in data["joint_names"]),
            lower=norm["lower"].numpy(), upper=norm["upper"].numpy(),
            stand_pose=norm["stand_pose"].numpy(), velocity_limit=norm["velocity_limit"].numpy(),
            feature_mean=norm["feature_mean"].numpy(), feature_std=norm["feature_std"].numpy(),
            generator_config=config, generators=dict(gen["states"]), stages=stages,
            discriminator_config=None if disc is None else dict(disc["config"]),
            discriminator_state=None if disc is None else disc["state"],
            summary=dict(data.get("summary", {})), path=path,
        )
        ckpt.generator("dancehat" if "dancehat" in ckpt.generators else next(iter(ckpt.generators)))
    except (KeyError, TypeError, AttributeError, RuntimeError, ValueError) as exc:
        raise CheckpointError(
            f"{path} is an incomplete choreo model ({type(exc).__name__}: {exc}); retrain it") from None
    check_finite(norm, path, "normalisation")
    for which, state in ckpt.generators.items():
        check_finite(state, path, f"generator '{which}'")
    if ckpt.discriminator_state is not None:
        check_finite(ckpt.discriminator_state, path, "discriminator")
    if robot is not None:
        ckpt.check_robot(robot)
    return ckpt


def check_finite(tensors: dict[str, Any], path: Path, where: str) -> None:
    """Raise :class:`CheckpointError` naming the first tensor in ``tensors`` (nested dicts) with NaN or inf.

    Such weights make every dance NaN; they come from a diverged training or a damaged file."""
    if not isinstance(tensors, dict):  # not a state dict: load_model's shape checks report that
        return
    for name, value in tensors.items():
        if isinstance(value, dict):
            check_finite(value, path, f"{where} {name}")
        elif isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = "NaN" if bool(torch.isnan(value).any()) else "infinite values"
            raise CheckpointError(f"{path}: {where} tensor '{name}' holds {bad}; the file is damaged or its "
                                  "training diverged: retrain, or use another --checkpoint")


def load_training_state(path: Path, robot: Any) -> dict[str, Any]:
    """Read a ``train_state.pt`` (file or folder) and check it belongs to ``robot``."""
    path = Path(path)
    path = path / STATE_FILE if path.is_dir() else path
    data = load_torch(path, "training state")
    if data.get("robot") != robot.name:
        raise CheckpointError(
            f"{path} is a training state for robot '{data.get('robot')}', not '{robot.name}'; "
            f"use another --out folder or --robot {data.get('robot')}"
        )
    if tuple(data.get("joint_names", ())) != tuple(robot.joint_names):
        raise CheckpointError(f"{path} was trained for other joints of robot '{robot.name}'; start a new training")
    for part in ("generator", "discriminator"):
        if isinstance(data.get(part), dict):
            check_finite(data[part], path, part)
    return data


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's state as plain Python values (safe for ``weights_only`` loading)."""
    return _plain(rng.bit_generator.state)


def restore_rng(state: dict[str, Any]) -> np.random.Generator:
    bit = getattr(np.random, state["bit_generator"])()
    bit.state = state
    return np.random.Generator(bit)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def default_checkpoint(robot_name: str) -> Path:
    """The user's trained model for the robot if there is one, else the shipped one."""
    for base in (user_checkpoints_dir(), builtin_checkpoints_dir()):
        path = base / robot_name / MODEL_FILE
        if path.is_file():
            return path
    raise CheckpointError(
        f"no trained model for robot {robot_name} (looked in {user_checkpoints_dir() / robot_name} and "
        f"{builtin_checkpoints_dir() / robot_name}); run 'choreo train --robot {robot_name}' or pass --checkpoint"
    )
