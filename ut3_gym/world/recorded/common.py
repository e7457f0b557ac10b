"""What every recorded-data format shares: the error type, the raw sequence, the format record
and its registry, the one listing rule, and file access (a folder or a zip archive)."""

from __future__ import annotations

import itertools
import os
import struct
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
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
    def depth_scale(self) -> float: ...


@dataclass(frozen=True)
class RawSequence:
    """A sequence as read, before fitting to the model's resolution."""

    rgb: list[np.ndarray]
    """T × [H0, W0, 3] uint8."""
    depth: list[np.ndarray | None]
    """T × [H0, W0] float [m] (0 where invalid), or ``None`` for a frame without ground truth."""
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


_LISTINGS: dict[tuple[str, int], list[str]] = {}
"""Recursive listings of folders by (path, modification time)."""


MAX_LISTED = 1_000_000
"""Most files a recorded folder's listing visits before it refuses the folder (a root such as
``/usr`` instead of a dataset's; listing costs ≈ 6 µs a file)."""


def _walk(root: Path) -> list[str]:
    """Relative POSIX names of the visible files under ``root``, sorted; hidden folders are
    not entered, symbolic links to folders not followed."""
    names: list[str] = []
    todo = [""]
    while todo:
        prefix = todo.pop()
        try:
            with os.scandir(root / prefix if prefix else root) as it:
                entries = list(it)
        except OSError:
            continue  # an unreadable folder holds no frames
        for e in entries:
            if not visible(e.name):
                continue
            if e.is_dir(follow_symlinks=False):
                todo.append(prefix + e.name + "/")
            elif e.is_file():  # regular files (or links to them): never a FIFO or a device
                names.append(prefix + e.name)
        if len(names) > MAX_LISTED:
            raise RecordedDataError(
                f"{root} holds more than {MAX_LISTED} files; point the task's path at the "
                "dataset's own folder"
            )
    return sorted(names)


class Files:
    """Visible files under a folder or inside a zip archive, addressed by relative POSIX names."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._zip: zipfile.ZipFile | None = None
        if path.suffix == ".zip":
            try:
                self._zip = zipfile.ZipFile(path)
            except (OSError, zipfile.BadZipFile) as err:
                raise RecordedDataError(f"cannot open archive {path}: {err}") from err
            names: Iterable[str] = (n for n in self._zip.namelist() if not n.endswith("/"))
            self._names = sorted(n for n in names if visible(n))
        else:
            # Listing a large unpacked dataset takes a while: once per folder state.
            key = (str(path), path.stat().st_mtime_ns)
            if key not in _LISTINGS:
                _LISTINGS[key] = _walk(path)
            self._names = _LISTINGS[key]

    @property
    def archive(self) -> bool:
        """Whether the files are inside a zip archive."""
        return self._zip is not None

    def names(self) -> list[str]:
        """Relative names of the visible files, sorted."""
        return self._names

    def where(self, name: str) -> str:
        """How a message names file ``name``."""
        return f"{self.path}:{name}" if self._zip is not None else str(self.path / name)

    def read(self, name: str) -> bytes:
        """The bytes of file ``name`` (at most :data:`MAX_FILE_BYTES`, checked before reading:
        a zip member's declared size, which reading enforces)."""
        try:
            if self._zip is not None:
                size = self._zip.getinfo(name).file_size
                if size > MAX_FILE_BYTES:
                    raise RecordedDataError(_too_big(self.where(name), size))
                return self._zip.read(name)
            return read_bytes(self.path / name)
        except (OSError, KeyError, zipfile.BadZipFile, RuntimeError) as err:
            raise RecordedDataError(f"cannot read {self.where(name)}: {err}") from err


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def _too_big(where: str, size: int) -> str:
    return f"{where} is {size} bytes; a recorded file may hold at most {MAX_FILE_BYTES} bytes"


def read_bytes(path: Path) -> bytes:
    """The bytes of ``path`` (at most :data:`MAX_FILE_BYTES`); an unreadable file is a
    :class:`RecordedDataError`."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise RecordedDataError(_too_big(str(path), size))
        return path.read_bytes()
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err


_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""JPEG start-of-frame markers (the ones that carry the image size)."""


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) [px] from a PNG or JPEG header, without decoding; ``None`` for any other
    bytes (not an image these formats accept)."""
    if data[:8] == _PNG and data[12:16] == b"IHDR" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in _JPEG_SOF:
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(w), int(h)
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        i += 2 + struct.unpack(">H", data[i + 2 : i + 4])[0]
    return None


def read_text(path: Path) -> str:
    """The text of ``path``; an unreadable file is a :class:`RecordedDataError`."""
    try:
        return path.read_text()
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err


def decode(data: bytes, where: str, flags: int) -> np.ndarray:
    """A PNG or JPEG image decoded by OpenCV (``flags``: ``cv2.IMREAD_*``), after its header's
    size is checked against [:data:`MIN_SIDE`, :data:`MAX_SIDE`] px: a small file that declares
    a huge image is refused before any memory is spent on it."""
    size = image_size(data)
    if size is None:
        raise RecordedDataError(f"{where} is not a PNG or JPEG image")
    w, h = size
    if not (MIN_SIDE <= h <= MAX_SIDE and MIN_SIDE <= w <= MAX_SIDE):
        raise RecordedDataError(
            f"{where} is {w}×{h} px; each side must lie in {MIN_SIDE} … {MAX_SIDE} px"
        )
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise RecordedDataError(f"{where} is not a readable image")
    return img


def read_rgb(data: bytes, where: str) -> np.ndarray:
    """[H, W, 3] uint8 RGB from an encoded image."""
    img = decode(data, where, cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[..., ::-1])


def check_size(img: np.ndarray, shape: tuple[int, int], where: str) -> None:
    """``img`` must be ``shape`` (H, W) [px], the sequence's first frame's size."""
    if img.shape[:2] != shape:
        raise RecordedDataError(
            f"{where} is {img.shape[1]}×{img.shape[0]} px; the sequence's first frame is "
            f"{shape[1]}×{shape[0]} px"
        )


def append_frame(rgb: list[np.ndarray], data: bytes, where: str) -> np.ndarray:
    """Decode one RGB frame, check it against the sequence's first, append and return it."""
    img = read_rgb(data, where)
    if rgb:
        check_size(img, rgb[0].shape[:2], where)
    rgb.append(img)
    return img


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


