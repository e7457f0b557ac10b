"""Reading a recorded dataset's files, every size checked before the bytes: the listing rule
(:class:`Files`: a folder or a zip archive), regular files of at most
:data:`~ut3_gym.world.recorded.common.MAX_FILE_BYTES`, images whose header is checked before
decoding, ``.npy`` depth whose header is checked before loading, text matrices."""

from __future__ import annotations

import os
import re
import stat
import struct
import zipfile
from collections.abc import Iterable
from pathlib import Path
from tokenize import TokenError

import cv2
import numpy as np

from ut3_gym._internal.files import ZIP_READ_ERRORS
from ut3_gym.world.recorded.common import (
    MAX_FILE_BYTES,
    MAX_SIDE,
    MIN_SIDE,
    RecordedDataError,
    visible,
)

MAX_LISTED = 1_000_000
"""Most files a recorded folder's listing visits before it refuses the folder (a root such as
``/usr`` instead of a dataset's; listing costs ≈ 6 µs a file)."""


def fingerprint(root: Path) -> list[tuple[str, int, int]]:
    """(relative name, size [bytes], modification time [ns]) of every visible file under
    ``root``, sorted: what a recorded dataset's tables and cached streams are keyed by, so an
    edit anywhere in the tree (``depth/000001.npy``, ``K.txt``) is seen."""
    out = []
    for name in _walk(root):
        try:
            st = (root / name).stat()
        except OSError:
            continue
        out.append((name, st.st_size, st.st_mtime_ns))
    return out


def _walk(root: Path) -> list[str]:
    """Relative POSIX names of the visible files under ``root``, sorted; hidden folders are
    not entered; a symbolic link to a folder is followed once, as the readers follow it (a
    dataset of linked sequences had kept its fingerprint through an edit of every depth map:
    its tables were replayed stale), a link back into a folder above it not at all."""
    names: list[str] = []
    todo = [""]
    seen = {os.path.realpath(root)}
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
            if e.is_dir():
                real = os.path.realpath(e.path)
                if real not in seen:  # a loop, or one folder linked twice: listed once
                    seen.add(real)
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
            check_regular(path, bounded=False)  # a FIFO would block, /dev/zero never end
            try:
                self._zip = zipfile.ZipFile(path)
            except ZIP_READ_ERRORS as err:
                raise RecordedDataError(f"cannot open archive {path}: {err}") from err
            names: Iterable[str] = (n for n in self._zip.namelist() if not n.endswith("/"))
            self._names = sorted(n for n in names if visible(n))
        else:  # listed afresh: a file added in a subfolder leaves the root's time as it was
            self._names = _walk(path)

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
        except ZIP_READ_ERRORS as err:
            raise RecordedDataError(f"cannot read {self.where(name)}: {err}") from err


def _too_big(where: str, size: int) -> str:
    return f"{where} is {size} bytes; a recorded file may hold at most {MAX_FILE_BYTES} bytes"


def check_regular(path: Path, bounded: bool = True) -> int:
    """The size [bytes] of ``path``, a regular file (or a link to one), with ``bounded`` of at
    most :data:`MAX_FILE_BYTES` (an archive is not: its members are); a FIFO, device, folder,
    missing or unreadable file is a :class:`RecordedDataError` naming it."""
    try:
        st = path.stat()
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err
    if not stat.S_ISREG(st.st_mode):
        raise RecordedDataError(f"{path} is not a regular file")
    if bounded and st.st_size > MAX_FILE_BYTES:
        raise RecordedDataError(_too_big(str(path), st.st_size))
    return st.st_size


def read_bytes(path: Path) -> bytes:
    """The bytes of ``path`` (at most :data:`MAX_FILE_BYTES`); an unreadable file is a
    :class:`RecordedDataError`."""
    check_regular(path)
    try:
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
    """The UTF-8 text of ``path`` (a regular file of at most :data:`MAX_FILE_BYTES`); an
    unreadable one is a :class:`RecordedDataError` naming it."""
    try:
        return read_bytes(path).decode("utf-8")
    except UnicodeDecodeError as err:
        raise RecordedDataError(f"{path} is not UTF-8 text (byte {err.start})") from err


