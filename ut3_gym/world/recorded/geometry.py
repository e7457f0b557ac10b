"""Geometry and writing helpers the recorded formats share: Euler angles, rigid transforms,
PNG writing and RGB ↔ BGR."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np


def euler_xyz(angles: np.ndarray) -> np.ndarray:
    """R = Rz(c)·Ry(b)·Rx(a) for extrinsic x-y-z Euler angles (a, b, c) [rad]."""
    a, b, c = (float(v) for v in angles)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def euler_of(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_xyz` (away from gimbal lock) [rad]."""
    b = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    a = math.atan2(float(R[2, 1]), float(R[2, 2]))
    c = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return np.array([a, b, c])


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[4, 4] transform from a rotation (9 numbers) and a translation (3 numbers)."""
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = t.reshape(3)
    return T


def write_png(path: Path, img: np.ndarray) -> None:
    """Write ``img`` (BGR or single-channel) as a PNG, creating folders."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def bgr(rgb: np.ndarray) -> np.ndarray:
    """RGB → BGR (OpenCV's order), contiguous."""
    return np.ascontiguousarray(rgb[..., ::-1])
