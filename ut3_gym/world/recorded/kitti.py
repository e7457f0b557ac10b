"""KITTI raw: reader and fixture writer.

``path``: the dataset root, a date folder or one drive folder, holding
``<date>/<date>_drive_<n>_sync/image_02/data/%010d.png``. Ground truth
``<drive>_sync/proj_depth/groundtruth/image_02/%010d.png`` (uint16 / 256 [m], 0 invalid) is
looked for in the raw drive folder, in the annotated-depth download's ``train/`` or
``val/<drive>_sync`` next to the dates, or in such a download beside the raw root
(``<parent>/<any>/train|val/<drive>_sync``). KITTI's annotated depth skips the first and last
frames of a drive, which become invalid frames; a drive without any ground truth keeps all its
frames, invalid (metrics NaN, reward cost-only), with a warning naming the count. Intrinsics:
``P_rect_02`` of ``<date>/calib_cam_to_cam.txt``, rescaled to the frames when they are a
uniformly resized copy of the calibration's ``S_rect_02`` (any other size is refused, naming
both). Ego-motion: the OXTS packets ``<drive>_sync/oxts/data/%010d.txt`` (Mercator projection,
R = Rz(yaw)·Ry(pitch)·Rx(roll)) through ``calib_imu_to_velo.txt``, ``calib_velo_to_cam.txt``,
``R_rect_00`` and the camera-2 offset of ``P_rect_02``.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym.world.recorded.common import (
    MAX_SIDE,
    MIN_SIDE,
    UNKNOWN_KIND,
    Format,
    RawSequence,
    RecordedDataError,
    RecordedSource,
    check_export,
    check_frame_numbers,
    list_dir,
    no_sequences,
    register_format,
)
from ut3_gym.world.recorded.files import (
    append_frame,
    read_bytes,
    read_depth_png16,
    read_text,
)
from ut3_gym.world.recorded.fitting import scale_intrinsics
from ut3_gym.world.recorded.geometry import bgr, euler_of, euler_xyz, rigid, write_png

KITTI_DEPTH_SCALE = 1.0 / 256.0
"""[m per unit] KITTI's uint16 depth quantum."""
_VELO_TO_CV = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""KITTI's LiDAR/IMU axes (x ahead, y left, z up) to OpenCV camera axes (a rotation)."""
_EARTH_RADIUS = 6378137.0
"""[m] The WGS84 equatorial radius KITTI's devkit uses for its Mercator projection."""
_GT = Path("proj_depth") / "groundtruth" / "image_02"
"""A drive's ground-truth folder, relative to the drive."""


def _read_calib(path: Path) -> dict[str, np.ndarray | str]:
    """``key: numbers`` lines of a KITTI calibration file; a line that is not all numbers
    (``calib_time: 09-Jan-2012 …``) keeps its text, refused only if its key is read; a key
    given twice is refused (the last had won silently)."""
    if not path.is_file():
        raise RecordedDataError(f"missing calibration file {path}")
    out: dict[str, np.ndarray | str] = {}
    for line in read_text(path).splitlines():  # a regular UTF-8 file under the size cap
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep or not key:
            continue
        if key in out:
            raise RecordedDataError(f"{path} gives {key} twice; give each key once")
        try:
            out[key] = np.array([float(v) for v in value.split()], np.float64)
        except ValueError:
            out[key] = value.strip()
    return out


def _calib_value(calib: dict[str, np.ndarray | str], key: str, size: int, path: Path) -> np.ndarray:
    """``key``'s ``size`` numbers, each finite and within float32 range (|v| < 1e30)."""
    v = calib.get(key)
    if isinstance(v, str):
        raise RecordedDataError(f"{path}: {key} = {v[:60]!r} is not {size} numbers")
    if v is None or v.size != size:
        raise RecordedDataError(f"{path} has no {key} with {size} numbers")
    if not (np.isfinite(v).all() and (np.abs(v) < 1e30).all()):
        raise RecordedDataError(f"{path}: {key} holds {v.tolist()}; each must be finite (< 1e30)")
    return v


def _calib_rotation(calib: dict[str, np.ndarray | str], key: str, path: Path) -> np.ndarray:
    """``key`` as a [3, 3] rotation: orthonormal with determinant +1 (to 10⁻³, KITTI's files
    give 6 to 7 digits); anything else would make every pose singular or skewed."""
    R = _calib_value(calib, key, 9, path).reshape(3, 3)
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
        raise RecordedDataError(
            f"{path}: {key} = {R.ravel().tolist()} is not a rotation (orthonormal rows, "
            "determinant +1)"
        )
    return R


RIG_MAX_M = 100.0
"""[m] The largest offset between two sensors of one rig a calibration may give (KITTI's are
under 2 m; 1e25 had been accepted and moved every pose)."""


