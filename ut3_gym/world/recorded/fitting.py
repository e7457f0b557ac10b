"""Fitting a recorded sequence to the model: crop, resize, intrinsics and poses.

A centred crop to the target aspect ratio, then a resize (RGB: area averaging; dense depth:
nearest neighbour; sparse depth such as KITTI's projected LiDAR: the mean of the valid samples
in each target pixel), with the intrinsics shifted by the crop and scaled by the resize. Pixel
u is the integer index of its centre (as in the renderer and the warping), and ``cv2.resize``
aligns pixel centres, so u' = (u − x0 + ½)·s − ½.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ut3_gym.world.recorded.common import RawSequence
from ut3_gym.world.render import MAX_DEPTH


def scale_intrinsics(K: np.ndarray, sx: float, sy: float, x0: float = 0.0, y0: float = 0.0):
    """[3, 3] float64 intrinsics [px] after cropping at (x0, y0) [px] and scaling by (sx, sy),
    pixel centres aligned: c' = (c − crop + ½)·s − ½, f' = f·s."""
    K = np.asarray(K, np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] - x0 + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] - y0 + 0.5) * sy - 0.5
    return K


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """[T, 4, 4] camera-to-world poses re-expressed in the first camera's frame, float32 (small
    coordinates keep float32 precise); all NaN when any pose is unknown."""
    if not np.isfinite(poses).all():
        return np.full(poses.shape, np.nan, np.float32)
    return (np.linalg.inv(poses[0]) @ poses).astype(np.float32)


def _resize(a: Any, width: int, height: int, interpolation: int) -> np.ndarray:
    return np.asarray(cv2.resize(a, (width, height), interpolation=interpolation))


def fit(raw: RawSequence, height: int, width: int) -> tuple[np.ndarray, ...]:
    """Crop to the target aspect, resize to height × width, and adjust the intrinsics.

    Returns:
        ``rgb`` [T, H, W, 3] uint8, ``depth`` [T, H, W] float32 (0 invalid), ``valid`` [T, H, W]
        bool, ``K`` [3, 3] float32.
    """
    h0, w0 = raw.rgb[0].shape[:2]
    target = width / height
    if w0 / h0 > target:
        cw, ch = round(h0 * target), h0
    else:
        cw, ch = w0, round(w0 / target)
    x0, y0 = (w0 - cw) // 2, (h0 - ch) // 2
    K = scale_intrinsics(raw.K, width / cw, height / ch, x0, y0)
    T = len(raw.rgb)
    rgb = np.empty((T, height, width, 3), np.uint8)
    depth = np.zeros((T, height, width), np.float32)
    valid = np.zeros((T, height, width), bool)
    same = (cw, ch) == (width, height)
    for t in range(T):
        img = raw.rgb[t][y0 : y0 + ch, x0 : x0 + cw]
        rgb[t] = img if same else _resize(img, width, height, cv2.INTER_AREA)
        d = raw.depth[t]
        if d is None:
            continue
        d = np.where(np.isfinite(d), d, 0.0)[y0 : y0 + ch, x0 : x0 + cw]
        ok = (d > 1e-3) & (d <= MAX_DEPTH)
        if same:
            out = np.where(ok, d, 0.0)
        elif raw.sparse:
            num = _resize((d * ok).astype(np.float32), width, height, cv2.INTER_AREA)
            den = _resize(ok.astype(np.float32), width, height, cv2.INTER_AREA)
            out = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
        else:
            d = np.where(ok, d, 0.0).astype(np.float32)
            out = _resize(d, width, height, cv2.INTER_NEAREST_EXACT)  # centre-aligned
        depth[t] = out
        valid[t] = (out > 1e-3) & (out <= MAX_DEPTH)
    return rgb, depth, valid, K.astype(np.float32)
