"""The dance generator G of DanceHAT: music features -> robot joint angles.

G is fully convolutional (paper Sec. III-C-1): a *music encoder* (a strided "patchify"
convolution to 25 frames/s followed by dilated residual convolutions) and a *pose decoder*
(more dilated residual convolutions, a 1x1 head, linear upsampling back to 100 frames/s and a
``tanh`` scaled to each joint's ``[lower, upper]``). Every output frame therefore depends on a
bounded window of music (:attr:`Generator.context_frames` on each side), so a song of any length
can be generated in chunks with overlap and give exactly the same angles as one pass.

The network stores the feature normalisation (mean/std of the training features) and the joint
limits as buffers, so a saved state is self-contained.

This module is the network only (torch and numpy): the model-based stages a dance passes after G
are :mod:`choreo.body.stages`; running G and them for a robot, from a checkpoint, is :mod:`choreo.model.generate`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from choreo.errors import ChoreoError
from choreo.runtime import torch_threads
from choreo.signal import gaussian_kernel

FEATURE_DIM = 18
GATE_INIT = 3.0  # sigmoid(3) = 0.95: the gate starts nearly open


@dataclass(frozen=True)
class GeneratorConfig:
    """Shape of G. ``stride`` input frames make one internal frame (100 fps / 4 = 25 fps)."""

    joints: int
    feature_dim: int = FEATURE_DIM
    channels: int = 64
    stride: int = 4
    encoder_dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32)
    decoder_dilations: tuple[int, ...] = (1, 2, 4, 8, 16)
    kernel: int = 3
    amplitude_gate: bool = True
    leg_smoothing: float = 0.0  # Gaussian sigma (frames at 100 fps) on the legs' deviation; 0: none
    fade_in: float = 0.0  # frames (100 fps) over which the legs' deviation rises from 0 at the song's start; 0: none
    fade_body: bool = False  # the fade-in on every joint, not the legs only: the dance starts at the base pose
    filter_after_clip: bool = False  # low-pass the legs after the clip (True since 2026-12-13), else before S
    gate_kernel: int = 0  # 0: the gate reads the decoder (music); k > 0: a k-tap conv over G's own motion
    leg_limit_fit: bool = False  # scale each frame's leg deviation into the limits instead of clipping each joint
    leg_limit_margin: float = 0.0  # rad the fit keeps from each leg limit (a straight knee is a singularity)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["encoder_dilations"] = list(self.encoder_dilations)
        d["decoder_dilations"] = list(self.decoder_dilations)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GeneratorConfig:
        d = dict(d)
        d["encoder_dilations"] = tuple(int(x) for x in d.get("encoder_dilations", cls.encoder_dilations))
        d["decoder_dilations"] = tuple(int(x) for x in d.get("decoder_dilations", cls.decoder_dilations))
        return cls(**d)


class _ResidualBlock(nn.Module):
    """``x + W2 act(W1_dilated act(x))`` on (B, C, T); keeps the length."""

    def __init__(self, channels: int, kernel: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, kernel, dilation=dilation, padding=dilation * (kernel - 1) // 2)
        self.mix = nn.Conv1d(channels, channels, 1)
        nn.init.zeros_(self.mix.bias)
        with torch.no_grad():
            self.mix.weight.mul_(0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.mix(F.silu(self.conv(F.silu(x))))


class Generator(nn.Module):
    """G: ``forward(features (B, T, 18)) -> angles (B, T, J)`` in rad, inside the joint limits."""

    def __init__(self, config: GeneratorConfig, lower: np.ndarray, upper: np.ndarray,
                 feature_mean: np.ndarray | None = None, feature_std: np.ndarray | None = None,
                 init_pose: np.ndarray | None = None, base_pose: np.ndarray | None = None) -> None:
        super().__init__()
        if config.kernel % 2 != 1:
            raise ValueError("kernel must be odd")
        self.config = config
        J, C = config.joints, config.channels
        lower = np.asarray(lower, dtype=np.float32)
        upper = np.asarray(upper, dtype=np.float32)
        if lower.shape != (J,) or upper.shape != (J,):
            raise ValueError(f"joint limits must have shape ({J},)")
        F_ = config.feature_dim
        mean = np.zeros(F_, np.float32) if feature_mean is None else np.asarray(feature_mean, np.float32)
        std = np.ones(F_, np.float32) if feature_std is None else np.asarray(feature_std, np.float32)
        self.register_buffer("lower", torch.from_numpy(lower.copy()))
        self.register_buffer("upper", torch.from_numpy(upper.copy()))
        self.register_buffer("feature_mean", torch.from_numpy(mean.copy()))
        self.register_buffer("feature_std", torch.from_numpy(np.maximum(std, 1e-6).copy()))
        base = (lower + upper) / 2 if base_pose is None else np.clip(np.asarray(base_pose, np.float32), lower, upper)
        self.register_buffer("base_pose", torch.from_numpy(base.astype(np.float32).copy()))
        self.register_buffer("support", torch.eye(J))  # (J, J) map of deviations from the base pose
        self.register_buffer("smoothed", torch.zeros(J))  # (J,) 1 on the legs: low-passed and faded in
        kernel = gaussian_kernel(config.leg_smoothing)
        self.register_buffer("smoothing_kernel", torch.from_numpy(kernel.astype(np.float32)), persistent=False)
        self.patchify = nn.Conv1d(config.feature_dim, C, config.stride, stride=config.stride)
        self.encoder = nn.Sequential(*[_ResidualBlock(C, config.kernel, d) for d in config.encoder_dilations])
        self.decoder = nn.Sequential(*[_ResidualBlock(C, config.kernel, d) for d in config.decoder_dilations])
        self.head = nn.Conv1d(C, J, 1)
        if not config.amplitude_gate:
            self.gate_head = None
        elif config.gate_kernel > 0:  # the gate sees the pose's deviation and speed, not the music
            if config.gate_kernel % 2 != 1:
                raise ValueError("gate_kernel must be odd")
            self.gate_head = nn.Conv1d(2 * J, J, config.gate_kernel, padding=config.gate_kernel // 2)
        else:
            self.gate_head = nn.Conv1d(C, J, 1)
        with torch.no_grad():
            self.head.weight.mul_(0.1)
            pose = base if init_pose is None else np.asarray(init_pose, np.float32)
            self.head.bias.copy_(torch.from_numpy(self._pre_tanh(pose, lower, upper)))
            if self.gate_head is not None:
                self.gate_head.weight.mul_(0.1)
                self.gate_head.bias.fill_(GATE_INIT)

    @staticmethod
    def _pre_tanh(pose: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        unit = np.clip(2 * (pose - lower) / (upper - lower) - 1, -0.95, 0.95)
        return np.arctanh(unit).astype(np.float32)

    @property
    def joints(self) -> int:
        return self.config.joints

    @property
    def context_frames(self) -> int:
        """Input frames (100 fps) on each side that can influence an output frame (a multiple of ``stride``)."""
        c = self.config
        halo = (c.kernel - 1) // 2
        internal = halo * (sum(c.encoder_dilations) + sum(c.decoder_dilations)) + 2  # +2: patch and interpolation
        smoothing = -(-(self.smoothing_kernel.numel() // 2) // c.stride)  # the leg filter's half-width, in strides
        motion_gate = c.gate_kernel // 2 + 1 if c.gate_kernel > 0 else 0  # its taps and the speed's difference
        return (internal + smoothing + motion_gate) * c.stride

    def forward(self, features: torch.Tensor, start_frame: int = 0) -> torch.Tensor:
        """Angles (B, T, J) rad for raw features (B, T, F) at 100 fps.

        Frame ``t`` is computed from patches aligned to multiples of ``stride`` from the start of
        ``features``; crop inputs at such multiples to reproduce a longer pass exactly, passing the
        crop's first frame in the song as ``start_frame`` (the leg fade-in counts from the song's start).
        """
        pose, gate = self.parts(features)
        return self.compose(pose, gate, start_frame)

    def parts(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The decoder's pose (B, T, J) in the joint limits and amplitude gate (B, T, J) in (0, 1) (or None)."""
        if features.ndim != 3 or features.shape[-1] != self.config.feature_dim:
            raise ValueError(f"features must have shape (B, T, {self.config.feature_dim}), got {tuple(features.shape)}")
        B, T, _ = features.shape
        s = self.config.stride
        x = ((features - self.feature_mean) / self.feature_std).transpose(1, 2)
        pad = (-T) % s
        if pad:
            x = F.pad(x, (0, pad))
        h = self.decoder(self.encoder(self.patchify(x)))

        def up(y: torch.Tensor) -> torch.Tensor:  # 25 -> 100 frames/s, linear
            return F.interpolate(y, scale_factor=s, mode="linear", align_corners=False)[:, :, :T].transpose(1, 2)

        unit = torch.tanh(self.head(h))  # (B, J, T / stride) in [-1, 1] across each joint's range
        pose = self.lower + (self.upper - self.lower) * (up(unit) + 1) * 0.5
        if self.gate_head is None:
            return pose, None
        return pose, torch.sigmoid(up(self.gate_head(self._motion(unit) if self.config.gate_kernel > 0 else h)))

    def _motion(self, unit: torch.Tensor) -> torch.Tensor:
        """(B, 2J, T') the motion gate's input: the pose's deviation from the base and its change per
        internal frame, both in units of the joint ranges, detached (the gate reads the motion; it
        does not shape it)."""
        base = (2 * (self.base_pose - self.lower) / (self.upper - self.lower) - 1)[None, :, None]
        deviation = unit.detach() - base
        speed = torch.diff(deviation, dim=2, prepend=deviation[:, :, :1])
        return torch.cat([deviation, speed], dim=1)

    def compose(self, pose: torch.Tensor, gate: torch.Tensor | None, start_frame: int = 0) -> torch.Tensor:
        """``clip(base + S smooth(fade * gate * (pose - base)))``: the gate scales the pose's
        deviation from the base pose; on the legs (the joints of :meth:`set_smoothed_joints`) the
        fade rises on a smooth step from 0 at the song's first frame to 1 after ``config.fade_in``
        frames (frame ``t`` of ``pose`` is frame ``start_frame + t`` of the song; none by default)
        and ``smooth`` low-passes the deviation (a Gaussian of ``config.leg_smoothing`` frames;
        none by default); the support map ``S`` (:meth:`set_support`; identity by default) keeps
        the part the robot can do on two planted feet; with ``config.leg_limit_fit`` each frame's leg
        deviation is then scaled into the limits whole (:meth:`_leg_fit`); the result is clipped to
        the joint limits. The model-based stages (planted feet, the balance filter, steps) act
        outside G, on the whole dance (:mod:`choreo.body.stages`, :func:`choreo.model.generate.dance_angles`).

        With ``config.filter_after_clip`` the low-pass comes last,
        ``smooth(clip(base + S (fade * gate * (pose - base))))``, which keeps the legs inside the
        limits and removes the kinks a clip makes."""
        deviation = pose - self.base_pose if gate is None else gate * (pose - self.base_pose)
        return self.place(deviation, start_frame)

    def place(self, deviation: torch.Tensor, start_frame: int = 0, base: torch.Tensor | None = None,
              support: torch.Tensor | None = None, fade: bool = True) -> torch.Tensor:
        """Angles (B, T, J) in ``deviation``'s dtype for a deviation (B, T, J) rad from ``base`` (J,),
        faded in, low-passed, mapped by ``support`` (J, J) and clipped in :meth:`compose`'s order;
        ``base`` and ``support`` default to G's own (another pair serves checks made outside G);
        ``fade=False`` leaves out the legs' fade-in."""
        dtype = deviation.dtype
        base = (self.base_pose if base is None else base).to(dtype)
        support = (self.support if support is None else support).to(dtype)
        if fade and self.config.fade_in > 0:
            deviation = deviation * self.fade_factors(start_frame, deviation.shape[1], dtype)
        if not self.config.filter_after_clip:
            deviation = self.smooth(deviation)
        deviation = deviation @ support.T
        if self.config.leg_limit_fit:
            deviation = deviation * self._leg_fit(base, deviation)
        out = torch.minimum(torch.maximum(base + deviation, self.lower.to(dtype)), self.upper.to(dtype))
        return self.smooth(out) if self.config.filter_after_clip else out

    def _leg_fit(self, base: torch.Tensor, deviation: torch.Tensor) -> torch.Tensor:
        """(B, T, J) factors: on the legs, the largest ``s`` in (0, 1] per frame with ``base + s d``
        inside every leg joint's limits; 1 elsewhere. Scaling the frame's whole leg deviation keeps
        it in the support map's null space, where a joint-by-joint clip tilts a planted foot."""
        dtype = deviation.dtype
        margin = self.config.leg_limit_margin
        room = torch.where(deviation > 0, self.upper.to(dtype) - margin - base, base - self.lower.to(dtype) - margin)
        legs = self.smoothed.to(dtype) > 0.5
        ratio = torch.where(legs & (deviation.abs() > 1e-9), room.clamp(min=0.0) / deviation.abs().clamp(min=1e-9),
                            torch.full_like(deviation, math.inf))
        share = ratio.amin(dim=-1, keepdim=True).clamp(max=1.0)
        return torch.where(legs, share, torch.ones_like(share))

    def fade_factors(self, start_frame: int, frames: int, dtype: torch.dtype) -> torch.Tensor:
        """(1, T, J) factors on the deviation of song frames ``start_frame`` on: the smooth-step
        fade-in over ``config.fade_in`` frames on the legs (every joint with ``config.fade_body``),
        1 elsewhere and after it."""
        t = torch.arange(start_frame, start_frame + frames, device=self.base_pose.device, dtype=dtype)
        x = torch.clamp(t / max(self.config.fade_in, 1e-9), 0.0, 1.0)[:, None]
        faded = torch.ones_like(self.smoothed, dtype=dtype) if self.config.fade_body else self.smoothed.to(dtype)
        return (1.0 + faded * (x * x * (3.0 - 2.0 * x) - 1.0))[None]

    def smooth(self, deviation: torch.Tensor) -> torch.Tensor:
        """(B, T, J) -> (B, T, J), in ``deviation``'s dtype: the Gaussian low-pass on the smoothed
        joints (:meth:`set_smoothed_joints`), the ends held; the other joints unchanged. Linear and
        shift-invariant, so it gives the same on angles as on their deviation from a fixed pose."""
        half = self.smoothing_kernel.numel() // 2
        if half == 0 or not bool(self.smoothed.any()):
            return deviation
        B, T, J = deviation.shape
        kernel = self.smoothing_kernel.to(deviation.dtype).view(1, 1, -1)
        x = F.pad(deviation.transpose(1, 2).reshape(B * J, 1, T), (half, half), mode="replicate")
        low = F.conv1d(x, kernel).view(B, J, T).transpose(1, 2)
        return deviation + self.smoothed.to(deviation.dtype) * (low - deviation)

    def set_smoothed_joints(self, mask: np.ndarray) -> None:
        """Low-pass (and fade in) the joints where ``mask`` (J,) is True (the legs)."""
        m = np.asarray(mask, dtype=np.float32)
        if m.shape != tuple(self.smoothed.shape):
            raise ValueError(f"smoothing mask must have shape {tuple(self.smoothed.shape)}, got {m.shape}")
        with torch.no_grad():
            self.smoothed.copy_(torch.from_numpy(m.copy()))

    def set_base_pose(self, base: np.ndarray) -> None:
        """Set the pose (J,) the gate closes onto (clipped to the limits)."""
        with torch.no_grad():
            b = torch.as_tensor(np.asarray(base, np.float32), device=self.base_pose.device)
            self.base_pose.copy_(torch.minimum(torch.maximum(b, self.lower), self.upper))

    def set_support(self, matrix: np.ndarray) -> None:
        """Set the (J, J) support map (:func:`choreo.body.support.support_projector` at the base pose)."""
        m = np.asarray(matrix, np.float32)
        if m.shape != tuple(self.support.shape):
            raise ValueError(f"support map must have shape {tuple(self.support.shape)}, got {m.shape}")
        with torch.no_grad():
            self.support.copy_(torch.from_numpy(m.copy()))

    # --- saving -------------------------------------------------------------------------------
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        if prefix + "support" not in state_dict:  # saved before the support map existed: the identity
            state_dict[prefix + "support"] = torch.eye(self.joints, dtype=self.support.dtype, device=self.support.device)
        if prefix + "smoothed" not in state_dict:  # saved before the leg filter existed: nothing smoothed
            state_dict[prefix + "smoothed"] = torch.zeros_like(self.smoothed)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def spec(self) -> dict[str, Any]:
        """What is needed to rebuild this network (with :meth:`state_dict`)."""
        return {"config": self.config.to_dict()}

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> Generator:
        cfg = GeneratorConfig.from_dict(config)
        g = cls(cfg, state["lower"].numpy(), state["upper"].numpy(),
                base_pose=state["base_pose"].numpy() if "base_pose" in state else None)
        g.load_state_dict(state)
        g.eval()
        return g


