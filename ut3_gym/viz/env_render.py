"""How a λ-protocol env draws itself (``render()``): a mixin of
:class:`~ut3_gym.envs.lam.UT3StreamEnv` that reads its episode state (declared below)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ut3_gym.world.lazy import LazyStream


class Rendering:
    """``render()`` for the env (see the env's *Rendering* section)."""

    render_mode: str | None
    render_ttt: bool
    _stream: Any
    _backend: Any
    _live: Any
    _label: Any
    _t: int
    _history: list[tuple[float, float, bool]]

    def _apply_threads(self) -> None:  # the env's
        raise NotImplementedError

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        if self._stream is None:
            raise RuntimeError("call reset() before render()")
        from ut3_gym.viz.frame import env_frame

        self._apply_threads()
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
