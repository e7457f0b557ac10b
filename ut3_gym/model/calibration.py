"""Source calibration: the distribution of frame entropy statistics on held-out ``Clear``
streams (the last train seeds, never used for training), stored with the checkpoint.

Schedulers observe entropy statistics z-scored against this distribution, and the UT³ rule
adapts when a frame's mean entropy exceeds τ_q = quantile(S_val, q).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ut3_gym._internal.arguments import checked
from ut3_gym.model.inference import frame_masks, infer, to_tensor
from ut3_gym.model.protocol import DepthModel

STD_FLOOR = 0.05
"""[nats] Smallest denominator of an entropy z-score."""


CALIBRATION_MAX = 1_000_000
"""[frames] The most calibration frames a :class:`Calibration` holds (the shipped one has
2 000; each is a float64 the quantile rule searches)."""


@dataclass(frozen=True)
class Calibration:
    """Frame entropy statistics of the source calibration frames."""

    mean: np.ndarray
    """[3] mean of (entropy_mean, entropy_std, entropy_p90) over calibration frames [nats]."""
    std: np.ndarray
    """[3] their standard deviations [nats]."""
    sorted_mean: np.ndarray
    """[N] sorted frame mean entropies S_val [nats] (N calibration frames)."""

    def __post_init__(self) -> None:
        """Refuse what observations and the quantile rule would read wrongly: every field a
        finite real numpy array, ``mean`` and ``std`` of shape [3] with std ≥ 0, ``sorted_mean``
        1-D, non-empty and sorted (``TypeError`` / ``ValueError`` naming the field). Each is
        kept as a read-only float64 copy (the source's digest covers these values)."""
        for name, shape in (("mean", (3,)), ("std", (3,)), ("sorted_mean", None)):
            v = getattr(self, name)
            if not isinstance(v, np.ndarray) or v.dtype.kind not in "fiu":
                raise TypeError(
                    f"Calibration.{name} is {type(v).__name__} "
                    f"{getattr(v, 'dtype', '')}; valid: a numpy array of real numbers"
                )
            ok = v.shape == shape if shape else (v.ndim == 1 and 1 <= v.size <= CALIBRATION_MAX)
            if not ok:
                want = f"shape {shape}" if shape else f"a 1-D array of 1 … {CALIBRATION_MAX} frames"
                raise ValueError(f"Calibration.{name} has shape {v.shape}; valid: {want}")
            if not (np.isfinite(v).all() and (np.abs(v) < 1e30).all()):  # quantiles overflow
                raise ValueError(f"Calibration.{name} = {v[:5]} is not finite (|value| < 1e30)")
            kept = np.array(v, dtype=np.float64)  # a copy: a later change to v cannot reach it
            kept.flags.writeable = False
            object.__setattr__(self, name, kept)
        if (self.std < 0).any():
            raise ValueError(f"Calibration.std = {self.std}; valid: ≥ 0")
        if (np.diff(self.sorted_mean) < 0).any():
            raise ValueError("Calibration.sorted_mean is not sorted; valid: np.sort(...) of it")

    @property
    def scale(self) -> np.ndarray:
        """[3] z-score denominators: the std, floored at :data:`STD_FLOOR` so that a nearly
        constant statistic (the p90 varies by ~0.01 nats on Clear) does not turn float noise
        into large observation changes."""
        return np.maximum(self.std, STD_FLOOR)

    @checked
    def quantile_of(self, entropy_mean: np.ndarray | float) -> np.ndarray:
        """Empirical CDF of S_val at ``entropy_mean`` (real numbers [nats]): the fraction of
        source frames below it."""
        raw = np.asarray(entropy_mean)
        if raw.dtype.kind not in "iuf":  # "2.0" had been parsed, 1+1j lost its imaginary part
            raise ValueError(
                f"quantile_of: entropy_mean of {raw.dtype}; valid: real numbers [nats]"
            )
        x = raw.astype(np.float64)
        if not np.isfinite(x).all():
            raise ValueError(f"quantile_of: entropy_mean must be finite [nats], got {entropy_mean}")
        return (np.searchsorted(self.sorted_mean, x, side="right") / len(self.sorted_mean)).astype(
            np.float32
        )

    @checked
    def tau(self, q: float) -> float:
        """τ_q = quantile(S_val, q), the UT³ keyframe threshold [nats]."""
        if not 0.0 <= q <= 1.0:  # a number: @checked
            raise ValueError(f"q must lie in [0, 1], got {q}")
        return float(np.quantile(self.sorted_mean, q))

    def to_tensors(self) -> dict[str, torch.Tensor]:
        return {
            "mean": torch.from_numpy(self.mean.astype(np.float64)),
            "std": torch.from_numpy(self.std.astype(np.float64)),
            "sorted_mean": torch.from_numpy(self.sorted_mean.astype(np.float64)),
        }

    @classmethod
    def from_tensors(cls, data: dict[str, torch.Tensor]) -> Calibration:
        return cls(
            mean=data["mean"].numpy().astype(np.float64),
            std=data["std"].numpy().astype(np.float64),
            sorted_mean=np.sort(data["sorted_mean"].numpy().astype(np.float64)),
        )


@checked
def stream_stats(
    model: DepthModel, rgb: np.ndarray, stream_seed: int, batch: int = 25
) -> np.ndarray:
    """Raw entropy statistics [T, 3] of every frame of a stream ``rgb`` [T, H, W, 3]."""
    if batch < 1:
        raise ValueError(f"stream_stats: batch = {batch!r}; valid: an integer ≥ 1 frames")
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 4 or not len(rgb):
        raise ValueError(f"stream_stats: rgb of shape {np.shape(rgb)}; valid: [T ≥ 1, H, W, 3]")
    T, H, W = rgb.shape[:3]
    out = []
    for a in range(0, T, batch):
        frames = list(range(a, min(T, a + batch)))
        masks = frame_masks(model, stream_seed, frames, step=-1, height=H, width=W)
        out.append(infer(model, to_tensor(rgb[frames]), masks).stats.double().numpy())
    return np.concatenate(out, axis=0)


@checked
def calibrate(model: DepthModel, streams: list[tuple[np.ndarray, int]]) -> Calibration:
    """Build the calibration from ``(rgb [T, H, W, 3], stream_seed)`` pairs of held-out Clear
    streams."""
    if not streams:
        raise ValueError("calibrate: streams must be a non-empty list of (rgb, stream_seed) pairs")
    per_stream = [stream_stats(model, rgb, seed) for rgb, seed in streams]
    for (_, seed), st in zip(streams, per_stream, strict=True):
        bad = np.flatnonzero(~np.isfinite(st).all(axis=1))
        if bad.size:
            raise FloatingPointError(
                f"calibration stream {seed}: the network's entropy statistics of frames "
                f"{bad[:5].tolist()} are not finite — its weights or its forward pass give "
                "non-finite values on real frames"
            )
    stats = np.concatenate(per_stream, axis=0)
    std = stats.std(axis=0)
    return Calibration(
        mean=stats.mean(axis=0),
        std=np.where(std > 1e-9, std, 1.0),
        sorted_mean=np.sort(stats[:, 0]),
    )


__all__ = ["Calibration", "calibrate", "stream_stats"]


@checked
def stream_calibration(
    model: DepthModel, task: str, seeds: list[int], length: int, progress: bool = False
) -> Calibration:
    """:func:`calibrate` on streams ``seeds`` of ``task``, ``length`` [frames] each (rendered
    without the cache)."""
    from tqdm import tqdm

    from ut3_gym.world.stream import make_stream

    streams = []
    for seed in tqdm(seeds, desc="calibration", disable=not progress):
        s = make_stream(task, seed, length, use_cache=False)
        streams.append((s.rgb, s.seed))
    return calibrate(model, streams)
