"""Recorded streams: SHIFT, KITTI raw and plain-folder readers that return a :class:`Stream`.

Every reader returns the same :class:`~ut3_gym.world.stream.Stream` as
:func:`~ut3_gym.world.stream.make_stream`, fitted to the model's resolution: a centred crop to
the target aspect ratio, then a resize (RGB: area averaging; dense depth: nearest neighbour;
sparse depth such as KITTI's projected LiDAR: the mean of the valid samples in each target
pixel), with the intrinsics shifted by the crop and scaled by the resize. Poses are
camera-to-world in OpenCV camera axes (x right, y down, z ahead), expressed relative to the
first frame. A frame without ground truth keeps its image and is marked invalid (``valid`` all
False: it earns no depth reward). Missing frames, mismatched sizes and unreadable files or
archives raise :class:`RecordedDataError` naming the file.

Layouts (``path`` is the root a task spec points at; a *sequence* is one stream, and the stream
seed of a recorded task is the sequence's index in sorted order, see :func:`sequences`):

``shift``
    SHIFT's discrete layout, front camera: ``<seq>/<frame:08d>_img_front.jpg`` and
    ``<seq>/<frame:08d>_depth_front.png``, read from ``img.zip`` / ``depth.zip`` or unpacked
    ``img/`` / ``depth/`` folders under ``path`` (or both kinds of file side by side under
    ``path`` itself). Depth [m] = 1000·(R + 256·G + 65536·B) / 2²⁴ (24-bit, RGB order).
    Intrinsics f = 640, c = (640, 400) at 1280 × 800 (scaled to the actual size) unless a
    Scalabel label file (``det_2d.json`` or any ``*.json`` with a ``frames`` list) gives
    ``intrinsics``; that file's ``extrinsics`` become the poses: ``location`` [m] is the camera's
    position and ``rotation`` [°] its orientation (Euler ``xyz``: R = Rz·Ry·Rx), both in CARLA's
    left-handed world (x ahead, y right, z up; SHIFT's labels carry e.g. ``rotation``
    ``[0.1, -0.1, 180.0]`` and a ``location`` z of 1.5 m, the camera height). Its
    ``attributes`` (``weather_*``, ``timeofday_*``) become the per-frame ``kind`` and
    ``intensity`` (:func:`shift_condition`).
``kitti``
    KITTI raw (``path``: the dataset root, a date folder or one drive folder):
    ``<date>/<date>_drive_<n>_sync/image_02/data/%010d.png``, ground truth
    ``<drive>_sync/proj_depth/groundtruth/image_02/%010d.png`` — in the raw drive folder or in
    the annotated-depth download's ``train/`` or ``val/<drive>_sync`` next to the dates —
    (uint16 / 256 [m], 0 invalid;
    KITTI's annotated depth skips the first and last frames of a drive, which become invalid
    frames), intrinsics ``P_rect_02`` from ``<date>/calib_cam_to_cam.txt``, ego-motion from the
    OXTS packets ``<drive>_sync/oxts/data/%010d.txt`` (Mercator projection, R = Rz(yaw)·
    Ry(pitch)·Rx(roll)) through ``calib_imu_to_velo.txt``, ``calib_velo_to_cam.txt``,
    ``R_rect_00`` and the camera-2 offset of ``P_rect_02``.
``folder``
    ``<seq>/rgb/*.png`` (sorted by name), ``<seq>/depth/<stem>.npy`` (float [m]) or
    ``<stem>.png`` (16-bit, times the stated ``depth_scale`` [m per unit]), optional
    ``<seq>/poses.txt`` (one camera-to-world pose per frame: 12 numbers of a 3 × 4 matrix, or
    16 of a 4 × 4, row-major) and ``<seq>/K.txt`` (3 × 3 [px]; default: the benchmark's
    normalized intrinsics). ``path`` may itself be one sequence (it holds ``rgb/``).

Without poses a stream's poses are NaN: the photometric TTT objectives then fall back to
``mae`` (reported by :class:`~ut3_gym.ttt.Adaptation`). Without attributes ``kind`` is
``unknown`` and ``intensity`` NaN.

:func:`write_shift`, :func:`write_kitti` and :func:`write_folder` write a stream in each layout
(the tests round-trip rendered streams through them; they are also a way to try a reader).
"""

from __future__ import annotations

import itertools
import json
import math
import re
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ut3_gym.tasks import RECORDED_FORMATS, RecordedSpec
from ut3_gym.world.render import MAX_DEPTH

