"""What every recorded-data format shares: the error type, the raw sequence, the format record
and its registry, the one listing rule, and file access (a folder or a zip archive)."""

from __future__ import annotations

import itertools
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ut3_gym._internal.registry import Registry

MIN_SIDE, MAX_SIDE = 8, 8192
"""[px] Bounds on each side of a recorded frame (checked in the image header, before decoding)."""
MAX_FILE_BYTES = 256 << 20
"""[bytes] Largest single file read from a recorded dataset (a folder's or a zip's member),
checked before it is read: a 16-bit 8192 × 8192 PNG stays below it."""

UNKNOWN_KIND = "unknown"
"""``kind`` of a recorded frame whose conditions are not recorded."""


class RecordedDataError(ValueError):
    """Recorded data is missing, inconsistent or unreadable; the message names the file."""


class RecordedSource(Protocol):
    """Where recorded data lives and how to read it (:class:`ut3_gym.tasks.RecordedSpec`)."""

    @property
    def path(self) -> str: ...
    @property
    def format(self) -> str: ...
    @property
    def depth_scale(self) -> float | None: ...


@dataclass(frozen=True)
class RawSequence:
    """A sequence as read, before fitting to the model's resolution."""

    rgb: list[np.ndarray]
    """T × [H0, W0, 3] uint8."""
    depth: list[np.ndarray | None]
    """T × [H0, W0] float32 [m] (0 where invalid), or ``None`` for a frame without ground
    truth."""
    K: np.ndarray
    """[3, 3] intrinsics [px] at H0 × W0."""
    poses: np.ndarray
    """[T, 4, 4] camera-to-world (OpenCV axes), NaN when unknown."""
    kind: list[str]
    intensity: np.ndarray
    """[T] float32."""
    sparse: bool
    """Depth is a sparse sample (LiDAR): resized by the mean of valid samples."""


@dataclass(frozen=True)
class Format:
    """One recorded-data layout: how to list, count, read and write its sequences."""

    name: str
    """The ``format`` a task file names, e.g. ``kitti``."""
    sequences: Callable[[Path], list[str]]
    """root → sequence names, sorted; raises :class:`RecordedDataError` when there are none,
    naming what was found instead and what to do."""
    frame_count: Callable[[Path, str], int]
    """(root, sequence) → number of frames, from file names only (the reader's listing)."""
    read: Callable[[Path, str, int | None, RecordedSource, int, int], RawSequence]
    """(root, sequence, length, source, height, width) → the first ``length`` frames."""
    write: Callable[..., Path]
    """(stream, root, …) → the folder written: a fixture, or a way to try the reader."""
    scaled_depth: bool = False
    """Whether the reader multiplies stored depth by the task's ``depth_scale`` [m per unit];
    a layout with a fixed unit (KITTI 1/256 m, SHIFT's 24-bit code) refuses a given one."""


FORMATS: Registry[Format] = Registry("recorded format")
"""Recorded formats by name: the one table that task specs, the CLI and the readers consult."""


def register_format(fmt: Format) -> Format:
    """Add ``fmt`` to :data:`FORMATS` (a second format of the same name is an error)."""
    return FORMATS.register(fmt)


def get_format(name: str) -> Format:
    """The registered format ``name``; an unknown one names the valid ones."""
    return FORMATS.lookup(name)


# ---------------------------------------------------------------------------------------------
# The listing rule
# ---------------------------------------------------------------------------------------------


def visible(name: str) -> bool:
    """Whether a relative POSIX name counts as data: no component is hidden (``.DS_Store``,
    macOS/exFAT ``._*`` resource forks) or an archive's ``__MACOSX`` folder."""
    return not any(p.startswith(".") or p == "__MACOSX" for p in name.split("/") if p)


def list_dir(folder: Path, suffix: str = "", dirs: bool = False) -> list[Path]:
    """Visible entries of ``folder`` (files ending in ``suffix``, or folders), sorted by name;
    ``[]`` when ``folder`` is not a folder."""
    if not folder.is_dir():
        return []
    out = [
        p
        for p in folder.iterdir()
        if visible(p.name) and (p.is_dir() if dirs else p.is_file() and p.name.endswith(suffix))
    ]
    return sorted(out)


