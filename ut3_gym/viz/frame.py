"""Pictures of an episode: the env's ``rgb_array`` frame."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ut3_gym._internal.plotting import colorize
from ut3_gym._internal.schema import whole
from ut3_gym.world.sheet import depth_colormap
from ut3_gym.world.stream import Stream

SCALE = 2
"""Upscaling of the rendered panels (64 × 224 frames become 128 × 448 per panel)."""
HEADER_HEIGHT = 16
"""[px, before :data:`SCALE`] Height of the label above each panel."""
STRIP_HEIGHT = 56
"""[px, final] Height of the timeline strip under the panels."""
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_INTENSITY, _ENTROPY, _KEY = (80, 150, 255), (255, 160, 40), (230, 40, 40)


def sigma_colormap(sigma: np.ndarray) -> np.ndarray:
    """σ [H, W] → uint8 RGB (viridis on log σ over a fixed range, so frames compare)."""
    x = np.clip((np.log(np.maximum(sigma, 1e-6)) + 3.0) / 4.0, 0.0, 1.0)
    return (colorize("sigma", x) * 255).round().astype(np.uint8)


def _text(img: np.ndarray, text: str, x: int, y: int, color: tuple[int, int, int]) -> None:
    cv2.putText(img, text, (x, y), _FONT, 0.45, color, 1, cv2.LINE_AA)


def _panel(image: np.ndarray, label: str) -> np.ndarray:
    """``image`` [H, W, 3] upscaled by :data:`SCALE` under a header naming it."""
    H, W = image.shape[:2]
    big = cv2.resize(image, (W * SCALE, H * SCALE), interpolation=cv2.INTER_NEAREST)
    header = np.full((HEADER_HEIGHT * SCALE, W * SCALE, 3), 24, np.uint8)
    _text(header, label, 6, HEADER_HEIGHT * SCALE - 10, (235, 235, 235))
    return np.concatenate([header, big], axis=0)


def _real(v: Any) -> bool:
    """Whether ``v`` is a real number, numpy's too (a bool or a complex number is none)."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _check_frame_inputs(
    stream: Any, t: Any, depth: Any, sigma: Any, history: Any, weights: Any
) -> None:
    """:func:`env_frame`'s checks, by hand (it draws every rendered step): a ``ValueError``
    naming the argument (a string depth had been numpy's DTypePromotionError, a complex one a
    ComplexWarning, a 2-tuple of history an unpack error, ``stream=None`` a TypeError, a
    complex entropy or ``True`` as an intensity been drawn, ``weights=123`` printed)."""
    if not all(hasattr(stream, a) for a in ("rgb", "intensity", "__len__")):
        raise ValueError(f"env_frame: stream is a {type(stream).__name__}; valid: a Stream")
    T, size = len(stream), tuple(stream.rgb.shape[1:3])
    if not whole(t) or not 0 <= t < T:
        raise ValueError(f"env_frame: t = {t!r}; valid: a frame in 0 … {T - 1}")
    for name, a in (("depth", depth), ("sigma", sigma)):
        arr = np.asarray(a) if isinstance(a, np.ndarray) else None
        if arr is None or arr.dtype.kind not in "iuf" or arr.shape != size:
            what = f"{arr.dtype} {list(arr.shape)}" if arr is not None else type(a).__name__
            raise ValueError(
                f"env_frame: {name} is {what}; valid: a real array of the frame's [H, W] = "
                f"{list(size)}"
            )
        if np.isinf(arr).any():
            raise ValueError(f"env_frame: {name} holds ±inf; valid: finite values or NaN")
    if not isinstance(history, list) or not all(
        isinstance(h, tuple)
        and len(h) == 3
        and _real(h[0])
        and _real(h[1])
        and isinstance(h[2], bool | np.bool_)
        for h in history
    ):
        raise ValueError(
            f"env_frame: history = {str(history)[:60]}; valid: a list of (intensity, entropy, "
            "keyframe) tuples of two real numbers and a bool, one per frame so far"
        )
    if not isinstance(weights, str):
        raise ValueError(
            f"env_frame: weights = {weights!r:.40}; valid: a str naming the weights (or '')"
        )
    if len(history) > T:
        raise ValueError(f"env_frame: history has {len(history)} entries of a {T}-frame stream")


def env_frame(
    stream: Stream,
    t: int,
    depth: np.ndarray,
    sigma: np.ndarray,
    history: list[tuple[float, float, bool]],
    weights: str = "",
) -> np.ndarray:
    """Labelled panels *frame* | *predicted depth* | *uncertainty σ* (``weights`` names the
    weights the depth comes from), above a timeline strip of intensity (blue), frame entropy
    (orange, min–max scaled) and keyframes (red ticks) so far.

    ``stream`` is a :class:`Stream`, ``t`` a frame of it, ``depth`` [m] and ``sigma`` real
    [H, W] arrays of its frames' shape, finite or NaN, ``history`` a list of (intensity,
    entropy, keyframe) per frame so far (two real numbers and a bool) and ``weights`` a str: a
    ``ValueError`` naming the argument if not.

    Returns uint8 [SCALE·(16 + H) + 56, SCALE·3·W, 3] (216 × 1344 for 64 × 224 frames)."""
    _check_frame_inputs(stream, t, depth, sigma, history, weights)
    T = len(stream)
    valid = np.ones_like(depth, dtype=bool)
    depth_label = "predicted depth" + (f" ({weights})" if weights else "")
    top = np.concatenate(
        [
            _panel(stream.rgb[t], f"frame {t + 1}/{T}"),
            _panel(depth_colormap(depth, valid), depth_label),
            _panel(sigma_colormap(sigma), "uncertainty sigma"),
        ],
        axis=1,
    )
    width = top.shape[1]
    strip = np.full((STRIP_HEIGHT, width, 3), 24, np.uint8)
    x0, y0, y1 = 6, 18, STRIP_HEIGHT - 3  # plot area: below the legend line
    _text(strip, "timeline:", x0, 13, (235, 235, 235))
    for i, (name, color) in enumerate(
        (("intensity", _INTENSITY), ("frame entropy", _ENTROPY), ("keyframes", _KEY))
    ):
        _text(strip, name, 90 + 130 * i, 13, color)
    if history:
        arr = np.array([(s, e) for s, e, _ in history], np.float64)
        xs = (x0 + np.arange(len(history)) * (width - 1 - 2 * x0) / max(T - 1, 1)).round()
        xs = xs.astype(np.int32)

        def line(values: np.ndarray, color: tuple[int, int, int]) -> None:
            ys = (y1 - values * (y1 - y0)).round().astype(np.int32)
            pts = np.stack([xs, ys], axis=1)[:, None]
            cv2.polylines(strip, [pts], False, color, 1, cv2.LINE_AA)

        intensity = np.nan_to_num(arr[:, 0], nan=0.0)
        line(np.clip(intensity, 0, 1), _INTENSITY)
        e = arr[:, 1]
        span = max(float(np.ptp(e)), 1e-6)
        line((e - e.min()) / span, _ENTROPY)
        for x, (_, _, key) in zip(xs, history, strict=True):
            if key:
                cv2.line(strip, (int(x), y1 - 8), (int(x), y1), _KEY, 2)
    return np.concatenate([top, strip], axis=0)