def _check_offset(t: np.ndarray, key: str, path: Path) -> None:
    """Refuse a rig offset ``t`` [m] (3,) longer than :data:`RIG_MAX_M`, naming the key."""
    if not float(np.linalg.norm(t)) <= RIG_MAX_M:
        raise RecordedDataError(
            f"{path}: {key} places a sensor {float(np.linalg.norm(t)):.3g} m away; valid: a "
            f"rig's offset of at most {RIG_MAX_M:g} m"
        )


def _cam2_from_imu(date_dir: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    """(T_cam2_imu [4, 4], K [3, 3], ``S_rect_02`` as (W, H) [px] or ``None``) from a KITTI
    date folder's three calibration files."""
    cc_path = date_dir / "calib_cam_to_cam.txt"
    cc = _read_calib(cc_path)
    P2 = _calib_value(cc, "P_rect_02", 12, cc_path).reshape(3, 4)
    R_rect = np.eye(4)
    R_rect[:3, :3] = _calib_rotation(cc, "R_rect_00", cc_path)
    T2 = np.eye(4)
    try:  # camera 2's offset from the rectified 0
        T2[:3, 3] = np.linalg.solve(P2[:, :3], P2[:, 3])
    except np.linalg.LinAlgError as err:
        raise RecordedDataError(f"{cc_path}: P_rect_02's 3 × 3 part is singular") from err
    _check_offset(T2[:3, 3], "P_rect_02 (camera 2's offset)", cc_path)
    vc_path, iv_path = date_dir / "calib_velo_to_cam.txt", date_dir / "calib_imu_to_velo.txt"
    vc, iv = _read_calib(vc_path), _read_calib(iv_path)
    T_vc, T_iv = _calib_value(vc, "T", 3, vc_path), _calib_value(iv, "T", 3, iv_path)
    _check_offset(T_vc, "T", vc_path)
    _check_offset(T_iv, "T", iv_path)
    T_cam0_velo = rigid(_calib_rotation(vc, "R", vc_path), T_vc)
    T_velo_imu = rigid(_calib_rotation(iv, "R", iv_path), T_iv)
    size = None
    if "S_rect_02" in cc:  # the rectified frame size, W H [px]: two whole sides in range
        s = _calib_value(cc, "S_rect_02", 2, cc_path)
        if (
            not all(np.isfinite(s))
            or (s != np.round(s)).any()
            or not ((s >= MIN_SIDE) & (s <= MAX_SIDE)).all()
        ):
            raise RecordedDataError(
                f"{cc_path}: S_rect_02 = {s.tolist()}; it must be the rectified frame's width "
                f"and height, whole numbers of pixels in {MIN_SIDE} … {MAX_SIDE}"
            )
        size = (int(s[0]), int(s[1]))
    return T2 @ R_rect @ T_cam0_velo @ T_velo_imu, P2[:, :3].copy(), size


def _fit_calibration(K: np.ndarray, calib: tuple[int, int], frame: tuple[int, int], where: str):
    """K [px] for frames of ``frame`` = (W, H) [px] calibrated at ``calib`` = (W, H): rescaled
    for a uniform resize (pixel centres aligned), refused otherwise, naming both sizes."""
    if frame == calib:
        return K
    sx, sy = frame[0] / calib[0], frame[1] / calib[1]
    if abs(sx - sy) > 0.01 * max(sx, sy):
        raise RecordedDataError(
            f"{where} is {frame[0]}×{frame[1]} px, but the calibration's S_rect_02 is "
            f"{calib[0]}×{calib[1]} px and the two differ in aspect (a crop?): use the "
            "rectified frames as recorded, or a copy resized by one factor"
        )
    warnings.warn(
        f"{where} is {frame[0]}×{frame[1]} px, the calibration's S_rect_02 "
        f"{calib[0]}×{calib[1]} px: intrinsics rescaled by {sx:.4g} × {sy:.4g}",
        stacklevel=3,
    )
    return scale_intrinsics(K, sx, sy)


def _oxts_pose(packet: np.ndarray, scale: float) -> np.ndarray:
    """T_world_imu from one OXTS packet (lat, lon, alt, roll, pitch, yaw, …)."""
    lat, lon, alt, roll, pitch, yaw = packet[:6]
    tx = scale * lon * math.pi * _EARTH_RADIUS / 180.0
    ty = scale * _EARTH_RADIUS * math.log(math.tan((90.0 + lat) * math.pi / 360.0))
    R = euler_xyz(np.array([roll, pitch, yaw]))
    return rigid(R, np.array([tx, ty, alt]))


def _ground_truth_candidates(drive: Path) -> list[Path]:
    """Where a drive's ``proj_depth/groundtruth/image_02`` may be, in order: inside the raw
    drive, in the depth benchmark's ``train/`` or ``val/`` copy next to the date folders, or in
    such a copy beside the raw root."""
    raw_root = drive.parent.parent
    out = [drive / _GT] + [
        base / split / drive.name / _GT
        for base in (raw_root, drive.parent)
        for split in ("train", "val")
    ]
    for sibling in list_dir(raw_root.parent, dirs=True):
        if sibling != raw_root:
            out += [sibling / split / drive.name / _GT for split in ("train", "val")]
    return out


def _ground_truth(drive: Path) -> Path | None:
    """The drive's ground-truth folder, or ``None`` when none of the candidates exists."""
    for c in _ground_truth_candidates(drive):
        if c.is_dir():
            return c
    return None


def _frames(img_dir: Path) -> list[Path]:
    """A drive's frames: the visible ``%010d.png`` files of ``image_02/data``, sorted."""
    return [p for p in list_dir(img_dir, ".png") if p.stem.isascii() and p.stem.isdigit()]


def sequences(root: Path) -> list[str]:
    """The drives under ``root`` (``.`` when ``root`` is one drive), sorted."""
    if (root / "image_02").is_dir():  # the root is one drive
        return ["."]
    dirs = list_dir(root, dirs=True)
    dates = [root] if any(d.name.endswith("_sync") for d in dirs) else dirs
    found = [
        d.relative_to(root).as_posix()
        for date in dates
        for d in list_dir(date, dirs=True)
        if d.name.endswith("_sync") and (d / "image_02").is_dir()  # not train/ and val/ copies
    ]
    if not found:
        names = ", ".join(f"{d.name}/" for d in dirs[:4]) or "no folders"
        raise no_sequences(
            "kitti",
            root,
            names,
            "point path at the raw root (date folders), a date or a drive holding "
            "<date>_drive_<n>_sync/image_02/data/*.png",
        )
    return found


def frame_count(root: Path, sequence: str) -> int:
    """Frames of ``sequence``, by the reader's own listing."""
    return len(_frames(root / sequence / "image_02" / "data"))


def read(
    root: Path, sequence: str, length: int | None, source: RecordedSource, height: int, width: int
) -> RawSequence:
    """The first ``length`` frames of drive ``sequence`` at the recorded resolution."""
    drive = (root / sequence).resolve()
    date_dir = drive.parent
    img_dir = drive / "image_02" / "data"
    if not img_dir.is_dir():
        raise RecordedDataError(f"missing image folder {img_dir}")
    frames = _frames(img_dir)
    if not frames:
        raise RecordedDataError(f"no frames %010d.png in {img_dir}")
    numbers = [int(p.stem) for p in frames]
    check_frame_numbers(numbers, lambda n: str(img_dir / f"{n:010d}.png"))
    frames = frames[:length] if length is not None else frames
    T_cam2_imu, K, calib_size = _cam2_from_imu(date_dir)
    gt_dir = _ground_truth(drive)
    if gt_dir is None:
        looked = _ground_truth_candidates(drive)
        warnings.warn(
            f"no ground truth for {drive}: {len(frames)} frames kept without depth (invalid: "
            f"metrics NaN, reward cost-only); looked in {', '.join(map(str, looked[:3]))}, … "
            "(KITTI's annotated depth, data_depth_annotated)",
            stacklevel=2,
        )
    oxts_dir = drive / "oxts" / "data"
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    poses: list[np.ndarray] = []
    scale = None
    for p in frames:
        img = append_frame(rgb, read_bytes(p), str(p))
        if len(rgb) == 1 and calib_size is not None:
            K = _fit_calibration(K, calib_size, (img.shape[1], img.shape[0]), str(p))
        gt = gt_dir / p.name if gt_dir is not None else None
        d = None
        if gt is not None and gt.is_file():
            d = read_depth_png16(gt, img.shape[:2], KITTI_DEPTH_SCALE)
        depth.append(d)
        if oxts_dir.is_dir():
            packet_path = oxts_dir / f"{p.stem}.txt"
            if not packet_path.is_file():
                raise RecordedDataError(f"missing OXTS packet {packet_path}")
            try:
                packet = np.array([float(v) for v in read_text(packet_path).split()])
            except ValueError as err:
                raise RecordedDataError(f"cannot read OXTS packet {packet_path}: {err}") from err
            if packet.size < 6:
                raise RecordedDataError(
                    f"OXTS packet {packet_path} holds {packet.size} number(s); it needs at least "
                    "6 (lat, lon, alt, roll, pitch, yaw; KITTI's packets hold 30)"
                )
            if not (np.isfinite(packet[:6]).all() and abs(packet[0]) < 90.0):
                raise RecordedDataError(
                    f"OXTS packet {packet_path}: lat, lon, alt, roll, pitch, yaw = "
                    f"{packet[:6].tolist()}; each must be finite and |lat| < 90°"
                )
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


_KITTI_BASE = (49.0, 8.4, 110.0)
"""(lat [°], lon [°], alt [m]) of the first OXTS packet :func:`write_kitti` writes."""
_WORLD_TO_ENU = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""The renderer's world (x right of the road, y down, z along it) in east-north-up axes."""


@checked
def write_kitti(
    stream, root: str | Path, date: str = "2011_09_26", drive: int = 1, depth_every: int = 1
) -> Path:
    """Write ``stream`` in KITTI raw's layout under ``root``; returns the drive folder.

    PNG frames, uint16·256 ground truth (only for every ``depth_every``-th pixel, to mimic
    LiDAR sparsity), OXTS packets encoding the poses, and calibration files with KITTI-like
    IMU → LiDAR → camera transforms (``S_rect_02``: the stream's size).
    """
    root = Path(root)
    if not (depth_every >= 1 and 0 <= drive <= 9999):  # whole numbers: @checked
        raise ValueError(
            f"write_kitti: depth_every = {depth_every}, drive = {drive}; valid: depth_every ≥ 1, "
            "a drive in 0 … 9999"
        )
    check_export(stream, [], "write_kitti", date=date)
    date_dir = root / date
    drive_dir = date_dir / f"{date}_drive_{drive:04d}_sync"
    check_export(stream, [drive_dir], "write_kitti")
    K = stream.K.astype(np.float64)
    baseline = 0.06  # [m] camera 2 sits left of camera 0 in KITTI; any offset works
    P2 = np.hstack([K, np.array([[K[0, 0] * baseline], [0.0], [0.0]])])
    R_rect = euler_xyz(np.array([0.01, -0.005, 0.002]))
    T_cam0_velo = rigid(
        _VELO_TO_CV @ euler_xyz(np.array([0.0, 0.02, 0.0])), np.array([0.0, -0.08, -0.27])
    )
    T_velo_imu = rigid(np.eye(3), np.array([-0.81, 0.32, -0.8]))
    date_dir.mkdir(parents=True, exist_ok=True)

    def fmt(v: np.ndarray) -> str:
        return " ".join(repr(float(x)) for x in np.ravel(v))

    h, w = stream.rgb.shape[1:3]
    (date_dir / "calib_cam_to_cam.txt").write_text(
        f"calib_time: fixture\nS_rect_02: {float(w)!r} {float(h)!r}\n"
        f"R_rect_00: {fmt(R_rect)}\nP_rect_02: {fmt(P2)}\n"
    )
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: fixture\nR: {fmt(T_cam0_velo[:3, :3])}\nT: {fmt(T_cam0_velo[:3, 3])}\n"
    )
    (date_dir / "calib_imu_to_velo.txt").write_text(
        f"calib_time: fixture\nR: {fmt(T_velo_imu[:3, :3])}\nT: {fmt(T_velo_imu[:3, 3])}\n"
    )
    T_cam2_imu, _, _ = _cam2_from_imu(date_dir)
    lat0, lon0, alt0 = _KITTI_BASE
    scale = math.cos(lat0 * math.pi / 180.0)
    base = _oxts_pose(np.array([lat0, lon0, alt0, 0.0, 0.0, 0.0]), scale)[:3, 3]
    W = rigid(_WORLD_TO_ENU, base)
    mask = np.zeros(stream.depth.shape[1:], bool)
    mask[::depth_every, ::depth_every] = True
    for t in range(len(stream)):
        name = f"{t:010d}"
        write_png(drive_dir / "image_02" / "data" / f"{name}.png", bgr(stream.rgb[t]))
        d = np.where(stream.valid[t] & mask, stream.depth[t], 0.0)
        gt = np.clip(np.round(d / KITTI_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        write_png(drive_dir / _GT / f"{name}.png", gt)
        T_w_imu = W @ stream.poses[t].astype(np.float64) @ T_cam2_imu
        tx, ty, alt = T_w_imu[:3, 3]
        lon = tx * 180.0 / (scale * math.pi * _EARTH_RADIUS)
        lat = 360.0 / math.pi * math.atan(math.exp(ty / (scale * _EARTH_RADIUS))) - 90.0
        roll, pitch, yaw = euler_of(T_w_imu[:3, :3])
        packet = np.zeros(30)
        packet[:6] = [lat, lon, alt, roll, pitch, yaw]
        path = drive_dir / "oxts" / "data" / f"{name}.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(fmt(packet) + "\n")
    return drive_dir


FORMAT = register_format(Format("kitti", sequences, frame_count, read, write_kitti))
