"""Recorded streams: SHIFT, KITTI raw and plain-folder readers that return a :class:`Stream`.

Every reader returns the same :class:`~ut3_gym.world.stream.Stream` as
:func:`~ut3_gym.world.stream.make_stream`, fitted to the model's resolution
(:mod:`~ut3_gym.world.recorded.fitting`). Poses are camera-to-world in OpenCV camera axes
(x right, y down, z ahead), expressed relative to the first frame. A frame without ground truth
keeps its image and is marked invalid (``valid`` all False: it earns no depth reward). Missing
frames, mismatched sizes and unreadable files or archives raise :class:`RecordedDataError`
naming the file. Hidden files and macOS/exFAT ``._*`` resource forks are never data
(:func:`~ut3_gym.world.recorded.common.visible`, one rule for every listing).

One module per layout, each a reader and a fixture writer side by side, registered in
:data:`FORMATS` (``path`` is the root a task spec points at; a *sequence* is one stream, and
the stream seed of a recorded task is the sequence's index in sorted order, see
:func:`sequences`): :mod:`~ut3_gym.world.recorded.shift`, :mod:`~ut3_gym.world.recorded.kitti`,
:mod:`~ut3_gym.world.recorded.folder`. A new layout is one module that ends with
``register_format(Format(name, sequences, frame_count, read, write))``, imported below.

Without poses a stream's poses are NaN: the photometric TTT objectives then fall back to
``mae`` (reported by :class:`~ut3_gym.ttt.engine.Adaptation`). Without attributes ``kind`` is
``unknown`` and ``intensity`` NaN.
"""

from __future__ import annotations

from pathlib import Path

from ut3_gym._internal.paths import path_kind, user_path
from ut3_gym.world.recorded import folder, kitti, shift
from ut3_gym.world.recorded.common import (
    FORMATS,
    UNKNOWN_KIND,
    Format,
    RawSequence,
    RecordedDataError,
    RecordedSource,
    check_sequence,
    get_format,
    register_format,
    visible,
)
from ut3_gym.world.recorded.fitting import fit, relative_poses
from ut3_gym.world.recorded.folder import write_folder
from ut3_gym.world.recorded.kitti import KITTI_DEPTH_SCALE, write_kitti
from ut3_gym.world.recorded.shift import SHIFT_DEPTH_SCALE, shift_condition, write_shift


def _root(source: RecordedSource) -> Path:
    root = user_path(source.path, "recorded data root")
    if not root.exists():
        raise RecordedDataError(f"recorded data root {root} does not exist")
    if not root.is_dir():  # every layout is a folder of sequences
        raise RecordedDataError(f"recorded data root {root} is {path_kind(root)}, not a folder")
    return root


def sequences(source: RecordedSource) -> list[str]:
    """The sequence names under ``source.path``, sorted; stream seed i plays sequence i.

    Raises:
        RecordedDataError: when the root does not exist or holds no sequence of its format
            (the message names what was found there instead and what to do).
    """
    return get_format(source.format).sequences(_root(source))


def frame_counts(source: RecordedSource) -> dict[str, int]:
    """Frames per sequence (by name, in :func:`sequences` order), from file names only, by the
    same listing the reader uses."""
    fmt = get_format(source.format)
    root = _root(source)
    return {n: fmt.frame_count(root, n) for n in fmt.sequences(root)}


def read_sequence(
    source: RecordedSource, sequence: str, height: int, width: int, length: int | None = None
) -> RawSequence:
    """Read one sequence at its recorded resolution (first ``length`` frames; ``height`` ×
    ``width`` [px] is the model's resolution, for a format's default intrinsics)."""
    fmt = get_format(source.format)
    raw = fmt.read(_root(source), sequence, length, source, height, width)
    check_sequence(raw, f"{_root(source)} sequence {sequence!r}")
    return raw


__all__ = [
    "FORMATS",
    "KITTI_DEPTH_SCALE",
    "SHIFT_DEPTH_SCALE",
    "UNKNOWN_KIND",
    "Format",
    "RawSequence",
    "RecordedDataError",
    "RecordedSource",
    "fit",
    "folder",
    "frame_counts",
    "get_format",
    "kitti",
    "read_sequence",
    "register_format",
    "relative_poses",
    "sequences",
    "shift",
    "shift_condition",
    "visible",
    "write_folder",
    "write_kitti",
    "write_shift",
]
