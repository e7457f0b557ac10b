"""Backends answer the environment's two questions about a stream: what happens to frame t
under given weights (depth metrics, entropy statistics), and which weights TTT-k on frame t
produces. The live backend runs the network; the table backend (:mod:`ut3_gym.replay.tables`) looks
the same answers up.

Weights are named by a *label*: ``None`` for the source weights; in scratch mode ``(j, k)`` for
"TTT-k on frame j from the source weights" — every weight state a scratch episode can reach. In
warm mode labels are ``("warm", n)`` for the n-th adaptation of the episode (live only).
"""

from __future__ import annotations

import time
from typing import NamedTuple, Protocol

import numpy as np

from ut3_gym.metrics import (
    STREAM_METRIC_INDEX,
    STREAM_METRIC_NAMES,
    LagTargets,
    batch_errors,
    lag_targets,
    lagged_errors,
)
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.ttt.clock import LAG_MAX
from ut3_gym.ttt.engine import StateDict, TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world.lazy import LazyStream
from ut3_gym.world.stream import Stream

Label = tuple | None


class Outcome(NamedTuple):
    """Frame t under some weights."""

    metrics: np.ndarray
    """[7] float64 depth metrics (abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3); NaN when the
    frame has no valid ground truth."""
    stats: np.ndarray
    """[3] float64 raw entropy statistics (mean, std, p90) [nats]."""


class Backend(Protocol):
    """What :class:`~ut3_gym.envs.lam.UT3StreamEnv` needs from a backend."""

    wall_ms: float
    """[ms] wall-clock spent by the backend since the last :meth:`take_wall_ms`."""

    def begin(self, stream: Stream | LazyStream) -> None: ...

    def outcome(self, label: Label, t: int) -> Outcome: ...

    def values(self, label: Label, t: int) -> list[float]:
        """:meth:`outcome` as 10 Python floats: the 7 metrics, then the 3 statistics."""
        ...

    def adapt(self, label: Label, t: int, k: int, keep: Label = None) -> Label:
        """The label of TTT-k on frame t (from ``label`` in warm mode, the source in scratch
        mode); ``keep``: weights that must stay at hand beside the new ones (the published
        weights of the asynchronous clock, while the adapter works)."""
        ...

    def maps(self, label: Label, t: int) -> tuple[np.ndarray, np.ndarray]: ...

    def lagged(self, label: Label, t: int) -> np.ndarray:
        """[LAG_MAX + 1, 2] abs_rel and a1 of frame t's output at lags 0 … LAG_MAX (NaN past
        the stream's end; float32 from a table, float64 live)."""
        ...

    def take_wall_ms(self) -> float: ...


class LiveBackend:
    """Runs the network: TTT on the frame, inference under the adapted weights.

    Ground truth enters only :func:`~ut3_gym.metrics.batch_errors`, after prediction.
    """

    def __init__(self, source: SourceModel, config: TTTConfig, init: str) -> None:
        if init not in ("scratch", "warm"):
            raise ValueError(f"init must be 'scratch' or 'warm', got {init!r}")
        self.engine = TTTEngine(source, config)
        self.init = init
        self.wall_ms = 0.0
        self._stream: Stream | None = None
        self._states: dict[Label, StateDict] = {}
        self._loaded: Label = "unloaded"  # type: ignore[assignment]
        self._cache: dict[tuple[Label, int], Outcome] = {}
        self._maps: dict[tuple[Label, int], tuple[np.ndarray, np.ndarray]] = {}
        self._targets: LagTargets | None = None  # the stream's ground truth for lagged errors
        self._n = 0

    def begin(self, stream: Stream | LazyStream) -> None:
        self._stream = stream.full if isinstance(stream, LazyStream) else stream
        self._targets = None
        self._states = {None: self.engine.source_state}
        self._loaded = "unloaded"  # type: ignore[assignment]
        self._cache.clear()
        self._maps.clear()
        self._n = 0
        self.wall_ms = 0.0

    def _load(self, label: Label) -> None:
        if self._loaded != label:
            self.engine.load(self._states[label])
            self._loaded = label

    def outcome(self, label: Label, t: int) -> Outcome:
        key = (label, t)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        s = self._stream
        assert s is not None, "begin() first"
        t0 = time.perf_counter()
        self._load(label)
        inf = self.engine.infer(s.rgb[t : t + 1], s.seed, [t])
        depth = inf.depth.numpy()
        metrics = batch_errors(s.depth[t : t + 1], depth, s.valid[t : t + 1])[0]
        out = Outcome(metrics=metrics, stats=inf.stats[0].double().numpy())
        self.wall_ms += (time.perf_counter() - t0) * 1000.0
        self._cache[key] = out
        self._maps = {key: (depth[0], inf.sigma[0].numpy())}
        return out

    def values(self, label: Label, t: int) -> list[float]:
        out = self.outcome(label, t)
        return [*out.metrics.tolist(), *out.stats.tolist()]

    def holds(self, label: Label) -> bool:
        """Whether the weights ``label`` are at hand (the source's, or the latest adaptation)."""
        return label in self._states

    def adapt(self, label: Label, t: int, k: int, keep: Label = None) -> Label:
        s = self._stream
        assert s is not None, "begin() first"
        t0 = time.perf_counter()
        init = self._states[None] if self.init == "scratch" else self._states[label]
        res = self.engine.adapt(frame_from_stream(s, t), k, init=init)
        if self.init == "scratch":
            new: Label = (t, k)
        else:
            self._n += 1
            new = ("warm", self._n)
        kept: dict[Label, StateDict] = (
            {keep: self._states[keep]} if keep is not None and keep in self._states else {}
        )
        self._states = {None: self._states[None], **kept, new: res.state}
        self._loaded = new
        # Outcomes of dropped states cannot be asked for again (a label is never reused).
        self._cache = {key: v for key, v in self._cache.items() if key[0] in self._states}
        self.wall_ms += (time.perf_counter() - t0) * 1000.0
        return new

    def lagged(self, label: Label, t: int) -> np.ndarray:
        """[LAG_MAX + 1, 2] abs_rel and a1 of frame t's depth under ``label`` against frames
        t … t + LAG_MAX (NaN past the stream's end): what the streaming protocol scores."""
        s = self._stream
        assert s is not None, "begin() first"
        depth, _ = self.maps(label, t)
        out = np.empty((LAG_MAX + 1, len(STREAM_METRIC_NAMES)))
        out[0] = self.outcome(label, t).metrics[list(STREAM_METRIC_INDEX)]
        if self._targets is None:
            self._targets = lag_targets(s.depth, s.valid)
        out[1:] = lagged_errors(self._targets, depth[None], t, LAG_MAX)[0]
        return out

    def maps(self, label: Label, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted depth [H, W] (m) and σ [H, W] of frame t under ``label`` (for render)."""
        if (label, t) not in self._maps:
            self._cache.pop((label, t), None)
            self.outcome(label, t)
        return self._maps[(label, t)]

    def take_wall_ms(self) -> float:
        ms, self.wall_ms = self.wall_ms, 0.0
        return ms