FORMATS = RECORDED_FORMATS
"""Layouts :func:`read_sequence` understands."""
UNKNOWN_KIND = "unknown"
"""``kind`` of a recorded frame whose conditions are not recorded."""
SHIFT_DEPTH_SCALE = 1000.0 / 2**24
"""[m per unit] SHIFT's 24-bit depth quantum."""
KITTI_DEPTH_SCALE = 1.0 / 256.0
"""[m per unit] KITTI's uint16 depth quantum."""
SHIFT_K = np.array([[640.0, 0.0, 640.0], [0.0, 640.0, 400.0], [0.0, 0.0, 1.0]])
"""SHIFT's front-camera intrinsics [px] at 1280 × 800."""
SHIFT_SIZE = (800, 1280)
"""(H, W) [px] of SHIFT's frames."""
_CARLA_TO_CV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Maps CARLA camera axes (x ahead, y right, z up) to OpenCV's (x right, y down, z ahead).
CARLA's frames are left-handed, so this is a reflection (det −1)."""
_CARLA_WORLD_FLIP = np.diag([1.0, -1.0, 1.0])
"""Flips CARLA's left-handed world into a right-handed one (y → −y)."""
_VELO_TO_CV = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""KITTI's LiDAR/IMU axes (x ahead, y left, z up) to OpenCV camera axes (a rotation)."""
_EARTH_RADIUS = 6378137.0
"""[m] The WGS84 equatorial radius KITTI's devkit uses for its Mercator projection."""


class RecordedDataError(ValueError):
    """Recorded data is missing, inconsistent or unreadable; the message names the file."""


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


# ---------------------------------------------------------------------------------------------
# File access: a folder or a zip archive
# ---------------------------------------------------------------------------------------------


_LISTINGS: dict[tuple[str, int], list[str]] = {}
"""Recursive listings of folders by (path, modification time)."""
_LABELS: dict[tuple[str, int], dict[tuple[str, str], dict] | None] = {}
"""Parsed Scalabel label files by (path, modification time); ``None``: not a label file."""


class _Files:
    """Files under a folder or inside a zip archive, addressed by relative POSIX names."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._zip: zipfile.ZipFile | None = None
        if path.suffix == ".zip":
            try:
                self._zip = zipfile.ZipFile(path)
            except (OSError, zipfile.BadZipFile) as err:
                raise RecordedDataError(f"cannot open archive {path}: {err}") from err
            self._names = sorted(n for n in self._zip.namelist() if not n.endswith("/"))
        else:
            # Listing a large unpacked dataset takes seconds: once per folder state.
            key = (str(path), path.stat().st_mtime_ns)
            if key not in _LISTINGS:
                _LISTINGS[key] = sorted(
                    p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()
                )
            self._names = _LISTINGS[key]

    def names(self) -> list[str]:
        return self._names

    def where(self, name: str) -> str:
        return f"{self.path}:{name}" if self._zip is not None else str(self.path / name)

    def read(self, name: str) -> bytes:
        try:
            if self._zip is not None:
                return self._zip.read(name)
            return (self.path / name).read_bytes()
        except (OSError, KeyError, zipfile.BadZipFile, RuntimeError) as err:
            raise RecordedDataError(f"cannot read {self.where(name)}: {err}") from err


def _decode(data: bytes, where: str, flags: int) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise RecordedDataError(f"{where} is not a readable image")
    return img


def _read_rgb(data: bytes, where: str) -> np.ndarray:
    img = _decode(data, where, cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[..., ::-1])


def _check_frame_numbers(numbers: list[int], name_of: Callable[[int], str]) -> None:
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


def _append_frame(rgb: list[np.ndarray], data: bytes, where: str) -> np.ndarray:
    """Decode one RGB frame, check it against the sequence's first, append and return it."""
    img = _read_rgb(data, where)
    if rgb:
        _check_size(img, rgb[0].shape[:2], where)
    rgb.append(img)
    return img


def _check_size(img: np.ndarray, shape: tuple[int, int], where: str) -> None:
    if img.shape[:2] != shape:
        raise RecordedDataError(
            f"{where} is {img.shape[1]}×{img.shape[0]} px; the sequence's first frame is "
            f"{shape[1]}×{shape[0]} px"
        )


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """[T, 4, 4] camera-to-world poses re-expressed in the first camera's frame, float32 (small
    coordinates keep float32 precise); all NaN when any pose is unknown."""
    if not np.isfinite(poses).all():
        return np.full(poses.shape, np.nan, np.float32)
    return (np.linalg.inv(poses[0]) @ poses).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# SHIFT
# ---------------------------------------------------------------------------------------------

_SHIFT_IMG = re.compile(r"^(?:.*/)?(?P<seq>[^/]+)/(?P<frame>\d{8})_img_front\.jpg$")
_SHIFT_DEPTH = re.compile(r"^(?:.*/)?(?P<seq>[^/]+)/(?P<frame>\d{8})_depth_front\.png$")


