"""What a learned scheduler observes: the env's observation as it is (``raw``) or normalized
per stream (``stream``), one record each in :data:`OBSERVATIONS`.

``stream`` replaces the entropy fields that carry a shift's absolute level — the three z-scores
and the Clear quantile (indices 0–3 of the λ env's observation) — by their difference from
their running mean over the episode so far: what changed in this stream rather than what this
stream looks like. A scheduler that memorized the level of "night" in entropy statistics
cannot; one built for shifts it never saw (the board's generalization section) is meant not to
need to. The transform keeps per-episode state: ``reset()`` at every episode's start.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ut3_gym._internal.arguments import checked

RELATIVE_FIELDS = slice(0, 4)
"""The observation fields ``stream`` makes relative: z of the entropy mean, std, p90 and the
Clear quantile of the mean."""


def _checked_obs(obs: Any, fields: int, name: str) -> np.ndarray:
    """``obs`` when it is a finite real 1-D array of ≥ ``fields`` values; a one-line
    ``ValueError`` if not (by hand: this runs every step). A NaN had made every later field-0
    value of the episode NaN silently, a short array been a broadcast error, a scalar an
    IndexError."""
    arr = np.asarray(obs)
    if not (
        arr.dtype.kind in "iuf"
        and arr.ndim == 1
        and arr.shape[0] >= fields
        and np.isfinite(arr).all()
    ):
        raise ValueError(
            f"{name}: the observation is {arr.dtype} {list(arr.shape)} "
            f"{np.asarray(obs).tolist()!r:.60}; valid: a finite 1-D array of ≥ {fields} numbers"
        )
    return arr


class Raw:
    """The observation as the env gives it (a finite 1-D array; anything else is refused)."""

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        _checked_obs(obs, 1, "Raw")
        return obs


class StreamRelative:
    """Fields :data:`RELATIVE_FIELDS` minus their running mean over the episode so far (the
    current frame included: the first frame's are 0). An observation is a finite 1-D array of
    ≥ 4 fields: anything else is refused before it enters the running mean."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._n = 0
        self._sum = np.zeros(RELATIVE_FIELDS.stop - RELATIVE_FIELDS.start, np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = _checked_obs(obs, RELATIVE_FIELDS.stop, "StreamRelative")  # before the state
        head = np.asarray(obs[RELATIVE_FIELDS], np.float64)
        self._n += 1
        self._sum += head
        out = np.array(obs, np.float32, copy=True)
        out[RELATIVE_FIELDS] = head - self._sum / self._n
        return out


OBSERVATIONS: dict[str, Callable[[], Raw | StreamRelative]] = {
    "raw": Raw,
    "stream": StreamRelative,
}
"""A learned scheduler's observation transforms by name."""


@checked
def observer(name: str) -> Raw | StreamRelative:
    """A fresh transform ``name``; an unknown name lists the valid ones."""
    if name not in OBSERVATIONS:
        raise ValueError(f"unknown observation {name!r}; valid: {sorted(OBSERVATIONS)}")
    return OBSERVATIONS[name]()


__all__ = ["OBSERVATIONS", "RELATIVE_FIELDS", "Raw", "StreamRelative", "observer"]
