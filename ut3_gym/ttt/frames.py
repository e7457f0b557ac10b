"""What TTT may see of a frame (:class:`Frame`: images, intrinsics and odometry, never
depth), taken from a stream (:func:`frame_from_stream`) and checked before any step
(:func:`check_frame`)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import check_frame_size, whole
from ut3_gym.world.recorded.common import intrinsics_problem, pose_problem


class Frame(NamedTuple):
    """What TTT may see of frame t: images and odometry, never depth."""

    rgb: np.ndarray
    """[H, W, 3] uint8 current frame."""
    prev_rgb: np.ndarray | None
    """[H, W, 3] uint8 previous frame, or ``None`` on a stream's first frame."""
    K: np.ndarray
    """[3, 3] intrinsics [px]."""
    T_cur_to_prev: np.ndarray | None
    """[4, 4] maps current-camera points to previous-camera points (inv(P_prev) @ P_cur)."""
    stream_seed: int
    frame: int


@checked
def frame_from_stream(stream, t: int) -> Frame:
    """The TTT input of frame ``t`` of a :class:`~ut3_gym.world.Stream` (no depth); no previous
    frame on the first frame or where a pose is unknown."""
    if not all(hasattr(stream, a) for a in ("rgb", "poses", "K", "seed", "__len__")):
        raise TypeError(
            f"frame_from_stream: stream is a {type(stream).__name__}; valid: a Stream "
            "(ut3_gym.make_stream(task, seed))"
        )
    n = len(stream)
    if not whole(t) or not 0 <= t < n:
        raise ValueError(f"frame_from_stream: t = {t!r}; valid: a frame index in 0 … {n - 1}")
    t = int(t)
    # Recorded streams without odometry have NaN poses: no pair, so photo falls back to mae.
    paired = t > 0 and bool(np.isfinite(stream.poses[t - 1 : t + 1]).all())
    if not paired:
        return Frame(stream.rgb[t], None, stream.K, None, stream.seed, t)
    rel = np.linalg.inv(stream.poses[t - 1].astype(np.float64)) @ stream.poses[t]
    return Frame(stream.rgb[t], stream.rgb[t - 1], stream.K, rel.astype(np.float32), stream.seed, t)


def check_frame(frame: Frame) -> None:
    """Raise ``ValueError`` unless ``frame`` is what :meth:`TTTEngine.adapt` can use: uint8
    RGB [H, W, 3] (the previous frame of the same shape, or ``None``), intrinsics [3, 3] that
    are finite with positive focal lengths and invertible, and a finite pose [4, 4] exactly
    when there is a previous frame. The frame's geometry is checked here, so that a bad one is
    not blamed on the network."""
    if not isinstance(frame, Frame):  # a plain tuple reads as one field by position
        raise TypeError(f"frame is a {type(frame).__name__}; valid: a Frame (frame_from_stream)")
    where = f"stream {frame.stream_seed} frame {frame.frame}"
    rgb = frame.rgb
    if not (isinstance(rgb, np.ndarray) and rgb.dtype == np.uint8 and rgb.ndim == 3
            and rgb.shape[2] == 3):  # fmt: skip
        raise ValueError(f"{where}: rgb must be a uint8 array [H, W, 3], got {_what(rgb)}")
    check_frame_size(rgb.shape[0], rgb.shape[1], f"{where}: the frame")
    prev = frame.prev_rgb
    if prev is not None and not (
        isinstance(prev, np.ndarray) and prev.dtype == np.uint8 and prev.shape == rgb.shape
    ):
        raise ValueError(f"{where}: prev_rgb must be None or uint8 {rgb.shape}, got {_what(prev)}")
    if not isinstance(frame.K, np.ndarray):
        raise ValueError(f"{where}: K must be a [3, 3] array of intrinsics [px], got "
                         f"{_what(frame.K)}")  # fmt: skip
    if problem := intrinsics_problem(frame.K, rgb.shape[1], rgb.shape[0]):
        raise ValueError(f"{where}: the intrinsics K {problem}")
    T = frame.T_cur_to_prev
    if (T is None) != (prev is None):
        raise ValueError(f"{where}: T_cur_to_prev and prev_rgb are given together or not at all")
    if T is not None and not isinstance(T, np.ndarray):
        raise ValueError(f"{where}: T_cur_to_prev must be a [4, 4] pose array, got {_what(T)}")
    if T is not None and (problem := pose_problem(T)):
        raise ValueError(f"{where}: the pose T_cur_to_prev {problem}")


def _what(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} {list(value.shape)}"
    return type(value).__name__
