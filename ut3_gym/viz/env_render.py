"""How a λ-protocol env draws itself (``render()``): a mixin of
:class:`~ut3_gym.envs.lam.UT3StreamEnv` that reads its episode state (declared below)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ut3_gym.model.inference import apply_threads
from ut3_gym.world.lazy import LazyStream


class Rendering:
    """``render()`` for the env.

    ``render()`` (``render_mode="rgb_array"``) returns uint8 ``[2·(16 + H) + 56, 2·3·W, 3]``
    (216 × 1344 for 64 × 224 frames): labelled panels *frame*, *predicted depth* (naming the
    weights shown) and *uncertainty σ*, above a timeline of intensity, frame entropy and
    keyframes so far. Its cost: on the live backend the maps of the step are kept, so nothing
    is recomputed (a few ms to draw); on the table backend one source-weights inference per
    frame (the first call builds the network, ≈ 1 s on a CPU; then ms), or with
    ``render_ttt=True`` a TTT-k re-run per new keyframe (seconds on a CPU).
    """

    render_mode: str | None
    render_ttt: bool
    threads: int | None
    _stream: Any
    _backend: Any
    _live: Any
    _label: Any
    _t: int
    _history: list[tuple[float, float, bool]]

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        if self._stream is None:
            raise RuntimeError("call reset() before render()")
        from ut3_gym.viz.frame import env_frame

        apply_threads(self.threads)
        t = max(self._t - 1, 0)
        backend = self._backend
        assert backend is not None
        label = self._label
        # A table holds outcomes, not depth maps: adapted maps would need the TTT re-run live
        # (seconds per keyframe on a CPU). Unless asked to, show the source weights' prediction.
        source_only = label is not None and not self.render_ttt and backend is not self._live
        depth, sigma = backend.maps(None if source_only else label, t)
        weights = "source weights" if source_only or label is None else "adapted weights"
        stream = self._stream.full if isinstance(self._stream, LazyStream) else self._stream
        return env_frame(stream, t, depth, sigma, self._history, weights=weights)