def shift_condition(attributes: dict[str, str] | None) -> tuple[str, float]:
    """SHIFT frame attributes → (``kind``, ``intensity``).

    Fog and rain (from ``weather_fine``, else ``weather_coarse``) take precedence over time of
    day: ``small``/``light`` → 1/3, ``mid``/``moderate`` → 2/3, ``heavy`` → 1 (a bare
    ``foggy``/``rainy`` → 2/3). ``night`` → night at 1, ``dawn/dusk`` → night at 0.5; anything
    else is clear at 0. No attributes → (``unknown``, NaN).
    """
    if not attributes:
        return UNKNOWN_KIND, float("nan")
    weather = str(attributes.get("weather_fine") or attributes.get("weather_coarse") or "")
    weather = weather.lower()
    tod = str(attributes.get("timeofday_fine") or attributes.get("timeofday_coarse") or "")
    tod = tod.lower()
    for kind in ("fog", "rain"):
        if kind in weather:
            if "heavy" in weather:
                return kind, 1.0
            if "small" in weather or "light" in weather:
                return kind, 1.0 / 3.0
            return kind, 2.0 / 3.0
    if "night" in tod:
        return "night", 1.0
    if "dawn" in tod or "dusk" in tod:
        return "night", 0.5
    return "clear", 0.0