GENERATION_THREADS = 1
"""torch threads of :func:`generate_angles`: as many as a training on a machine of up to 4 cores uses
(:meth:`choreo.training.config.TrainConfig.resolved_torch_threads`), so its dances are the ones it judged."""


def generate_angles(model: Generator, features: np.ndarray, chunk_frames: int = 3000) -> np.ndarray:
    """Angles (T, J) float64 rad for features (T, F) of a whole song, in bounded memory.

    The song is cut into chunks of ``chunk_frames`` frames (rounded to the stride), each computed
    with :attr:`Generator.context_frames` of music on both sides, so the result equals one pass.
    These are G's own angles; :func:`choreo.model.generate.dance_angles` adds the model-based stages.
    G runs on :data:`GENERATION_THREADS` torch thread(s) whatever the caller's setting, so a
    checkpoint makes the same dance, bit for bit, on every CPU (its float32 rounding changes with
    the thread count, and so can whether a dance near the edge stands).
    """
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[1] != model.config.feature_dim:
        raise ChoreoError(
            f"music features must have shape (frames, {model.config.feature_dim}), got {features.shape}; "
            "compute them with choreo.music.features"
        )
    if features.shape[0] < 1:
        raise ChoreoError("the song has no feature frames; give a longer audio file")
    if not np.all(np.isfinite(features)):
        raise ChoreoError("the music features contain NaN or infinite values; recompute them")
    s = model.config.stride
    T = features.shape[0]
    chunk = max(s, (int(chunk_frames) // s) * s)
    ctx = model.context_frames
    device = next(model.parameters()).device
    out = np.empty((T, model.joints), dtype=np.float64)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), torch_threads(GENERATION_THREADS):
            for start in range(0, T, chunk):
                stop = min(T, start + chunk)
                lo = max(0, start - ctx)  # a multiple of s, since start and ctx are
                hi = min(T, stop + ctx)
                x = torch.from_numpy(features[lo:hi]).to(device)[None]
                y = model(x, start_frame=lo)[0, start - lo:stop - lo]
                out[start:stop] = y.double().cpu().numpy()
    finally:
        model.train(was_training)
    return out
