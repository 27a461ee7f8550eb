"""Snapshots of a rollout: its physics states at the start of each chunk, to resume a similar dance.

:class:`~choreo.motion.simulation.Simulator` plays a dance in chunks of ``chunk_ticks`` control
periods, each from the full physics state the last one ended in. A :class:`Snapshots` keeps that state
at the start of every chunk the rollout played before any fall, with a digest of each chunk's
controls. A later dance on the same scene whose controls are the same, bit for bit, for its first
``k`` chunks (a repair's candidate that changes a dance from some time on) starts from the state at
chunk ``k`` instead of from the floor: the rest plays exactly as a fresh play would, because a fresh
play restarts every chunk from that same state too.

States are (nstate,) float64 in MuJoCo's ``mjSTATE_FULLPHYSICS`` layout; controls (ticks, nu).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np


def chunk_digest(controls: np.ndarray) -> bytes:
    """A digest of one chunk's controls (ticks, nu) float64: equal only for the same bits."""
    return hashlib.blake2b(np.ascontiguousarray(controls, dtype=np.float64).tobytes(), digest_size=16).digest()


@dataclass
class Snapshots:
    """One rollout's states at its chunk starts (``states[k]``: before control tick ``k * chunk_ticks``;
    ``states[0]`` is the start on the floor) and the digests of the chunks played from them
    (``digests[k]`` of chunk ``k``), on ``scene``. ``states`` holds one more entry than the chunks
    that stood: a chunk in which the robot fell, or one cut short, gives no state after it."""

    scene: mujoco.MjModel
    chunk_ticks: int
    states: list[np.ndarray] = field(default_factory=list)
    digests: list[bytes] = field(default_factory=list)

    def matching_chunks(self, scene: mujoco.MjModel, chunk_ticks: int, initial: np.ndarray,
                        digest_of: Callable[[int], bytes | None]) -> int:
        """How many chunks a dance starting in ``initial`` (nstate,) on ``scene`` shares with this
        rollout, as far as a state to resume from exists: ``digest_of(k)`` gives the dance's digest of
        chunk ``k`` (None where it has no full chunk ``k``). 0: start from the floor."""
        if scene is not self.scene or chunk_ticks != self.chunk_ticks or not self.states \
                or not np.array_equal(initial, self.states[0]):
            return 0
        k = 0
        while k < len(self.digests) and k + 1 < len(self.states) and digest_of(k) == self.digests[k]:
            k += 1
        return k

    def prefix(self, chunks: int) -> Snapshots:
        """The snapshots of the first ``chunks`` chunks (and the state after them)."""
        return Snapshots(self.scene, self.chunk_ticks, self.states[:chunks + 1], self.digests[:chunks])

    def record(self, digest: bytes, state_after: np.ndarray | None) -> None:
        """Add a chunk played from the last state: its ``digest`` and, if it stood and was played in full,
        the state it ended in (a chunk cut short ends elsewhere than at the next chunk's start)."""
        self.digests.append(digest)
        if state_after is not None:
            self.states.append(np.array(state_after, dtype=np.float64))


def best_resume(candidates: Sequence[Snapshots], scene: mujoco.MjModel, chunk_ticks: int,
                initial: np.ndarray, digest_of: Callable[[int], bytes | None]) -> tuple[Snapshots | None, int]:
    """The snapshots among ``candidates`` that share the most chunks with a dance (as
    :meth:`Snapshots.matching_chunks`), and how many (0 and None: none)."""
    best, chunks = None, 0
    for snaps in candidates:
        k = snaps.matching_chunks(scene, chunk_ticks, initial, digest_of)
        if k > chunks:
            best, chunks = snaps, k
    return best, chunks