def read_npy(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A [H, W] float32 depth array from a ``.npy`` file whose header declares ``shape`` and a
    numeric dtype, checked before the array is read (a small file may declare 10⁵ × 10⁵)."""
    import io

    data = read_bytes(path)
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            declared, _, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            declared, _, dtype = np.lib.format.read_array_header_2_0(f)
    except (ValueError, OSError, SyntaxError, TokenError, RecursionError) as err:
        # numpy parses the header's text with tokenize and ast: each refusal is a bad header
        raise RecordedDataError(f"cannot read {path}: {err}") from err
    if len(declared) == 2 and dtype.kind in "fiu" and tuple(declared) != tuple(shape):
        raise RecordedDataError(
            f"{path} is {declared[1]}×{declared[0]} px; its frame is {shape[1]}×{shape[0]} px"
        )
    if tuple(declared) != tuple(shape) or dtype.kind not in "fiu":
        raise RecordedDataError(
            f"{path} declares a {dtype} array of shape {tuple(declared)}; expected a numeric "
            f"[H, W] = {tuple(shape)} like its frame"
        )
    try:
        with np.errstate(over="ignore"):  # past float32 range: inf, which is invalid depth
            return np.load(io.BytesIO(data), allow_pickle=False).astype(np.float32)
    except (OSError, ValueError) as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err


def decode(data: bytes, where: str, flags: int, png: bool = False) -> np.ndarray:
    """A PNG or JPEG image decoded by OpenCV (``flags``: ``cv2.IMREAD_*``), after its header's
    size is checked against [:data:`MIN_SIDE`, :data:`MAX_SIDE`] px: a small file that declares
    a huge image is refused before any memory is spent on it. ``png``: only a PNG (depth: a
    JPEG's lossy code would decode to wrong metres)."""
    size = image_size(data)
    if size is None:
        raise RecordedDataError(f"{where} is not a PNG or JPEG image")
    if png and data[:8] != _PNG:
        raise RecordedDataError(f"{where} is a JPEG; depth must be a lossless PNG")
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


MAX_SEQUENCE_BYTES = 4 << 30
"""[bytes] Most a sequence may hold in memory as read: frames × H × W × :data:`BYTES_PER_PIXEL`
(RGB and float32 depth). 9 frames of 8192 × 8192 are past it; 100 frames of 1242 × 375
(KITTI) are 330 MB, 500 of SHIFT's 1280 × 800 3.6 GB."""
BYTES_PER_PIXEL = 3 + 4
"""[bytes] What one pixel of a read sequence holds: uint8 RGB and float32 depth."""


def append_frame(rgb: list[np.ndarray], data: bytes, where: str) -> np.ndarray:
    """Decode one RGB frame, check it against the sequence's first and the sequence's memory
    bound (:data:`MAX_SEQUENCE_BYTES`, frames and their depth), append and return it."""
    size = image_size(data)
    w, h = size or (0, 0)  # sides out of range: decode names them
    sides_ok = min(w, h) >= MIN_SIDE and max(w, h) <= MAX_SIDE
    if sides_ok and (len(rgb) + 1) * w * h * BYTES_PER_PIXEL > MAX_SEQUENCE_BYTES:
        raise RecordedDataError(
            f"{where}: {len(rgb) + 1} frames of {w}×{h} px exceed "
            f"{MAX_SEQUENCE_BYTES} bytes of decoded frames and depth; set a shorter length"
        )
    img = read_rgb(data, where)
    if rgb:
        check_size(img, rgb[0].shape[:2], where)
    rgb.append(img)
    return img


def read_depth_png16(path: Path, shape: tuple[int, int], scale: float) -> np.ndarray:
    """[H, W] float32 depth [m] = a 16-bit single-channel PNG's values × ``scale``."""
    raw = decode(read_bytes(path), str(path), cv2.IMREAD_UNCHANGED, png=True)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise RecordedDataError(f"{path} is not a 16-bit single-channel depth PNG")
    check_size(raw, shape, str(path))
    return (raw.astype(np.float64) * scale).astype(np.float32)


_DECIMAL = re.compile(r"[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf|nan)", re.IGNORECASE)
"""A number as a text file writes one (Python's ``float`` also takes ``1_29.9``, ``infinity``)."""


def numbers(text: str, where: str) -> np.ndarray:
    """The whitespace-separated decimal numbers of ``text`` as float64; anything else is a
    :class:`RecordedDataError` naming ``where`` and the token."""
    tokens = text.split()
    bad = next((t for t in tokens if not _DECIMAL.fullmatch(t)), None)
    if bad is not None:
        raise RecordedDataError(f"{where}: {bad[:40]!r} is no decimal number")
    return np.array([float(t) for t in tokens], np.float64)


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix of ``shape`` from a text file."""
    tokens = read_text(path).split()
    if len(tokens) != shape[0] * shape[1]:
        raise RecordedDataError(f"{path} holds {len(tokens)} numbers, expected {shape}")
    values = numbers(" ".join(tokens), f"cannot read {path}")
    if values.size != shape[0] * shape[1]:
        raise RecordedDataError(f"{path} holds {values.size} numbers, expected {shape}")
    return values.reshape(shape)


"""[px] The smallest and largest recorded frame side read (smaller ones cannot be cropped to the
model's aspect; larger ones are no camera this benchmark models)."""
