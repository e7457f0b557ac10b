"""SHIFT's discrete layout, front camera: reader and fixture writer.

``<seq>/<frame:08d>_img_front.jpg`` and ``<seq>/<frame:08d>_depth_front.png``, read from
``img.zip`` / ``depth.zip`` or unpacked ``img/`` / ``depth/`` folders under ``path`` (or both
kinds of file side by side under ``path`` itself). Depth [m] = 1000·(R + 256·G + 65536·B) / 2²⁴
(24-bit, RGB order). Intrinsics f = 640, c = (640, 400) at 1280 × 800 (scaled to the actual
size) unless a Scalabel label file (``det_2d.json`` or any ``*.json`` with a ``frames`` list)
gives ``intrinsics``; that file's ``extrinsics`` become the poses: ``location`` [m] is the
camera's position and ``rotation`` [°] its orientation (Euler ``xyz``: R = Rz·Ry·Rx), both in
CARLA's left-handed world (x ahead, y right, z up; SHIFT's labels carry e.g. ``rotation``
``[0.1, -0.1, 180.0]`` and a ``location`` z of 1.5 m, the camera height). Its ``attributes``
(``weather_*``, ``timeofday_*``) become the per-frame ``kind`` and ``intensity``
(:func:`shift_condition`).
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import cv2
import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym.world.recorded.common import (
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
from ut3_gym.world.recorded.files import Files, append_frame, check_size, decode, read_text
from ut3_gym.world.recorded.geometry import bgr, euler_of, euler_xyz
from ut3_gym.world.shifts import recorded_condition

SHIFT_DEPTH_SCALE = 1000.0 / 2**24
"""[m per unit] SHIFT's 24-bit depth quantum."""
SHIFT_K = np.array([[640.0, 0.0, 640.0], [0.0, 640.0, 400.0], [0.0, 0.0, 1.0]])
"""SHIFT's front-camera intrinsics [px] at 1280 × 800."""
SHIFT_SIZE = (800, 1280)
"""(H, W) [px] of SHIFT's frames."""
_CARLA_TO_CV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Maps CARLA camera axes (x ahead, y right, z up) to OpenCV's (x right, y down, z ahead).
CARLA's frames are left-handed, so this is a reflection (det −1)."""
_CARLA_WORLD_FLIP = np.diag([1.0, -1.0, 1.0])
"""Flips CARLA's left-handed world into a right-handed one (y → −y)."""

_SHIFT_IMG = re.compile(r"^(?:.*/)?(?P<seq>[^/]+)/(?P<frame>[0-9]{8})_img_front\.jpg$")
_SHIFT_DEPTH = re.compile(r"^(?:.*/)?(?P<seq>[^/]+)/(?P<frame>[0-9]{8})_depth_front\.png$")
_LABELS: dict[tuple[str, int, int], dict[tuple[str, str], dict] | None] = {}
"""Parsed Scalabel label files by (path, modification time); ``None``: not a label file."""


_CONDITION_ATTRIBUTES = ("weather_fine", "weather_coarse", "timeofday_fine", "timeofday_coarse")
"""The SHIFT frame attributes :func:`shift_condition` reads; each a string when given."""


def shift_condition(attributes: dict[str, str] | None) -> tuple[str, float]:
    """SHIFT frame attributes → (``kind``, ``intensity``).

    Fog and rain (from ``weather_fine``, else ``weather_coarse``) take precedence over time of
    day: ``small``/``light`` → 1/3, ``mid``/``moderate`` → 2/3, ``heavy`` → 1 (a bare
    ``foggy``/``rainy`` → 2/3). ``night`` → night at 1, ``dawn/dusk`` → night at 0.5; anything
    else is clear at 0. No attributes → (``unknown``, NaN). The kinds and levels are those of
    the registered shifts (:func:`ut3_gym.world.shifts.recorded_condition`).
    """
    if not attributes:
        return UNKNOWN_KIND, float("nan")
    for name in _CONDITION_ATTRIBUTES:  # a list or number is no label: refused, never str()'d
        value = attributes.get(name)
        if value is not None and not isinstance(value, str):
            raise ValueError(
                f"attribute {name} is a {type(value).__name__} ({str(value)[:40]}), not a "
                "string such as 'foggy' or 'night'"
            )
    weather = (attributes.get("weather_fine") or attributes.get("weather_coarse") or "").lower()
    tod = (attributes.get("timeofday_fine") or attributes.get("timeofday_coarse") or "").lower()
    return recorded_condition(weather, tod) or ("clear", 0.0)