def check_frame_numbers(numbers: list[int], name_of: Callable[[int], str]) -> None:
    """Frame numbers must advance by one constant step; a gap names the first missing file."""
    if len(numbers) < 2:
        return
    steps = np.diff(numbers)
    step = int(steps.min())
    if step <= 0:
        raise RecordedDataError(f"duplicate frame {name_of(numbers[int(np.argmin(steps)) + 1])}")
    for a, b in itertools.pairwise(numbers):
        if b - a != step:
            raise RecordedDataError(
                f"missing frame {name_of(a + step)} (frames advance by {step} elsewhere)"
            )


FOCAL = (0.01, 1000.0)
"""A focal length's range as a multiple of the image's larger side [px]."""


def intrinsics_problem(K: Any, w: int, h: int) -> str:
    """What is wrong with intrinsics ``K`` [3, 3] [px] of a ``w`` × ``h`` px image ('' when
    nothing): finite (float32 range), focal lengths within :data:`FOCAL`, the principal point
    inside the image, no skew, a pinhole's last row, well-conditioned."""
    if np.asarray(K).dtype.kind not in "iuf":  # complex, object, bool, text
        return f"is of dtype {np.asarray(K).dtype}; valid: real numbers"
    K = np.asarray(K, np.float64)
    problem = ""
    if K.shape != (3, 3) or not (np.isfinite(K).all() and (np.abs(K) < 1e30).all()):
        problem = "is not a finite 3 × 3 matrix (float32 range: |value| < 1e30)"
    elif not all(FOCAL[0] * max(w, h) <= f <= FOCAL[1] * max(w, h) for f in (K[0, 0], K[1, 1])):
        problem = (
            f"has focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g} px; valid: {FOCAL[0]:g} … "
            f"{FOCAL[1]:g} × the image's larger side ({max(w, h)} px), fields of view of "
            "≈ 180° to 0.06°"
        )
    elif not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
        problem = (
            f"puts the principal point at ({K[0, 2]:g}, {K[1, 2]:g}) px, outside the {w}×{h} "
            "px image"
        )
    elif K[0, 1] != 0 or K[1, 0] != 0:
        problem = (
            f"has skew terms K[0,1] = {K[0, 1]:g}, K[1,0] = {K[1, 0]:g}; valid: 0 (the readers "
            "scale fx, fy, cx, cy to the task's frames)"
        )
    elif not np.allclose(K[2], [0, 0, 1]):
        problem = f"has the last row {K[2].tolist()}; valid: 0 0 1 (a pinhole matrix)"
    elif np.linalg.cond(K) > 1e12:
        problem = f"is ill-conditioned (condition number {np.linalg.cond(K):.3g} > 1e12)"
    return problem


def pose_problem(P: Any) -> str:
    """What is wrong with a pose ``P`` [4, 4] ('' when nothing): finite (float32 range), a
    last row 0 0 0 1 and an orthonormal rotation."""
    if np.asarray(P).dtype.kind not in "iuf":
        return f"is of dtype {np.asarray(P).dtype}; valid: real numbers"
    P = np.asarray(P, np.float64)
    if P.shape != (4, 4):
        return f"has shape {list(P.shape)}; valid: [4, 4]"
    R = P[:3, :3]
    if not (np.isfinite(P).all() and (np.abs(P) < 1e30).all()):  # stored as float32
        why = (
            "is not finite within float32 range (|value| < 1e30; a pose is all numbers, "
            "or all NaN when unknown)"
        )
    elif not np.allclose(P[3], [0, 0, 0, 1], atol=1e-6):
        why = "has a last row other than 0 0 0 1"
    elif not np.allclose(R @ R.T, np.eye(3), atol=1e-3):
        why = "has a rotation that is not orthonormal"
    elif np.linalg.det(R) <= 0:
        why = "is a reflection (determinant −1), not a rotation (orthonormal, determinant +1)"
    else:
        why = ""
    return why


