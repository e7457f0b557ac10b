"""One inference pass of the Y-network on a frame: depth from E→T, uncertainty from E(mask)→S.

The entropy of the S head's Gaussian on the masked pixels is the signal every scheduler sees.
The mask of frame t of stream s is drawn from a generator seeded by (s, t, :data:`OBS_STEP`), so
the observation is a pure function of (weights, frame, stream seed, frame index).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from ut3_gym.model.losses import apply_mask, entropy_map, random_patch_mask
from ut3_gym.model.protocol import DepthModel

OBS_STEP = -1
"""Step index of the observation mask (TTT steps use 0, 1, …, k − 1)."""
STAT_NAMES = ("entropy_mean", "entropy_std", "entropy_p90")
"""Frame entropy statistics, in this order."""


def mask_seed(stream_seed: int, frame: int, step: int) -> int:
    """A 63-bit seed for the masks of (stream seed, frame index, step): a pure function."""
    state = np.random.SeedSequence([int(stream_seed), int(frame), int(step) + 1]).generate_state(2)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def frame_masks(
    model: DepthModel, stream_seed: int, frames: list[int], step: int, height: int, width: int
) -> Tensor:
    """Patch masks [B, 1, H, W] for ``frames`` of a stream at ``step`` (1 = masked);
    ``stream_seed``, each frame index and ``step`` (−1: the observation, else a TTT step ≥ 0)
    integers within their bounds (a ``ValueError`` naming them: 2.5 and ``True`` had been
    truncated by ``int()`` into another frame's mask)."""
    from ut3_gym._internal.schema import BOUNDS, whole

    seed_hi, t_hi = int(BOUNDS["seed"].hi), int(BOUNDS["length"].hi) - 1
    if not whole(stream_seed) or not 0 <= stream_seed <= seed_hi:
        raise ValueError(f"stream seed {stream_seed!r}; valid: an integer in 0 … {seed_hi}")
    if not frames or not all(whole(t) and 0 <= t <= t_hi for t in frames):
        raise ValueError(
            f"frame indices {list(frames)[:5]}; valid: one or more integers in 0 … {t_hi}"
        )
    if not whole(step) or step < OBS_STEP:
        raise ValueError(f"mask step {step!r}; valid: an integer ≥ {OBS_STEP}")
    cfg = model.config
    out = []
    for t in frames:
        g = torch.Generator().manual_seed(mask_seed(stream_seed, t, step))
        out.append(random_patch_mask(1, height, width, cfg.mask_ratio, cfg.mask_patch, g))
    return torch.cat(out, dim=0)


def to_tensor(rgb: np.ndarray) -> Tensor:
    """uint8 frames [B, H, W, 3] (or one [H, W, 3]) → float [B, 3, H, W] in [0, 1]; anything
    else is a ``ValueError`` (float RGB in [0, 1] would be divided by 255 once more)."""
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim not in (3, 4):
        raise ValueError(
            f"frames are {type(rgb).__name__} {getattr(rgb, 'dtype', '')} of shape "
            f"{getattr(rgb, 'shape', None)}; valid: uint8 [B, H, W, 3] or [H, W, 3] (0 … 255)"
        )
    if rgb.shape[-1] != 3:
        raise ValueError(f"frames of shape {rgb.shape}; valid: 3 colour channels last (RGB)")
    if rgb.ndim == 3:
        rgb = rgb[None]
    arr = np.ascontiguousarray(rgb)
    if not arr.flags.writeable:  # shared read-only stream arrays: torch wants its own buffer
        arr = arr.copy()
    return torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)


class Inference(NamedTuple):
    """Outputs of :func:`infer` for a batch of B frames."""

    depth: Tensor
    """[B, H, W] predicted depth [m]."""
    stats: Tensor
    """[B, 3] raw entropy statistics (mean, std, p90 over masked pixels) [nats]."""
    sigma: Tensor
    """[B, H, W] channel-mean σ of the S head (for display)."""


def entropy_stats(entropy: Tensor, mask: Tensor) -> Tensor:
    """Mean, std and 90th percentile [B, 3] of an entropy map [B, H, W] over masked pixels.

    Every image of a batch has the same number of masked pixels (the mask ratio is exact), so
    the masked values reshape to [B, n].
    """
    b = entropy.shape[0]
    values = entropy[mask[:, 0] > 0.5].reshape(b, -1)  # [B, n]
    return torch.stack(
        [values.mean(dim=1), values.std(dim=1), torch.quantile(values, 0.9, dim=1)], dim=1
    )


def sound(depth: Tensor) -> bool:
    """Whether a predicted depth [B, 1, H, W] [m] is finite and positive everywhere (a network
    that gives NaN, ±inf or depth ≤ 0 is refused, never scored)."""
    return bool((torch.isfinite(depth) & (depth > 0)).all())


@torch.no_grad()
def infer(model: DepthModel, x: Tensor, mask: Tensor) -> Inference:
    """Depth and entropy statistics of frames ``x`` [B, 3, H, W] in [0, 1] under ``model``.

    Runs the encoder once on the batch [x; mask(x)] (BatchNorm in eval mode, so the two halves
    do not interact), T on the first half and S on the second.
    """
    was_training = model.training
    model.eval()
    b = x.shape[0]
    feats = model.encode(torch.cat([x, apply_mask(x, mask)], dim=0))
    depth = model.predict_depth([f[:b] for f in feats]).depth[:, 0]  # [B, H, W]
    rec = model.reconstruct([f[b:] for f in feats])
    ent = entropy_map(rec.sigma)  # [B, H, W]
    stats = entropy_stats(ent, mask)
    if was_training:
        model.train()
    return Inference(depth=depth, stats=stats, sigma=rec.sigma.mean(dim=1))


def check_threads(threads: int) -> None:
    """Raise :class:`~ut3_gym._internal.schema.SchemaError` unless ``threads`` is a whole
    count in :data:`~ut3_gym._internal.schema.BOUNDS` ``threads`` (torch segfaults on 10⁶)."""
    from ut3_gym._internal.schema import BOUNDS, SchemaError, whole

    if not whole(threads):
        raise SchemaError(f"threads = {threads!r}; valid: an integer in 1 … 256")
    BOUNDS["threads"].check(int(threads), "threads")


def apply_threads(threads: int | None) -> None:
    """``torch.set_num_threads(threads)`` when set and different (torch's setting is per
    process: an env with ``threads`` applies it at every ``reset`` and ``step``)."""
    if threads is not None and torch.get_num_threads() != threads:
        check_threads(threads)
        torch.set_num_threads(threads)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with ``threads`` torch threads, then restore the caller's setting."""
    before = torch.get_num_threads()
    check_threads(threads)
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