def _numbers(value: object, n: int) -> list[float]:
    """``value`` as ``n`` finite numbers; ``ValueError`` otherwise."""
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ValueError(f"{value!r} is not a list of {n} numbers")
    try:
        out = [float(v) for v in value if isinstance(v, int | float) and not isinstance(v, bool)]
    except OverflowError as err:  # an integer of hundreds of digits
        raise ValueError(f"{str(value)[:80]} holds a number past float range") from err
    # float32 range: a pose or intrinsics past it would overflow to inf when stored
    if len(out) != n or not all(np.isfinite(out)) or max(map(abs, out)) > 3e38:
        raise ValueError(f"{str(value)[:80]} is not {n} finite numbers (within ±3e38)")
    return out


def shift_pose(location: list[float], rotation_deg: list[float]) -> np.ndarray:
    """SHIFT extrinsics → [4, 4] camera-to-world in OpenCV camera axes and a right-handed world.

    A point in OpenCV camera axes goes to CARLA camera axes (``_CARLA_TO_CV.T``), to CARLA's
    world (R, location), then to a right-handed world (``_CARLA_WORLD_FLIP``); the two
    reflections cancel, so the result is a proper rotation.
    """
    R = euler_xyz(np.deg2rad(np.asarray(rotation_deg, np.float64)))
    pose = np.eye(4)
    pose[:3, :3] = _CARLA_WORLD_FLIP @ R @ _CARLA_TO_CV.T
    pose[:3, 3] = _CARLA_WORLD_FLIP @ np.asarray(location, np.float64)
    return pose


def _labels(root: Path) -> dict[tuple[str, str], dict]:
    """(videoName, frame number) → Scalabel frame dict, from the first label file found."""
    candidates = [root / "det_2d.json", *list_dir(root, ".json")]
    for path in candidates:
        if not path.is_file():
            continue
        st = path.stat()  # size too: a copy that keeps the time (cp -p) is still seen
        key = (str(path), st.st_mtime_ns, st.st_size)
        if key not in _LABELS:  # SHIFT's label files reach hundreds of MB: parse each once
            try:
                data = json.loads(read_text(path))  # a regular file under the size cap
            except (ValueError, RecursionError) as err:  # JSON, or an integer of 4300+ digits
                raise RecordedDataError(f"cannot read label file {path}: {err}") from err
            frames = data.get("frames") if isinstance(data, dict) else None
            if isinstance(data, dict) and "frames" in data and not isinstance(frames, list):
                raise RecordedDataError(
                    f"label file {path}: frames is a {type(frames).__name__}, not a list of "
                    "frame objects"
                )
            out = None
            if isinstance(frames, list):
                out = {}
                for i, f in enumerate(frames):
                    if not isinstance(f, dict) or not isinstance(f.get("attributes", {}), dict):
                        raise RecordedDataError(
                            f"label file {path}: frames[{i}] is not a frame object with an "
                            "attributes object"
                        )
                    m = re.match(r"([0-9]{8})", str(f.get("name", "")))
                    if m and "videoName" in f:
                        frame = (str(f["videoName"]), m.group(1))
                        if frame in out:
                            raise RecordedDataError(
                                f"label file {path}: frames[{i}] labels {frame[0]} frame "
                                f"{frame[1]} again; give each frame one label"
                            )
                        out[frame] = f
            _LABELS[key] = out
        labels = _LABELS[key]
        if labels is not None:
            return labels
    return {}


def _sources(root: Path) -> tuple[Files, Files]:
    def pick(name: str) -> Files:
        if (root / f"{name}.zip").exists():
            return Files(root / f"{name}.zip")
        if (root / name).is_dir():
            return Files(root / name)
        return Files(root)

    if not root.is_dir():
        raise RecordedDataError(f"SHIFT root {root} is not a folder")
    return pick("img"), pick("depth")


def _index(files: Files, pattern: re.Pattern[str]) -> dict[str, dict[str, str]]:
    """seq → frame number (8 digits) → file name."""
    out: dict[str, dict[str, str]] = {}
    for name in files.names():
        m = pattern.match(name)
        if m:
            seq = out.setdefault(m.group("seq"), {})
            if m.group("frame") in seq:  # the last would win silently
                raise RecordedDataError(
                    f"{files.where(seq[m.group('frame')])} and {files.where(name)} are both "
                    f"frame {m.group('frame')} of {m.group('seq')}; keep one"
                )
            seq[m.group("frame")] = name
    return out


