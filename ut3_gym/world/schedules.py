"""Intensity schedules s(t) ∈ [0, 1]: how strongly a stream is shifted at each frame.

Every curve is drawn from a generator, so it is a pure function of the stream's seed. Families:

- ``ramp``: clear, then a smooth ramp-in to a peak level that holds to the end.
- ``plateau``: ramp in, hold, ramp out again (the shift passes).
- ``fluctuate``: a smooth random curve around a mid level (patchy fog, flickering lights).
- ``onset``: clear, then a sudden jump to the peak level (entering a tunnel, a fog bank).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ut3_gym._internal.schema import BOUNDS, whole


def _check_schedule(length: Any, level: Any, name: str) -> None:
    """Raise ``ValueError`` unless ``length`` is a whole number of frames in 1 …
    ``BOUNDS["length"]`` and ``level`` two finite numbers 0 ≤ lo ≤ hi ≤ 1 (by hand, cheaply: a
    length of −1 or 2.5 had drawn a curve of 0 or 3 frames, a NaN level been numpy's raw
    OverflowError)."""
    hi = int(BOUNDS["length"].hi)
    if not whole(length) or not 1 <= length <= hi:
        raise ValueError(f"{name}: length = {length!r}; valid: an integer in 1 … {hi} frames")
    numbers = (
        isinstance(level, tuple | list)
        and len(level) == 2
        and all(
            isinstance(v, int | float | np.integer | np.floating)
            and not isinstance(v, bool)
            and math.isfinite(v)
            for v in level
        )
    )
    if not (numbers and 0 <= level[0] <= level[1] <= 1):
        raise ValueError(
            f"{name}: level = {level!r:.60}; valid: (lo, hi), two numbers with 0 ≤ lo ≤ hi ≤ 1"
        )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def draw_intensity(
    rng: np.random.Generator, family: str, length: int, level: tuple[float, float]
) -> np.ndarray:
    """One intensity curve [length] float32 in [0, 1].

    Args:
        rng: source of randomness.
        family: one of ``ramp``, ``plateau``, ``fluctuate``, ``onset``.
        length: [frames] number of frames.
        level: range (lo, hi) of the peak intensity, 0 ≤ lo ≤ hi ≤ 1.

    A ``length`` that is no whole number of frames in 1 … ``BOUNDS["length"]`` or another
    ``level`` is a ``ValueError``.
    """
    _check_schedule(length, level, "draw_intensity")
    t = np.arange(length, dtype=np.float64) / max(length - 1, 1)  # [T] in [0, 1]
    peak = rng.uniform(*level)
    if family == "ramp":
        start = rng.uniform(0.0, 0.35)
        dur = rng.uniform(0.1, 0.4)
        s = peak * _smoothstep((t - start) / dur)
    elif family == "plateau":
        start = rng.uniform(0.0, 0.2)
        up = rng.uniform(0.05, 0.25)
        hold = rng.uniform(0.3, 0.5)
        down = rng.uniform(0.05, 0.2)
        s = (
            peak
            * _smoothstep((t - start) / up)
            * (1.0 - _smoothstep((t - start - up - hold) / down))
        )
    elif family == "fluctuate":
        s = np.full_like(t, 0.55 * peak)
        for _ in range(3):
            freq = rng.uniform(0.6, 3.0)
            s += 0.25 * peak * np.sin(2 * np.pi * (freq * t + rng.uniform()))
        s *= _smoothstep(t / rng.uniform(0.05, 0.2))
    elif family == "onset":
        start = rng.uniform(0.15, 0.5)
        s = np.where(t >= start, peak, 0.0)
    else:
        raise ValueError(f"unknown schedule family {family!r}")
    return np.clip(s, 0.0, 1.0).astype(np.float32)


def draw_mixed(
    rng: np.random.Generator, kinds: tuple[str, ...], length: int, level: tuple[float, float]
) -> tuple[np.ndarray, list[str]]:
    """A ``Mixed`` schedule: each kind in a drawn order as a bump that starts and ends clear.

    Kinds change only where s(t) = 0, so transitions are smooth. Returns the intensity
    [length] float32 and the kind of each frame (``clear`` where s = 0); ``length`` and
    ``level`` as for :func:`draw_intensity`.
    """
    _check_schedule(length, level, "draw_mixed")
    order = [kinds[i] for i in rng.permutation(len(kinds))]
    edges = np.linspace(0, length, len(order) + 1).round().astype(int)
    s = np.zeros(length, dtype=np.float32)
    kind = ["clear"] * length
    for name, a, b in zip(order, edges[:-1], edges[1:], strict=True):
        n = b - a
        if n <= 0:
            continue
        u = np.arange(n) / max(n - 1, 1)  # the bump starts and ends at exactly 0
        rise = rng.uniform(0.15, 0.35)
        bump = _smoothstep(u / rise) * (1.0 - _smoothstep((u - 1.0 + rise) / rise))
        s[a:b] = (rng.uniform(*level) * bump).astype(np.float32)
        for i in range(a, b):
            kind[i] = name if s[i] > 0 else "clear"
    return s, kind