def _euler_xyz(angles: np.ndarray) -> np.ndarray:
    """R = Rz(c)·Ry(b)·Rx(a) for extrinsic x-y-z Euler angles (a, b, c) [rad]."""
    a, b, c = (float(v) for v in angles)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _euler_of(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_euler_xyz` (away from gimbal lock)."""
    b = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    a = math.atan2(float(R[2, 1]), float(R[2, 2]))
    c = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return np.array([a, b, c])


def _shift_pose(location: list[float], rotation_deg: list[float]) -> np.ndarray:
    """SHIFT extrinsics → [4, 4] camera-to-world in OpenCV camera axes and a right-handed world.

    A point in OpenCV camera axes goes to CARLA camera axes (``_CARLA_TO_CV.T``), to CARLA's
    world (R, location), then to a right-handed world (``_CARLA_WORLD_FLIP``); the two
    reflections cancel, so the result is a proper rotation.
    """
    R = _euler_xyz(np.deg2rad(np.asarray(rotation_deg, np.float64)))
    pose = np.eye(4)
    pose[:3, :3] = _CARLA_WORLD_FLIP @ R @ _CARLA_TO_CV.T
    pose[:3, 3] = _CARLA_WORLD_FLIP @ np.asarray(location, np.float64)
    return pose


def _shift_labels(root: Path) -> dict[tuple[str, str], dict]:
    """(videoName, frame number) → Scalabel frame dict, from the first label file found."""
    candidates = [root / "det_2d.json", *sorted(root.glob("*.json"))]
    for path in candidates:
        if not path.is_file():
            continue
        key = (str(path), path.stat().st_mtime_ns)
        if key not in _LABELS:  # SHIFT's label files reach hundreds of MB: parse each once
            try:
                data = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as err:
                raise RecordedDataError(f"cannot read label file {path}: {err}") from err
            frames = data.get("frames") if isinstance(data, dict) else None
            out = None
            if isinstance(frames, list):
                out = {}
                for f in frames:
                    m = re.match(r"(\d{8})", str(f.get("name", "")))
                    if m and "videoName" in f:
                        out[(str(f["videoName"]), m.group(1))] = f
            _LABELS[key] = out
        labels = _LABELS[key]
        if labels is not None:
            return labels
    return {}


def _shift_sources(root: Path) -> tuple[_Files, _Files]:
    def pick(name: str) -> _Files:
        if (root / f"{name}.zip").exists():
            return _Files(root / f"{name}.zip")
        if (root / name).is_dir():
            return _Files(root / name)
        return _Files(root)

    if not root.is_dir():
        raise RecordedDataError(f"SHIFT root {root} is not a folder")
    return pick("img"), pick("depth")


def _shift_index(files: _Files, pattern: re.Pattern[str]) -> dict[str, dict[str, str]]:
    """seq → frame number (8 digits) → file name."""
    out: dict[str, dict[str, str]] = {}
    for name in files.names():
        m = pattern.match(name)
        if m:
            out.setdefault(m.group("seq"), {})[m.group("frame")] = name
    return out


def _read_shift(root: Path, sequence: str, length: int | None) -> RawSequence:
    img_files, depth_files = _shift_sources(root)
    images = _shift_index(img_files, _SHIFT_IMG).get(sequence)
    if not images:
        raise RecordedDataError(f"no frames <{sequence}>/*_img_front.jpg in {img_files.path}")
    depths = _shift_index(depth_files, _SHIFT_DEPTH).get(sequence, {})
    labels = _shift_labels(root)
    numbers = sorted(images, key=int)
    _check_frame_numbers(
        [int(n) for n in numbers],
        lambda n: img_files.where(f"{sequence}/{n:08d}_img_front.jpg"),
    )
    numbers = numbers[:length] if length is not None else numbers
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    kinds: list[str] = []
    intensity: list[float] = []
    poses: list[np.ndarray] = []
    K = None
    for n in numbers:
        img = _append_frame(rgb, img_files.read(images[n]), img_files.where(images[n]))
        d = None
        if n in depths:
            dwhere = depth_files.where(depths[n])
            enc = _decode(depth_files.read(depths[n]), dwhere, cv2.IMREAD_UNCHANGED)
            if enc.ndim != 3 or enc.shape[2] < 3 or enc.dtype != np.uint8:
                raise RecordedDataError(f"{dwhere} is not a 24-bit RGB depth PNG")
            _check_size(enc, img.shape[:2], dwhere)
            r, g, b = (enc[..., 2].astype(np.float64), enc[..., 1], enc[..., 0])
            d = (r + 256.0 * g + 65536.0 * b.astype(np.float64)) * SHIFT_DEPTH_SCALE
        depth.append(d)
        label = labels.get((sequence, n), {})
        kind, s = shift_condition(label.get("attributes"))
        kinds.append(kind)
        intensity.append(s)
        ext = label.get("extrinsics")
        if ext and "location" in ext and "rotation" in ext:
            poses.append(_shift_pose(ext["location"], ext["rotation"]))
        else:
            poses.append(np.full((4, 4), np.nan))
        if K is None:
            intr = label.get("intrinsics")
            if intr and "focal" in intr and "center" in intr:
                (fx, fy), (cx, cy) = intr["focal"], intr["center"]
                K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], np.float64)
            else:
                h, w = img.shape[:2]
                K = SHIFT_K * np.array([[w / SHIFT_SIZE[1]], [h / SHIFT_SIZE[0]], [1.0]])
    assert K is not None
    return RawSequence(
        rgb, depth, K, np.stack(poses), kinds, np.array(intensity, np.float32), sparse=False
    )


def _encode_shift_depth(depth: np.ndarray) -> np.ndarray:
    v = np.clip(np.round(depth / SHIFT_DEPTH_SCALE), 0, 2**24 - 1).astype(np.int64)
    rgb = np.stack([v & 255, (v >> 8) & 255, (v >> 16) & 255], axis=-1).astype(np.uint8)
    return np.ascontiguousarray(rgb[..., ::-1])  # RGB order in the file; OpenCV writes BGR


# ---------------------------------------------------------------------------------------------
# KITTI raw
# ---------------------------------------------------------------------------------------------


def _read_calib(path: Path) -> dict[str, np.ndarray]:
    """``key: numbers`` lines of a KITTI calibration file (non-numeric lines are skipped)."""
    if not path.is_file():
        raise RecordedDataError(f"missing calibration file {path}")
    out = {}
    try:
        for line in path.read_text().splitlines():
            key, _, value = line.partition(":")
            try:
                out[key.strip()] = np.array([float(v) for v in value.split()], np.float64)
            except ValueError:
                continue
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err
    return out


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = t.reshape(3)
    return T


def _calib_value(calib: dict[str, np.ndarray], key: str, size: int, path: Path) -> np.ndarray:
    v = calib.get(key)
    if v is None or v.size != size:
        raise RecordedDataError(f"{path} has no {key} with {size} numbers")
    return v


def _kitti_cam2_from_imu(date_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(T_cam2_imu [4, 4], K [3, 3]) from a KITTI date folder's three calibration files."""
    cc_path = date_dir / "calib_cam_to_cam.txt"
    cc = _read_calib(cc_path)
    P2 = _calib_value(cc, "P_rect_02", 12, cc_path).reshape(3, 4)
    R_rect = np.eye(4)
    R_rect[:3, :3] = _calib_value(cc, "R_rect_00", 9, cc_path).reshape(3, 3)
    T2 = np.eye(4)
    T2[:3, 3] = np.linalg.solve(P2[:, :3], P2[:, 3])  # camera 2's offset from the rectified 0
    vc_path, iv_path = date_dir / "calib_velo_to_cam.txt", date_dir / "calib_imu_to_velo.txt"
    vc, iv = _read_calib(vc_path), _read_calib(iv_path)
    T_cam0_velo = _rigid(_calib_value(vc, "R", 9, vc_path), _calib_value(vc, "T", 3, vc_path))
    T_velo_imu = _rigid(_calib_value(iv, "R", 9, iv_path), _calib_value(iv, "T", 3, iv_path))
    return T2 @ R_rect @ T_cam0_velo @ T_velo_imu, P2[:, :3].copy()


def _oxts_pose(packet: np.ndarray, scale: float) -> np.ndarray:
    """T_world_imu from one OXTS packet (lat, lon, alt, roll, pitch, yaw, …)."""
    lat, lon, alt, roll, pitch, yaw = packet[:6]
    tx = scale * lon * math.pi * _EARTH_RADIUS / 180.0
    ty = scale * _EARTH_RADIUS * math.log(math.tan((90.0 + lat) * math.pi / 360.0))
    R = _euler_xyz(np.array([roll, pitch, yaw]))
    return _rigid(R, np.array([tx, ty, alt]))


def _kitti_ground_truth(drive: Path) -> Path:
    """The drive's ``proj_depth/groundtruth/image_02`` folder: inside the raw drive folder, or in
    the depth benchmark's ``train/`` or ``val/`` copy of it next to the date folders."""
    tail = Path("proj_depth") / "groundtruth" / "image_02"
    candidates = [drive / tail] + [
        base / split / drive.name / tail
        for base in (drive.parent.parent, drive.parent)
        for split in ("train", "val")
    ]
    for c in candidates:
        if c.is_dir():
            return c
    raise RecordedDataError(
        f"no ground truth for {drive}: none of {', '.join(str(c) for c in candidates[:3])}, … "
        "exists (KITTI's annotated depth, data_depth_annotated)"
    )


def _read_kitti(root: Path, sequence: str, length: int | None) -> RawSequence:
    drive = (root / sequence).resolve()
    date_dir = drive.parent
    img_dir = drive / "image_02" / "data"
    if not img_dir.is_dir():
        raise RecordedDataError(f"missing image folder {img_dir}")
    frames = sorted(p for p in img_dir.glob("*.png"))
    if not frames:
        raise RecordedDataError(f"no frames *.png in {img_dir}")
    frames = [p for p in frames if p.stem.isdigit()]  # skips e.g. macOS "._" companions
    if not frames:
        raise RecordedDataError(f"no frames %010d.png in {img_dir}")
    numbers = [int(p.stem) for p in frames]
    _check_frame_numbers(numbers, lambda n: str(img_dir / f"{n:010d}.png"))
    frames = frames[:length] if length is not None else frames
    T_cam2_imu, K = _kitti_cam2_from_imu(date_dir)
    gt_dir = _kitti_ground_truth(drive)
    oxts_dir = drive / "oxts" / "data"
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    poses: list[np.ndarray] = []
    scale = None
    for p in frames:
        img = _append_frame(rgb, _read_bytes(p), str(p))
        gt = gt_dir / p.name
        d = None
        if gt.is_file():
            d = _read_depth_png16(gt, img.shape[:2], KITTI_DEPTH_SCALE)
        depth.append(d)
        if oxts_dir.is_dir():
            packet_path = oxts_dir / f"{p.stem}.txt"
            if not packet_path.is_file():
                raise RecordedDataError(f"missing OXTS packet {packet_path}")
            try:
                packet = np.array([float(v) for v in packet_path.read_text().split()])
            except (OSError, ValueError) as err:
                raise RecordedDataError(f"cannot read OXTS packet {packet_path}: {err}") from err
            if packet.size < 6:
                raise RecordedDataError(f"OXTS packet {packet_path} has {packet.size} values")
            if scale is None:
                scale = math.cos(packet[0] * math.pi / 180.0)
            poses.append(_oxts_pose(packet, scale) @ np.linalg.inv(T_cam2_imu))
        else:
            poses.append(np.full((4, 4), np.nan))
    n = len(rgb)
    return RawSequence(
        rgb,
        depth,
        K,
        np.stack(poses),
        [UNKNOWN_KIND] * n,
        np.full(n, np.nan, np.float32),
        sparse=True,
    )


def _read_depth_png16(path: Path, shape: tuple[int, int], scale: float) -> np.ndarray:
    """[H, W] float64 depth [m] = a 16-bit single-channel PNG's values × ``scale``."""
    raw = _decode(_read_bytes(path), str(path), cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise RecordedDataError(f"{path} is not a 16-bit single-channel depth PNG")
    _check_size(raw, shape, str(path))
    return raw.astype(np.float64) * scale


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err


# ---------------------------------------------------------------------------------------------
# Plain folder
# ---------------------------------------------------------------------------------------------


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        values = np.array([float(v) for v in path.read_text().split()], np.float64)
    except (OSError, ValueError) as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err
    if values.size != shape[0] * shape[1]:
        raise RecordedDataError(f"{path} holds {values.size} numbers, expected {shape}")
    return values.reshape(shape)


def _read_folder(
    root: Path, sequence: str, length: int | None, depth_scale: float, default_K: np.ndarray
) -> RawSequence:
    seq = root / sequence if sequence != "." else root
    rgb_dir = seq / "rgb"
    frames = sorted(rgb_dir.glob("*.png")) if rgb_dir.is_dir() else []
    if not frames:
        raise RecordedDataError(f"no frames *.png in {rgb_dir}")
    frames = frames[:length] if length is not None else frames
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    for p in frames:
        img = _append_frame(rgb, _read_bytes(p), str(p))
        npy, png = seq / "depth" / f"{p.stem}.npy", seq / "depth" / f"{p.stem}.png"
        d = None
        if npy.is_file():
            try:
                d = np.load(npy, allow_pickle=False).astype(np.float64)
            except (OSError, ValueError) as err:
                raise RecordedDataError(f"cannot read {npy}: {err}") from err
            if d.ndim != 2:
                raise RecordedDataError(f"{npy} has shape {d.shape}, expected [H, W]")
            _check_size(d, img.shape[:2], str(npy))
        elif png.is_file():
            d = _read_depth_png16(png, img.shape[:2], depth_scale)
        depth.append(d)
    n = len(rgb)
    poses = np.full((n, 4, 4), np.nan)
    pose_path = seq / "poses.txt"
    if pose_path.is_file():
        lines = [ln for ln in _read_text(pose_path).splitlines() if ln.strip()]
        if len(lines) < n:
            raise RecordedDataError(f"{pose_path} has {len(lines)} poses for {n} frames")
        for i, line in enumerate(lines[:n]):
            try:
                v = np.array([float(x) for x in line.split()], np.float64)
            except ValueError as err:
                raise RecordedDataError(f"{pose_path} line {i + 1}: {err}") from err
            if v.size not in (12, 16):
                raise RecordedDataError(
                    f"{pose_path} line {i + 1} has {v.size} numbers, not 12 (3 × 4) or 16 (4 × 4)"
                )
            poses[i] = np.eye(4)
            poses[i][: v.size // 4] = v.reshape(-1, 4)
    K_path = seq / "K.txt"
    h, w = rgb[0].shape[:2]
    K = _read_matrix(K_path, (3, 3)) if K_path.is_file() else default_K * [[w], [h], [1.0]]
    return RawSequence(
        rgb, depth, K, poses, [UNKNOWN_KIND] * n, np.full(n, np.nan, np.float32), sparse=False
    )


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as err:
        raise RecordedDataError(f"cannot read {path}: {err}") from err


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def sequences(spec: RecordedSpec) -> list[str]:
    """The sequence names under ``spec.path``, sorted; stream seed i plays sequence i.

    Raises:
        RecordedDataError: when the root does not exist or holds no sequence of its format.
    """
    root = Path(spec.path).expanduser()
    if not root.exists():
        raise RecordedDataError(f"recorded data root {root} does not exist")
    if spec.format == "shift":
        img_files, _ = _shift_sources(root)
        found = sorted(_shift_index(img_files, _SHIFT_IMG))
    elif spec.format == "kitti":
        if (root / "image_02").is_dir():  # the root is one drive
            return ["."]
        dates = [root] if list(root.glob("*_sync")) else sorted(d for d in root.iterdir())
        found = [
            d.relative_to(root).as_posix()
            for date in dates
            if date.is_dir()
            for d in sorted(date.glob("*_sync"))
            if (d / "image_02").is_dir()  # not the depth benchmark's train/ and val/ copies
        ]
    else:
        if (root / "rgb").is_dir():
            found = ["."]
        else:
            found = sorted(d.name for d in root.iterdir() if (d / "rgb").is_dir())
    if not found:
        raise RecordedDataError(
            f"no {spec.format} sequences under {root} (see ut3_gym.world.recorded)"
        )
    return found


def frame_counts(spec: RecordedSpec) -> dict[str, int]:
    """Frames per sequence (by name, in :func:`sequences` order), from file names only."""
    root = Path(spec.path).expanduser()
    names = sequences(spec)
    if spec.format == "shift":
        index = _shift_index(_shift_sources(root)[0], _SHIFT_IMG)
        return {n: len(index[n]) for n in names}
    if spec.format == "kitti":
        return {n: len(list((root / n / "image_02" / "data").glob("*.png"))) for n in names}
    return {n: len(list((root / n / "rgb").glob("*.png"))) for n in names}


def read_sequence(
    spec: RecordedSpec,
    sequence: str,
    height: int,
    width: int,
    length: int | None = None,
    default_K: np.ndarray | None = None,
) -> RawSequence:
    """Read one sequence at its recorded resolution (first ``length`` frames)."""
    root = Path(spec.path).expanduser()
    if spec.format == "shift":
        return _read_shift(root, sequence, length)
    if spec.format == "kitti":
        return _read_kitti(root, sequence, length)
    if default_K is None:
        from ut3_gym.world.render import Renderer

        default_K = Renderer(height, width).K / np.array([[width], [height], [1.0]])
    return _read_folder(root, sequence, length, spec.depth_scale, np.asarray(default_K))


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
    sx, sy = width / cw, height / ch
    K = raw.K.astype(np.float64).copy()
    # Pixel u is the integer index of its centre (as in the renderer and the warping), and
    # cv2.resize aligns pixel centres: u' = (u − x0 + 0.5)·s − 0.5.
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] - x0 + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] - y0 + 0.5) * sy - 0.5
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


# ---------------------------------------------------------------------------------------------
# Writers (fixtures; trying a reader)
# ---------------------------------------------------------------------------------------------


def _write_png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def _bgr(rgb: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(rgb[..., ::-1])


def write_shift(
    stream, root: str | Path, sequence: str = "0000-seq", zipped: bool = True, labels: bool = True
) -> Path:
    """Write ``stream`` in SHIFT's discrete layout under ``root`` (JPEG frames, 24-bit depth).

    With ``labels`` a ``det_2d.json`` carries intrinsics, extrinsics and, from the stream's
    ``kind``/``intensity``, weather and time-of-day attributes. Returns ``root``.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    frames = []
    files: dict[str, dict[str, bytes]] = {"img": {}, "depth": {}}
    for t in range(len(stream)):
        n = f"{10 * t:08d}"
        ok, jpg = cv2.imencode(".jpg", _bgr(stream.rgb[t]), [cv2.IMWRITE_JPEG_QUALITY, 95])
        ok2, png = cv2.imencode(
            ".png", _encode_shift_depth(np.where(stream.valid[t], stream.depth[t], 0.0))
        )
        assert ok and ok2
        files["img"][f"{sequence}/{n}_img_front.jpg"] = jpg.tobytes()
        files["depth"][f"{sequence}/{n}_depth_front.png"] = png.tobytes()
        pose = stream.poses[t].astype(np.float64)  # the inverse of _shift_pose
        R = _CARLA_WORLD_FLIP @ pose[:3, :3] @ _CARLA_TO_CV
        loc = _CARLA_WORLD_FLIP @ pose[:3, 3]
        kind, s = stream.kind[t], float(stream.intensity[t])
        level = "heavy" if s > 2 / 3 else ("mid" if s > 1 / 3 else "small")
        weather = f"{level} {kind}" if kind in ("fog", "rain") else "clear"
        tod = (
            "night"
            if kind == "night" and s > 0.75
            else ("dawn/dusk" if kind == "night" else "daytime")
        )
        K = stream.K
        frames.append(
            {
                "name": f"{n}_img_front.jpg",
                "videoName": sequence,
                "frameIndex": t,
                "intrinsics": {
                    "focal": [float(K[0, 0]), float(K[1, 1])],
                    "center": [float(K[0, 2]), float(K[1, 2])],
                },
                "extrinsics": {
                    "location": loc.tolist(),
                    "rotation": np.rad2deg(_euler_of(R)).tolist(),
                },
                "attributes": {"weather_coarse": weather, "timeofday_coarse": tod},
            }
        )
    for group, content in files.items():
        if zipped:
            with zipfile.ZipFile(root / f"{group}.zip", "w") as z:
                for name, data in content.items():
                    z.writestr(name, data)
        else:
            for name, data in content.items():
                (root / group / name).parent.mkdir(parents=True, exist_ok=True)
                (root / group / name).write_bytes(data)
    if labels:
        (root / "det_2d.json").write_text(json.dumps({"frames": frames}))
    return root


_KITTI_BASE = (49.0, 8.4, 110.0)
"""(lat [°], lon [°], alt [m]) of the first OXTS packet :func:`write_kitti` writes."""
_WORLD_TO_ENU = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""The renderer's world (x right of the road, y down, z along it) in east-north-up axes."""


def write_kitti(
    stream, root: str | Path, date: str = "2011_09_26", drive: int = 1, depth_every: int = 1
) -> Path:
    """Write ``stream`` in KITTI raw's layout under ``root``; returns the drive folder.

    PNG frames, uint16·256 ground truth (only for every ``depth_every``-th pixel, to mimic
    LiDAR sparsity), OXTS packets encoding the poses, and calibration files with KITTI-like
    IMU → LiDAR → camera transforms.
    """
    root = Path(root)
    date_dir = root / date
    drive_dir = date_dir / f"{date}_drive_{drive:04d}_sync"
    K = stream.K.astype(np.float64)
    baseline = 0.06  # [m] camera 2 sits left of camera 0 in KITTI; any offset works
    P2 = np.hstack([K, np.array([[K[0, 0] * baseline], [0.0], [0.0]])])
    R_rect = _euler_xyz(np.array([0.01, -0.005, 0.002]))
    T_cam0_velo = _rigid(
        _VELO_TO_CV @ _euler_xyz(np.array([0.0, 0.02, 0.0])), np.array([0.0, -0.08, -0.27])
    )
    T_velo_imu = _rigid(np.eye(3), np.array([-0.81, 0.32, -0.8]))
    date_dir.mkdir(parents=True, exist_ok=True)

    def fmt(v: np.ndarray) -> str:
        return " ".join(repr(float(x)) for x in np.ravel(v))

    (date_dir / "calib_cam_to_cam.txt").write_text(
        f"calib_time: fixture\nR_rect_00: {fmt(R_rect)}\nP_rect_02: {fmt(P2)}\n"
    )
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: fixture\nR: {fmt(T_cam0_velo[:3, :3])}\nT: {fmt(T_cam0_velo[:3, 3])}\n"
    )
    (date_dir / "calib_imu_to_velo.txt").write_text(
        f"calib_time: fixture\nR: {fmt(T_velo_imu[:3, :3])}\nT: {fmt(T_velo_imu[:3, 3])}\n"
    )
    T_cam2_imu, _ = _kitti_cam2_from_imu(date_dir)
    lat0, lon0, alt0 = _KITTI_BASE
    scale = math.cos(lat0 * math.pi / 180.0)
    base = _oxts_pose(np.array([lat0, lon0, alt0, 0.0, 0.0, 0.0]), scale)[:3, 3]
    W = _rigid(_WORLD_TO_ENU, base)
    mask = np.zeros(stream.depth.shape[1:], bool)
    mask[::depth_every, ::depth_every] = True
    for t in range(len(stream)):
        name = f"{t:010d}"
        _write_png(drive_dir / "image_02" / "data" / f"{name}.png", _bgr(stream.rgb[t]))
        d = np.where(stream.valid[t] & mask, stream.depth[t], 0.0)
        gt = np.clip(np.round(d / KITTI_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        _write_png(drive_dir / "proj_depth" / "groundtruth" / "image_02" / f"{name}.png", gt)
        T_w_imu = W @ stream.poses[t].astype(np.float64) @ T_cam2_imu
        tx, ty, alt = T_w_imu[:3, 3]
        lon = tx * 180.0 / (scale * math.pi * _EARTH_RADIUS)
        lat = 360.0 / math.pi * math.atan(math.exp(ty / (scale * _EARTH_RADIUS))) - 90.0
        roll, pitch, yaw = _euler_of(T_w_imu[:3, :3])
        packet = np.zeros(30)
        packet[:6] = [lat, lon, alt, roll, pitch, yaw]
        path = drive_dir / "oxts" / "data" / f"{name}.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(fmt(packet) + "\n")
    return drive_dir


def write_folder(
    stream, root: str | Path, depth_format: str = "npy", depth_scale: float = 1.0 / 256.0
) -> Path:
    """Write ``stream`` as a plain folder (``rgb/``, ``depth/``, ``poses.txt``, ``K.txt``)."""
    root = Path(root)
    if depth_format not in ("npy", "png"):
        raise ValueError(f"depth_format must be 'npy' or 'png', got {depth_format!r}")
    (root / "depth").mkdir(parents=True, exist_ok=True)
    for t in range(len(stream)):
        name = f"{t:06d}"
        _write_png(root / "rgb" / f"{name}.png", _bgr(stream.rgb[t]))
        d = np.where(stream.valid[t], stream.depth[t], 0.0)
        if depth_format == "npy":
            np.save(root / "depth" / f"{name}.npy", d.astype(np.float32))
        else:
            v = np.clip(np.round(d / depth_scale), 0, 65535).astype(np.uint16)
            _write_png(root / "depth" / f"{name}.png", v)
    lines = [
        " ".join(repr(float(x)) for x in p[:3].ravel()) for p in stream.poses.astype(np.float64)
    ]
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "K.txt").write_text(
        "\n".join(" ".join(repr(float(x)) for x in r) for r in stream.K) + "\n"
    )
    return root


__all__ = [
    "FORMATS",
    "RawSequence",
    "RecordedDataError",
    "RecordedSpec",
    "fit",
    "read_sequence",
    "sequences",
    "shift_condition",
    "write_folder",
    "write_kitti",
    "write_shift",
]