def read_depth_png16(path: Path, shape: tuple[int, int], scale: float) -> np.ndarray:
    """[H, W] float64 depth [m] = a 16-bit single-channel PNG's values × ``scale``."""
    raw = decode(read_bytes(path), str(path), cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise RecordedDataError(f"{path} is not a 16-bit single-channel depth PNG")
    check_size(raw, shape, str(path))
    return raw.astype(np.float64) * scale


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix of ``shape`` from a text file."""
    try:
        values = np.array([float(v) for v in path.read_text().split()], np.float64)
    except (OSError, ValueError) as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err
    if values.size != shape[0] * shape[1]:
        raise RecordedDataError(f"{path} holds {values.size} numbers, expected {shape}")
    return values.reshape(shape)


"""[px] The smallest and largest recorded frame side read (smaller ones cannot be cropped to the
model's aspect; larger ones are no camera this benchmark models)."""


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
    K = np.asarray(raw.K, np.float64)
    problem = ""
    if K.shape != (3, 3) or not (np.isfinite(K).all() and (np.abs(K) < 1e30).all()):
        problem = "is not a finite 3 × 3 matrix (float32 range: |value| < 1e30)"
    elif not (K[0, 0] > 0 and K[1, 1] > 0):
        problem = f"has focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g}; both must be > 0 px"
    elif not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
        problem = (
            f"puts the principal point at ({K[0, 2]:g}, {K[1, 2]:g}) px, outside the {w}×{h} "
            "px image"
        )
    elif not np.allclose(K[2], [0, 0, 1]) or np.linalg.cond(K) > 1e12:
        problem = "is not an invertible pinhole matrix (its last row must be 0 0 1)"
    if problem:
        raise RecordedDataError(f"{where}: the intrinsics K {problem}")
    scored = [d for d in raw.depth if d is not None]
    if scored and not any(((d > 1e-3) & (d <= 1e3)).any() for d in scored):
        # Every frame would score as "no ground truth" (the cost-only reward): a mis-scaled
        # dataset would then beat a correct one.
        raise RecordedDataError(
            f"{where}: no depth value of any frame lies in (0.001, 1000] m; check depth_scale "
            "(the factor that turns the stored values into metres)"
        )
    poses = np.asarray(raw.poses, np.float64)
    for t, P in enumerate(poses):
        if np.isnan(P).all():
            continue
        R = P[:3, :3]
        if not np.isfinite(P).all():
            why = "is not finite (a pose is all numbers, or all NaN when unknown)"
        elif not np.allclose(P[3], [0, 0, 0, 1], atol=1e-6):
            why = "has a last row other than 0 0 0 1"
        elif not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
            why = "has a rotation that is not orthonormal"
        else:
            continue
        raise RecordedDataError(f"{where}: the pose of frame {t} {why}")


def no_sequences(fmt: str, root: Path, found: str, todo: str) -> RecordedDataError:
    """The error for a root without sequences: what was ``found`` there and what to do."""
    return RecordedDataError(f"no {fmt} sequences under {root}: found {found}; {todo}")
