"""A replay buffer of simulated dance windows and their fall labels, for training D.

Each item is a window of joint angles (W, J) (float32, rad), the number of valid frames (the
rest is padding) and the first fallen frame (``W`` or more: it never fell), so F_t = 1(t >= fall)
(:func:`choreo.training.losses.fall_labels`); optionally per-frame features (W, K) computed once from
the angles when the window is stored (D's support features: its kinematics once per window, not
once per fitting step).
The buffer is a ring: the oldest items are replaced first. Its arrays go into the training state
so a resumed training sees exactly the same labelled dances.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from choreo.training.losses import fall_labels


class ReplayBuffer:
    """Ring buffer of ``capacity`` windows of ``frames`` x ``joints`` angles with fall labels and
    ``features`` per-frame features (0: none)."""

    def __init__(self, capacity: int, frames: int, joints: int, features: int = 0) -> None:
        self.capacity = int(capacity)
        self.frames = int(frames)
        self.joints = int(joints)
        self.angles = np.zeros((self.capacity, self.frames, self.joints), dtype=np.float32)
        self.features = np.zeros((self.capacity, self.frames, int(features)), dtype=np.float32)
        self.valid = np.zeros(self.capacity, dtype=np.int64)
        self.fall = np.zeros(self.capacity, dtype=np.int64)
        self.size = 0
        self.cursor = 0

    def __len__(self) -> int:
        return self.size

    def add(self, angles: np.ndarray, valid: np.ndarray, fall: np.ndarray,
            features: np.ndarray | None = None) -> np.ndarray:
        """Store windows (N, W, J) (and their features (N, W, K) if the buffer keeps K > 0); returns
        their slot indices (N,)."""
        n = angles.shape[0]
        slots = (self.cursor + np.arange(n)) % self.capacity
        if self.features.shape[-1]:
            if features is None or features.shape != (n, self.frames, self.features.shape[-1]):
                raise ValueError(f"this buffer keeps {self.features.shape[-1]} features per frame of each window")
            self.features[slots] = features
        self.angles[slots] = angles
        self.valid[slots] = valid
        self.fall[slots] = fall
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = int(min(self.capacity, self.size + n))
        return slots

    def batch(self, slots: np.ndarray,
              device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(angles (B, W, J), labels F_t (B, W), mask (B, W)) as float32 tensors."""
        t = np.arange(self.frames)[None, :]
        labels = fall_labels(torch.from_numpy(self.fall[slots]), self.frames)
        mask = (t < self.valid[slots][:, None]).astype(np.float32)
        return (torch.from_numpy(self.angles[slots]).to(device), labels.to(device),
                torch.from_numpy(mask).to(device))

    def features_of(self, slots: np.ndarray, device: torch.device | str = "cpu") -> torch.Tensor | None:
        """The stored features (B, W, K) of ``slots`` as a float32 tensor; None if the buffer keeps none."""
        return torch.from_numpy(self.features[slots]).to(device) if self.features.shape[-1] else None

    def sample(self, rng: np.random.Generator, count: int, recent: np.ndarray | None = None) -> np.ndarray:
        """``count`` slots: half from ``recent`` (this epoch's windows) if given, the rest uniform over the buffer."""
        if self.size == 0:
            return np.zeros(0, dtype=np.int64)
        parts = []
        if recent is not None and len(recent):
            k = min(len(recent), count // 2)
            parts.append(rng.choice(recent, size=k, replace=False))
        rest = count - sum(len(p) for p in parts)
        parts.append(rng.integers(0, self.size, size=rest))
        return np.concatenate(parts).astype(np.int64)

    # --- state ---------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        n = self.size
        return {
            "capacity": self.capacity, "frames": self.frames, "joints": self.joints,
            "size": n, "cursor": self.cursor,
            "angles": torch.from_numpy(self.angles[:n].copy()),
            "valid": torch.from_numpy(self.valid[:n].copy()),
            "fall": torch.from_numpy(self.fall[:n].copy()),
            "features": torch.from_numpy(self.features[:n].copy()),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> ReplayBuffer:
        features = state.get("features")  # saved before features existed: none
        buf = cls(state["capacity"], state["frames"], state["joints"], 0 if features is None else features.shape[-1])
        n = int(state["size"])
        if features is not None:
            buf.features[:n] = features.numpy()
        buf.angles[:n] = state["angles"].numpy()
        buf.valid[:n] = state["valid"].numpy()
        buf.fall[:n] = state["fall"].numpy()
        buf.size = n
        buf.cursor = int(state["cursor"])
        return buf