def _diagnose(root: Path, img_files: Files) -> RecordedDataError:
    """Why ``root`` holds no SHIFT sequence: what is there instead and what to do."""
    if (root / "depth.zip").is_file() and not (root / "img.zip").exists():
        return no_sequences(
            "shift",
            root,
            "depth.zip but no img.zip",
            f"SHIFT's RGB frames come in img.zip: put it beside depth.zip in {root}",
        )
    below = [p.parent for p in (*root.glob("*/img.zip"), *root.glob("*/*/img.zip"))]
    below = [p for p in below if p.relative_to(root).parts[0][:1] != "."]
    if below:
        rel = ", ".join(f"{p.relative_to(root).as_posix()}/" for p in below[:3])
        return no_sequences(
            "shift", root, f"img.zip one level down in {rel}", f"set path to {below[0]}"
        )
    hdf5 = [n for n in img_files.names() if n.endswith((".hdf5", ".h5"))]
    if hdf5:
        return no_sequences(
            "shift",
            root,
            f"{len(hdf5)} HDF5 file(s) (e.g. {hdf5[0]})",
            "SHIFT's HDF5 download is not read: use its zip download (img.zip, depth.zip) "
            "or unpack the frames as <seq>/<frame:08d>_img_front.jpg",
        )
    names = img_files.names()
    found = f"{len(names)} file(s)" + (f", e.g. {names[0]}" if names else "")
    return no_sequences(
        "shift",
        root,
        found,
        "expected img.zip/depth.zip or img/, depth/ holding <seq>/<frame:08d>_img_front.jpg",
    )


def sequences(root: Path) -> list[str]:
    """The SHIFT sequences (``videoName``) under ``root``, sorted."""
    img_files, _ = _sources(root)
    found = sorted(_index(img_files, _SHIFT_IMG))
    if not found:
        raise _diagnose(root, img_files)
    return found


def frame_count(root: Path, sequence: str) -> int:
    """Frames of ``sequence``, from file names."""
    return len(_index(_sources(root)[0], _SHIFT_IMG).get(sequence, {}))


def read(
    root: Path, sequence: str, length: int | None, source: RecordedSource, height: int, width: int
) -> RawSequence:
    """The first ``length`` frames of ``sequence`` at the recorded resolution."""
    img_files, depth_files = _sources(root)
    images = _index(img_files, _SHIFT_IMG).get(sequence)
    if not images:
        raise RecordedDataError(f"no frames <{sequence}>/*_img_front.jpg in {img_files.path}")
    depths = _index(depth_files, _SHIFT_DEPTH).get(sequence, {})
    labels = _labels(root)
    numbers = sorted(images, key=int)
    check_frame_numbers(
        [int(n) for n in numbers],
        lambda n: img_files.where(f"{sequence}/{n:08d}_img_front.jpg"),
    )
    numbers = numbers[:length] if length is not None else numbers
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    kinds: list[str] = []
    intensity: list[float] = []
    poses: list[np.ndarray] = []
    Ks: dict[str, np.ndarray] = {}  # frame → the intrinsics its label gives
    for n in numbers:
        img = append_frame(rgb, img_files.read(images[n]), img_files.where(images[n]))
        d = None
        if n in depths:
            dwhere = depth_files.where(depths[n])
            enc = decode(depth_files.read(depths[n]), dwhere, cv2.IMREAD_UNCHANGED, png=True)
            if enc.ndim != 3 or enc.shape[2] < 3 or enc.dtype != np.uint8:
                raise RecordedDataError(f"{dwhere} is not a 24-bit RGB depth PNG")
            check_size(enc, img.shape[:2], dwhere)
            r, g, b = (enc[..., 2].astype(np.float64), enc[..., 1], enc[..., 0])
            d = ((r + 256.0 * g + 65536.0 * b.astype(np.float64)) * SHIFT_DEPTH_SCALE).astype(
                np.float32
            )
        depth.append(d)
        label = labels.get((sequence, n), {})
        try:
            kind, s = shift_condition(label.get("attributes"))
            ext = label.get("extrinsics")
            if isinstance(ext, dict) and "location" in ext and "rotation" in ext:
                poses.append(shift_pose(_numbers(ext["location"], 3), _numbers(ext["rotation"], 3)))
            else:
                poses.append(np.full((4, 4), np.nan))
            intr = label.get("intrinsics")
            if isinstance(intr, dict) and "focal" in intr and "center" in intr:
                (fx, fy), (cx, cy) = _numbers(intr["focal"], 2), _numbers(intr["center"], 2)
                Ks[n] = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], np.float64)
        except (TypeError, ValueError, AttributeError) as err:
            raise RecordedDataError(
                f"the label of {sequence} frame {n} is malformed ({err}); fix its "
                "attributes, extrinsics (location, rotation: 3 finite numbers each) or "
                "intrinsics (focal, center: 2 numbers each)"
            ) from err
        kinds.append(kind)
        intensity.append(s)
    K = _one_camera(Ks, list(numbers), sequence, rgb[0].shape[:2])
    return RawSequence(
        rgb, depth, K, np.stack(poses), kinds, np.array(intensity, np.float32), sparse=False
    )


