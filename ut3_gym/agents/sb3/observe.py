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

import numpy as np

RELATIVE_FIELDS = slice(0, 4)
"""The observation fields ``stream`` makes relative: z of the entropy mean, std, p90 and the
Clear quantile of the mean."""


class Raw:
    """The observation as the env gives it."""

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return obs


class StreamRelative:
    """Fields :data:`RELATIVE_FIELDS` minus their running mean over the episode so far (the
    current frame included: the first frame's are 0)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._n = 0
        self._sum = np.zeros(RELATIVE_FIELDS.stop - RELATIVE_FIELDS.start, np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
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


def observer(name: str) -> Raw | StreamRelative:
    """A fresh transform ``name``; an unknown name lists the valid ones."""
    if name not in OBSERVATIONS:
        raise ValueError(f"unknown observation {name!r}; valid: {sorted(OBSERVATIONS)}")
    return OBSERVATIONS[name]()


__all__ = ["OBSERVATIONS", "RELATIVE_FIELDS", "Raw", "StreamRelative", "observer"]
