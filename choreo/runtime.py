"""How a run is set up and timed: seeds and torch's threads, and a stopwatch of named stages.

Used by ``choreo train`` (:mod:`choreo.training.trainer`) and ``choreo dance``
(:mod:`choreo.dance.pipeline`). numpy only at import; torch is imported when seeding.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


def seed_everything(seed: int, threads: int | None = None) -> None:
    """Seed numpy's global RNG and torch's. With ``threads``, also fix torch's thread count and ask
    for deterministic kernels: the same seed then gives the same training."""
    import torch

    if threads is not None:
        torch.set_num_threads(max(1, threads))
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        # the flag torch.use_deterministic_algorithms sets; that function also imports torch._inductor
        # and with it triton's native library (seconds, and it crashed a loaded test run on import)
        torch._C._set_deterministic_algorithms(True, warn_only=True)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


@contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run a block on ``count`` torch threads, then restore the count. G's float32 results depend
    on the thread count in their last bits, and a dance near the edge of balance stands or falls
    on those bits (docs/training.md, *Determinism*)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(count)))
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Stopwatch:
    """Wall-clock seconds (``time.perf_counter``) per named stage, summed when a stage runs again.

    Two ways to time: :meth:`lap` charges the time since the last lap (or the start) to a stage;
    :meth:`measure` times a ``with`` block. ``digits``: round each stage's sum to this many decimals
    after every addition (None: keep it exact).
    """

    def __init__(self, digits: int | None = None) -> None:
        self.laps: dict[str, float] = {}
        self._digits = digits
        self._last = time.perf_counter()

    def _add(self, name: str, seconds: float) -> None:
        total = self.laps.get(name, 0.0) + seconds
        self.laps[name] = total if self._digits is None else round(total, self._digits)

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self._add(name, now - self._last)
        self._last = now

    @contextmanager
    def measure(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self._add(name, time.perf_counter() - start)
