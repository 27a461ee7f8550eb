"""G, D and their Adam optimizers as a training builds them (paper Sec. III-B, IV-C).

G starts at the robot's stand pose, its music features normalised by the training dances' mean
and std, its leg filter on the leg joints (:func:`choreo.body.support.leg_mask`). The optimizers:
``pre`` moves G's pose parameters in pre-training (the amplitude gate stays open while G imitates);
``g`` moves them in the adversarial phase, with the gate's weight and bias in groups of their own
(their own rates, less momentum); ``d`` moves D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from choreo.body.support import leg_mask
from choreo.model.discriminator import Discriminator, DiscriminatorConfig
from choreo.model.generator import Generator, GeneratorConfig
from choreo.model.support_features import SupportFeatures
from choreo.motion.trajectory import FPS
from choreo.robot.model import Robot
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def feature_normalisation(dances: list[TrainingDance]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (18,) of the training features over all frames."""
    allf = np.concatenate([d.features for d in dances], axis=0).astype(np.float64)
    return allf.mean(axis=0), np.maximum(allf.std(axis=0), 1e-3)


def build_generator(robot: Robot, config: TrainConfig, dances: list[TrainingDance],
                    device: torch.device) -> Generator:
    """A new G for ``robot`` (``config``'s width and leg filter), its base pose the stand pose."""
    stand = robot.stand_pose.astype(np.float64)
    mean, std = feature_normalisation(dances)
    g_config = GeneratorConfig(joints=robot.dof, channels=config.channels,
                               leg_smoothing=config.leg_smoothing_s * FPS, fade_in=config.fade_in_s * FPS,
                               filter_after_clip=config.leg_filter_after_clip, gate_kernel=config.gate_kernel,
                               leg_limit_fit=config.leg_limit_fit, fade_body=config.fade_body,
                               amplitude_gate=config.amplitude_gate)
    G = Generator(g_config, robot.lower, robot.upper, mean, std, init_pose=stand, base_pose=stand).to(device)
    G.set_smoothed_joints(leg_mask(robot))  # a no-op filter when leg_smoothing_s is 0
    return G


def build_discriminator(robot: Robot, config: TrainConfig, device: torch.device) -> Discriminator:
    """A new D for ``robot``, ``d_hidden`` wide; with ``d_support`` it also reads the feet's and the
    CoM's places (:class:`choreo.model.support_features.SupportFeatures`) where the robot names its
    feet and its joints are hinges and slides (else D reads angles and speeds alone)."""
    support = None
    if config.d_support:
        try:
            support = SupportFeatures.from_robot(robot)
        except ValueError:
            support = None
    d_config = DiscriminatorConfig(joints=robot.dof, hidden=config.d_hidden, support=support is not None)
    return Discriminator(d_config, robot.lower, robot.upper, robot.velocity_limit, support).to(device)


def gate_parameters(G: Generator) -> list[torch.nn.Parameter]:
    """The amplitude gate's weight and bias (empty without a gate)."""
    return [] if G.gate_head is None else [G.gate_head.weight, G.gate_head.bias]


@dataclass(frozen=True)
class Optimizers:
    """The three Adam optimizers of a training (module docstring)."""

    pre: torch.optim.Adam
    g: torch.optim.Adam
    d: torch.optim.Adam
    g_rates: tuple[float, ...]  # g's configured rates, group by group: the pose, then the gate's weight and bias

    @classmethod
    def build(cls, G: Generator, D: Discriminator, config: TrainConfig) -> Optimizers:
        gate = gate_parameters(G)
        pose_params = [p for p in G.parameters() if all(p is not q for q in gate)]
        pre = torch.optim.Adam(pose_params, lr=config.pretrain_lr)
        rates = (config.g_lr, config.gate_weight_lr, config.gate_bias_lr)[:1 + len(gate)]
        groups = [{"params": pose_params, "lr": config.g_lr}]
        if gate:
            betas = (config.gate_momentum, 0.999)  # less momentum: the gate settles at the fall boundary
            groups += [{"params": [p], "lr": rate, "betas": betas} for p, rate in zip(gate, rates[1:])]
        return cls(pre, torch.optim.Adam(groups), torch.optim.Adam(D.parameters(), lr=config.d_lr), rates)

    def set_g_rates(self, gate_share: float, step_scale: float) -> None:
        """``g``'s rates: the configured ones, the gate's times ``gate_share``, all times ``step_scale``."""
        for k, (group, rate) in enumerate(zip(self.g.param_groups, self.g_rates)):
            group["lr"] = rate * (gate_share if k > 0 else 1.0) * step_scale
