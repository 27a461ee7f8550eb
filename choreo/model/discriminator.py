"""The stability discriminator D of DanceHAT: robot joint angles -> per-frame fall probability.

D (paper Sec. III-C-2) is a GRU that reads the dance frame by frame and a per-frame stability
predictor on its hidden state: ``D(p)_t`` in [0, 1] is the predicted probability that the robot
has fallen by frame ``t`` (the paper's F_t, Eq. 1-2). The GRU is one-directional, so like a real
fall the prediction at ``t`` depends only on the dance up to ``t``.

Inputs per frame: the angles scaled by the joint limits to [-1, 1] and the joint speeds (frame
differences times the frame rate) divided by each joint's velocity limit (2J); with
``DiscriminatorConfig.accel`` the accelerations (second differences) divided by
:data:`ACCEL_RATE` times the velocity limit (J more); with ``DiscriminatorConfig.support`` the feet's
and the centre of mass's places from the robot's kinematics
(:class:`choreo.model.support_features.SupportFeatures`, 9 more). The GRU takes one step per
``stride`` frames (their mean input); its prediction holds for those frames.

With ``DiscriminatorConfig.hazard`` the predictor gives a fall rate ``h >= 0`` per GRU step and
``D_t = 1 - exp(-sum_{s <= t} h_s)``: the probability of having fallen can only grow, as F_t does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from choreo.model.support_features import SupportFeatures
from choreo.motion.trajectory import FPS

ACCEL_RATE = 20.0
"""1/s: an acceleration input is the joint's acceleration over this rate times its velocity limit."""


@dataclass(frozen=True)
class DiscriminatorConfig:
    """Shape of D."""

    joints: int
    hidden: int = 96
    layers: int = 1
    embed: int = 64
    fps: float = FPS
    stride: int = 2  # frames per GRU step: 2 -> 50 steps/s (NAO's 20 ms command cycle)
    accel: bool = False  # joint accelerations as inputs too
    support: bool = False  # the feet's and the CoM's places (SupportFeatures) as inputs too
    hazard: bool = False  # D_t = 1 - exp(-cumulative fall rate): monotone in t

    @property
    def inputs(self) -> int:
        """Inputs per frame."""
        return (3 if self.accel else 2) * self.joints + (SupportFeatures.size if self.support else 0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DiscriminatorConfig:
        # saved before these existed: angles and speeds only, a free logit per frame
        d = {"accel": False, "support": False, "hazard": False, **d}
        return cls(**d)


class Discriminator(nn.Module):
    """D: ``forward(angles (B, T, J)) -> fall probability (B, T)``; :meth:`logits` gives the pre-sigmoid values."""

    def __init__(self, config: DiscriminatorConfig, lower: np.ndarray, upper: np.ndarray,
                 velocity_limit: np.ndarray, support: SupportFeatures | None = None) -> None:
        """``support``: the robot's :class:`SupportFeatures`, needed with ``config.support``."""
        super().__init__()
        self.config = config
        J = config.joints
        for name, arr in (("lower", lower), ("upper", upper), ("velocity_limit", velocity_limit)):
            arr = np.asarray(arr, dtype=np.float32)
            if arr.shape != (J,):
                raise ValueError(f"{name} must have shape ({J},)")
            self.register_buffer(name, torch.from_numpy(arr.copy()))
        if config.support and support is None:
            raise ValueError("a D with support inputs needs the robot's SupportFeatures")
        self.support = support if config.support else None
        self.embed = nn.Sequential(nn.Linear(config.inputs, config.embed), nn.SiLU())
        self.gru = nn.GRU(config.embed, config.hidden, num_layers=config.layers, batch_first=True)
        self.predictor = nn.Sequential(nn.Linear(config.hidden, config.hidden // 2), nn.SiLU(),
                                       nn.Linear(config.hidden // 2, 1))

    def inputs(self, angles: torch.Tensor, support: torch.Tensor | None = None) -> torch.Tensor:
        """Per-frame inputs (B, T, ``config.inputs``): limit-normalised angles, velocity-limit-normalised
        speeds, and as configured accelerations and the support features (module docstring);
        ``support`` (B, T, 9): the support features computed before (:meth:`support_inputs`), for
        windows whose angles need no gradient."""
        unit = 2 * (angles - self.lower) / (self.upper - self.lower) - 1
        step = torch.diff(angles, dim=1, prepend=angles[:, :1])
        parts = [unit, step * self.config.fps / self.velocity_limit]
        if self.config.accel:
            change = torch.diff(step, dim=1, prepend=step[:, :1])
            parts.append(change * self.config.fps ** 2 / (ACCEL_RATE * self.velocity_limit))
        if self.support is not None:
            parts.append(self.support_inputs(angles) if support is None else support.to(angles.dtype))
        return torch.cat(parts, dim=-1)

    def support_inputs(self, angles: torch.Tensor) -> torch.Tensor:
        """The support features (B, T, 9) of each GRU step's mean pose, repeated over its frames (the
        kinematics once a step, not once a frame: on the held-out windows of
        ``bench/fit_discriminator.py`` the step's mean input moved by at most 0.005, the features'
        rms being about 1, and D's and G's steps spend half the time on them)."""
        return self.support(self._per_step(angles)).repeat_interleave(self._stride, dim=1)[:, :angles.shape[1]]

    @property
    def _stride(self) -> int:
        return max(1, self.config.stride)

    def _per_step(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, n) -> (B, ceil(T / stride), n): the mean of each GRU step's frames (the last frame
        repeated to fill the last step)."""
        B, T, n = x.shape
        k = self._stride
        pad = (-T) % k
        if pad:
            x = torch.cat([x, x[:, -1:].expand(B, pad, n)], dim=1)
        return x.reshape(B, -1, k, n).mean(dim=2)

    def logits(self, angles: torch.Tensor, hidden: torch.Tensor | None = None,
               return_hidden: bool = False,
               support: torch.Tensor | None = None) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Fall logits (B, T) for angles (B, T, J) rad; optionally continue from / return the GRU state;
        ``support``: the windows' :meth:`support_inputs`, if computed before."""
        return self.read(self.inputs(angles, support), hidden, return_hidden)

    def read(self, x: torch.Tensor, hidden: torch.Tensor | None = None,
             return_hidden: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """:meth:`logits` from the per-frame inputs (B, T, ``config.inputs``) of :meth:`inputs`."""
        T, k = x.shape[1], self._stride
        h, state = self.gru(self.embed(self._per_step(x)), hidden)  # one GRU step per k frames
        out = self.predictor(h)[..., 0]
        if self.config.hazard:  # cumulative rate H_t; logit(1 - exp(-H)) = H + log(1 - exp(-H))
            if hidden is not None:
                raise ValueError("a hazard D reads whole windows (no continued state)")
            cumulative = torch.cumsum(nn.functional.softplus(out), dim=1).clamp_min(1e-6)
            out = cumulative + torch.log(-torch.expm1(-cumulative))
        out = out.repeat_interleave(k, dim=1)[:, :T]
        return (out, state) if return_hidden else out

    def forward(self, angles: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(angles))

    def spec(self) -> dict[str, Any]:
        return {"config": self.config.to_dict()}

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> Discriminator:
        cfg = DiscriminatorConfig.from_dict(config)
        support = None
        if cfg.support:
            support = SupportFeatures(state["support.parent"].shape[0], state["support.joint_body"].shape[0], cfg.joints)
        d = cls(cfg, state["lower"].numpy(), state["upper"].numpy(), state["velocity_limit"].numpy(), support)
        d.load_state_dict(state)
        d.eval()
        return d
