"""Benchmarks that print a figure with its ratio to a reference workload timed in the same run.

A ratio to a fixed reference makes figures comparable across machines and across runs on a busy
machine; absolute milliseconds are printed too. Timings are never asserted in unit tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Timing:
    """A timed figure and its reference."""

    name: str
    ms: float
    """[ms] per unit of work (median over repeats)."""
    reference_ms: float
    """[ms] the reference workload, timed in the same run."""

    @property
    def ratio(self) -> float:
        return self.ms / self.reference_ms

    def line(self, unit: str) -> str:
        return (
            f"{self.name}: {self.ms:.2f} ms/{unit}  (reference {self.reference_ms:.2f} ms, "
            f"ratio {self.ratio:.2f})"
        )


def time_ms(fn: Callable[[], object], repeats: int = 5, number: int = 1) -> float:
    """Median wall-clock [ms] of ``number`` calls of ``fn``, per call, over ``repeats`` runs."""
    fn()  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) * 1000.0 / number)
    return float(np.median(runs))


def reference_numpy_ms(repeats: int = 5) -> float:
    """[ms] A fixed numpy workload: a 256×256 float32 matmul chain plus elementwise math."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((256, 256), dtype=np.float32)
    x = rng.standard_normal((64, 224, 8), dtype=np.float32)

    def work() -> None:
        b = a
        for _ in range(4):
            b = np.tanh(b @ a * 0.01)
        np.exp(-np.abs(x)).sum()
        np.argmin(x, axis=2)

    return time_ms(work, repeats=repeats, number=5)


def bench_world(task: str = "Night", frames: int = 40, seed: int = 0) -> Timing:
    """[ms] per generated frame at the task's resolution, cache off (render + shift + encode)."""
    from ut3_gym.world.stream import make_stream

    ref = reference_numpy_ms()
    make_stream(task, seed, length=4, use_cache=False)  # warm-up (renderer constants)
    t0 = time.perf_counter()
    make_stream(task, seed, length=frames, use_cache=False)
    ms = (time.perf_counter() - t0) * 1000.0 / frames
    return Timing(name=f"world ({task}, {frames} frames)", ms=ms, reference_ms=ref)