def _one_camera(Ks: dict[str, np.ndarray], numbers: list[str], seq: str, size: tuple) -> np.ndarray:
    """The sequence's one intrinsics [3, 3] [px]: every frame's label gives the same, or none
    does (SHIFT's camera scaled to ``size`` (h, w)); otherwise a :class:`RecordedDataError`
    naming the frame (a later frame's had been ignored, a first without them taken the
    default)."""
    if not Ks:
        return SHIFT_K * np.array([[size[1] / SHIFT_SIZE[1]], [size[0] / SHIFT_SIZE[0]], [1.0]])
    m = next(n for n in numbers if n in Ks)
    bad = next((n for n in numbers if n not in Ks or not np.array_equal(Ks[n], Ks[m])), None)
    if bad is not None:
        what = f"other intrinsics than frame {m}'s" if bad in Ks else f"none, frame {m}'s some"
        raise RecordedDataError(
            f"the label of {seq} frame {bad} gives {what}; valid: one camera a sequence, in "
            "every label or in none"
        )
    return Ks[m]


def _encode_depth(depth: np.ndarray) -> np.ndarray:
    v = np.clip(np.round(depth / SHIFT_DEPTH_SCALE), 0, 2**24 - 1).astype(np.int64)
    rgb = np.stack([v & 255, (v >> 8) & 255, (v >> 16) & 255], axis=-1).astype(np.uint8)
    return np.ascontiguousarray(rgb[..., ::-1])  # RGB order in the file; OpenCV writes BGR


@checked
def write_shift(
    stream, root: str | Path, sequence: str = "0000-seq", zipped: bool = True, labels: bool = True
) -> Path:
    """Write ``stream`` in SHIFT's discrete layout under ``root`` (JPEG frames, 24-bit depth).

    With ``labels`` a ``det_2d.json`` carries intrinsics, extrinsics and, from the stream's
    ``kind``/``intensity``, weather and time-of-day attributes. Returns ``root``.
    """
    root = Path(root)
    groups = (
        [f"{g}.zip" for g in ("img", "depth")]
        if zipped
        else [f"{g}/{sequence}" for g in ("img", "depth")]
    )
    labels_out = ["det_2d.json"] if labels else []
    check_export(
        stream, [root / n for n in (*groups, *labels_out)], "write_shift", sequence=sequence
    )
    root.mkdir(parents=True, exist_ok=True)
    frames = []
    files: dict[str, dict[str, bytes]] = {"img": {}, "depth": {}}
    for t in range(len(stream)):
        n = f"{10 * t:08d}"
        ok, jpg = cv2.imencode(".jpg", bgr(stream.rgb[t]), [cv2.IMWRITE_JPEG_QUALITY, 95])
        ok2, png = cv2.imencode(
            ".png", _encode_depth(np.where(stream.valid[t], stream.depth[t], 0.0))
        )
        assert ok and ok2
        files["img"][f"{sequence}/{n}_img_front.jpg"] = jpg.tobytes()
        files["depth"][f"{sequence}/{n}_depth_front.png"] = png.tobytes()
        pose = stream.poses[t].astype(np.float64)  # the inverse of shift_pose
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
                    "rotation": np.rad2deg(euler_of(R)).tolist(),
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


FORMAT = register_format(Format("shift", sequences, frame_count, read, write_shift))
