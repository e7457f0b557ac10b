"""Pictures of an episode: the env's ``rgb_array`` frame."""

from __future__ import annotations

import cv2
import numpy as np

from ut3_gym.world.sheet import depth_colormap
from ut3_gym.world.stream import Stream

STRIP_HEIGHT = 40
"""[px] Height of the timeline strip under the panels."""


def sigma_colormap(sigma: np.ndarray) -> np.ndarray:
    """σ [H, W] → uint8 RGB (viridis on log σ over a fixed range, so frames compare)."""
    import matplotlib

    x = np.clip((np.log(np.maximum(sigma, 1e-6)) + 3.0) / 4.0, 0.0, 1.0)
    return (matplotlib.colormaps["viridis"](x)[..., :3] * 255).round().astype(np.uint8)


def env_frame(
    stream: Stream,
    t: int,
    depth: np.ndarray,
    sigma: np.ndarray,
    history: list[tuple[float, float, bool]],
) -> np.ndarray:
    """frame | predicted depth | uncertainty σ, above a strip of intensity (blue), frame
    entropy (orange) and keyframes (red ticks) so far. Returns uint8 [H + 40, 3·W, 3]."""
    W = depth.shape[1]
    valid = np.ones_like(depth, dtype=bool)
    top = np.concatenate(
        [stream.rgb[t], depth_colormap(depth, valid), sigma_colormap(sigma)], axis=1
    )
    strip = np.full((STRIP_HEIGHT, 3 * W, 3), 24, np.uint8)
    T = len(stream)
    if history:
        arr = np.array([(s, e) for s, e, _ in history], np.float64)
        xs = (np.arange(len(history)) * (3 * W - 1) / max(T - 1, 1)).round().astype(np.int32)

        def line(values: np.ndarray, color: tuple[int, int, int]) -> None:
            ys = ((1.0 - values) * (STRIP_HEIGHT - 4) + 2).round().astype(np.int32)
            pts = np.stack([xs, ys], axis=1)[:, None]
            cv2.polylines(strip, [pts], False, color, 1, cv2.LINE_AA)

        line(np.clip(arr[:, 0], 0, 1), (80, 150, 255))
        e = arr[:, 1]
        span = max(float(np.ptp(e)), 1e-6)
        line((e - e.min()) / span, (255, 160, 40))
        for x, (_, _, key) in zip(xs, history, strict=True):
            if key:
                cv2.line(
                    strip, (int(x), STRIP_HEIGHT - 8), (int(x), STRIP_HEIGHT - 1), (230, 40, 40), 1
                )
    return np.concatenate([top, strip], axis=0)