def check_sequence(raw: RawSequence, where: str) -> None:
    """Refuse geometry that would reach the network as NaN or crash a solver later: frame sides
    in [:data:`MIN_SIDE`, :data:`MAX_SIDE`] px; intrinsics finite with positive focal lengths,
    the principal point inside the image and an invertible matrix; each pose finite (or wholly
    NaN: unknown) and rigid (orthonormal rotation, last row 0 0 0 1)."""
    if not raw.rgb:
        raise RecordedDataError(f"{where}: the sequence has no frames")
    h, w = raw.rgb[0].shape[:2]
    if not (MIN_SIDE <= h <= MAX_SIDE and MIN_SIDE <= w <= MAX_SIDE):
        raise RecordedDataError(
            f"{where}: frames are {w}×{h} px; each side must lie in {MIN_SIDE} … {MAX_SIDE} px"
        )
    if problem := intrinsics_problem(raw.K, w, h):
        raise RecordedDataError(f"{where}: the intrinsics K {problem}")
    scored = [d for d in raw.depth if d is not None]
    if scored and not any(((d > 1e-3) & (d <= 1e3)).any() for d in scored):
        # Every frame would score as "no ground truth" (the cost-only reward): a mis-scaled
        # dataset would then beat a correct one.
        raise RecordedDataError(
            f"{where}: no depth value of any frame lies in (0.001, 1000] m; check depth_scale "
            "(the factor that turns the stored values into metres)"
        )
    for t, d in enumerate(raw.depth):  # one such frame: its cost-only reward beats a scored one
        if d is None:
            continue
        stored = bool((np.isfinite(d) & (d != 0)).any())
        if stored and not bool(((d > 1e-3) & (d <= 1e3)).any()):
            raise RecordedDataError(
                f"{where}: frame {t}'s depth holds values, none in (0.001, 1000] m (a wrong "
                "sign or scale); valid: depth in metres, 0 or NaN where unknown"
            )
        if bool((d < 0).any()):  # no marker: a wrong sign, which masking would hide
            raise RecordedDataError(
                f"{where}: frame {t}'s depth holds negative values (the least "
                f"{float(np.nanmin(d)):.3g}); valid: depth in metres, 0 or NaN where unknown "
                "(values past 1000 m are left unscored)"
            )
    poses = np.asarray(raw.poses, np.float64)
    for t, P in enumerate(poses):
        if np.isnan(P).all():
            continue
        if why := pose_problem(P):
            raise RecordedDataError(f"{where}: the pose of frame {t} {why}")


def no_sequences(fmt: str, root: Path, found: str, todo: str) -> RecordedDataError:
    """The error for a root without sequences: what was ``found`` there and what to do."""
    return RecordedDataError(f"no {fmt} sequences under {root}: found {found}; {todo}")


_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}")
"""One plain path component a writer may name (a date, a sequence): no ``/``, no ``..``."""


def check_export(stream: Any, outputs: list[Path], what: str, **parts: str) -> None:
    """Refuse what a format's writer cannot write safely, before it writes: no stream (its
    frames, depth, validity, poses and K); a name ``parts`` value that is not one plain path
    component (``date="../../esc"`` had written outside the root); an output that exists (a
    writer never replaces a file: a user's ``poses.txt`` had been, and an earlier recording
    is moved away or written elsewhere)."""
    if not all(hasattr(stream, a) for a in ("rgb", "depth", "valid", "poses", "K", "kind")):
        raise TypeError(f"{what}: stream is a {type(stream).__name__}; valid: a Stream")
    for name, value in parts.items():
        if not (isinstance(value, str) and _PART.fullmatch(value) and ".." not in value):
            raise ValueError(
                f"{what}: {name} = {value!r}; valid: one plain name ({_PART.pattern}, no '..')"
            )
    if clash := [p for p in outputs if os.path.lexists(p)]:
        raise FileExistsError(
            f"{what}: {clash[0]} exists and a writer never replaces a file; give a new or "
            "empty folder"
        )
