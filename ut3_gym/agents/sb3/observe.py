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


OBS_MAX = float(np.finfo(np.float32).max)
"""The largest magnitude of an observation's value: float32's, the dtype of the envs'
observation spaces (the λ env's fields lie within ±2·``Z_MAX`` = ±200)."""


def _checked_obs(obs: Any, fields: int, name: str) -> np.ndarray:
    """``obs`` when it is a real 1-D array of ≥ ``fields`` values within ±:data:`OBS_MAX`
    (finite); a one-line ``ValueError`` if not (by hand: this runs every step). A NaN had made
    every later field-0 value of the episode NaN silently, 1e308 overflowed the running sum to
    −inf, a short array been a broadcast error, a scalar an IndexError."""
    arr = np.asarray(obs)
    if not (
        arr.dtype.kind in "iuf"
        and arr.ndim == 1
        and arr.shape[0] >= fields
        and (np.abs(arr) <= OBS_MAX).all()
    ):
        raise ValueError(
            f"{name}: the observation is {arr.dtype} {list(arr.shape)} "
            f"{np.asarray(obs).tolist()!r:.60}; valid: a finite 1-D array of ≥ {fields} numbers "
            f"within ±{OBS_MAX:.4g} (float32's range)"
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
    ≥ 4 fields within ±:data:`OBS_MAX` whose difference from the mean fits float32 (1e308 had
    overflowed the running sum to −inf): anything else is refused before it enters the mean."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._n = 0
        self._sum = np.zeros(RELATIVE_FIELDS.stop - RELATIVE_FIELDS.start, np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = _checked_obs(obs, RELATIVE_FIELDS.stop, "StreamRelative")  # before the state
        head = np.asarray(obs[RELATIVE_FIELDS], np.float64)
        total = self._sum + head  # float64: no overflow of values within ±OBS_MAX
        diff = head - total / (self._n + 1)
        if not (np.abs(diff) <= OBS_MAX).all():  # it would be ±inf in float32
            raise ValueError(
                f"StreamRelative: the observation {np.asarray(obs).tolist()!r:.60} differs from "
                f"the episode's running mean by more than float32 holds (±{OBS_MAX:.4g})"
            )
        self._n, self._sum = self._n + 1, total  # the state changes only when it is finite
        out = np.array(obs, np.float32, copy=True)
        out[RELATIVE_FIELDS] = diff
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


__all__ = ["OBSERVATIONS", "OBS_MAX", "RELATIVE_FIELDS", "Raw", "StreamRelative", "observer"]
