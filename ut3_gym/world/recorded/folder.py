"""A plain folder of your own: reader and fixture writer.

``<seq>/rgb/*.png`` (in number order when every stem is an integer, such as ``-1``, ``2``, ``10``;
else sorted by name), ``<seq>/depth/<stem>.npy`` (float [m]) or ``<stem>.png``
(16-bit, times the stated ``depth_scale`` [m per unit]), optional ``<seq>/poses.txt``
(exactly one camera-to-world pose per frame of ``rgb/``, in the frames' order: 12 numbers of a
3 × 4 matrix, or 16 of a 4 × 4, row-major; all ``nan`` for a frame whose pose is unknown) and
``<seq>/K.txt`` (3 × 3 [px]; default: the benchmark's normalized intrinsics). ``path`` may
itself be one sequence (it holds ``rgb/``).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym.world.recorded.common import (
    UNKNOWN_KIND,
    Format,
    RawSequence,
    RecordedDataError,
    RecordedSource,
    check_export,
    list_dir,
    no_sequences,
    register_format,
)
from ut3_gym.world.recorded.files import (
    append_frame,
    numbers,
    read_bytes,
    read_depth_png16,
    read_matrix,
    read_npy,
    read_text,
)
from ut3_gym.world.recorded.geometry import bgr, write_png


def _seq_dir(root: Path, sequence: str) -> Path:
    return root / sequence if sequence != "." else root


def _frames(seq: Path) -> list[Path]:
    """A sequence's frames: the visible ``rgb/*.png`` files, in number order when every stem
    is an integer (``9.png`` before ``10.png``, ``-1.png`` before ``0.png``), else by name."""
    found = list_dir(seq / "rgb", ".png")
    if found and all(_integer(p.stem) for p in found):
        ordered = sorted(found, key=lambda p: (int(p.stem), p.name))
        for a, b in itertools.pairwise(ordered):
            if int(a.stem) == int(b.stem):  # 0.png and 000000.png: one frame twice
                raise RecordedDataError(f"duplicate frame {int(a.stem)}: {a} and {b.name}")
        return ordered
    return found


def _integer(stem: str) -> bool:
    """Whether ``stem`` is a decimal integer with an optional sign."""
    digits = stem[1:] if stem[:1] in "+-" else stem
    return digits.isascii() and digits.isdigit()


def sequences(root: Path) -> list[str]:
    """``["."]`` when ``root`` holds ``rgb/``, else its subfolders that do, sorted."""
    if (root / "rgb").is_dir():
        return ["."]
    dirs = list_dir(root, dirs=True)
    found = [d.name for d in dirs if (d / "rgb").is_dir()]
    if not found:
        names = ", ".join(f"{d.name}/" for d in dirs[:4]) or "no folders"
        raise no_sequences(
            "folder", root, names, "expected rgb/*.png there or in <seq>/rgb/ per sequence"
        )
    return found


def frame_count(root: Path, sequence: str) -> int:
    """Frames of ``sequence``, by the reader's own listing."""
    return len(_frames(_seq_dir(root, sequence)))


def _default_K(height: int, width: int) -> np.ndarray:
    """The benchmark's intrinsics divided by (W, H): [3, 3], multiplied by a frame's size."""
    from ut3_gym.world.render import Renderer

    return Renderer(height, width).K / np.array([[width], [height], [1.0]])


def read(
    root: Path, sequence: str, length: int | None, source: RecordedSource, height: int, width: int
) -> RawSequence:
    """The first ``length`` frames of ``sequence`` at the recorded resolution."""
    seq = _seq_dir(root, sequence)
    rgb_dir = seq / "rgb"
    frames = _frames(seq)
    if not frames:
        raise RecordedDataError(f"no frames *.png in {rgb_dir}")
    recorded = len(frames)  # poses.txt pairs its lines with these, in order
    frames = frames[:length] if length is not None else frames
    rgb: list[np.ndarray] = []
    depth: list[np.ndarray | None] = []
    pngs = 0  # frames whose depth is a 16-bit PNG (the only depth depth_scale scales)
    for p in frames:
        img = append_frame(rgb, read_bytes(p), str(p))
        npy, png = seq / "depth" / f"{p.stem}.npy", seq / "depth" / f"{p.stem}.png"
        d = None
        if npy.exists() and png.exists():
            raise RecordedDataError(f"{npy} and {png.name} both exist; keep one depth per frame")
        if npy.exists():
            d = read_npy(npy, img.shape[:2])
        elif png.exists():
            scale = 1.0 / 256.0 if source.depth_scale is None else source.depth_scale
            d = read_depth_png16(png, img.shape[:2], scale)
            pngs += 1
        depth.append(d)
    if source.depth_scale is not None and not pngs:  # .npy depth is in metres: never scaled
        raise RecordedDataError(
            f"depth_scale = {source.depth_scale!r} is given, but {seq / 'depth'} holds no "
            "16-bit PNG depth it would scale (.npy depth is in metres): leave depth_scale out"
        )
    n = len(rgb)
    poses = np.full((n, 4, 4), np.nan)
    pose_path = seq / "poses.txt"
    if pose_path.exists():  # a folder or a FIFO of that name is refused when read
        lines = [ln for ln in read_text(pose_path).splitlines() if ln.strip()]
        if len(lines) != recorded:  # a missing frame or an extra line would shift every pose
            raise RecordedDataError(
                f"{pose_path} has {len(lines)} poses for the {recorded} frames of {rgb_dir}; "
                "give one line per frame, in the frames' order"
            )
        for i, line in enumerate(lines[:n]):
            v = numbers(line, f"{pose_path} line {i + 1}")
            if v.size not in (12, 16):
                raise RecordedDataError(
                    f"{pose_path} line {i + 1} has {v.size} numbers, not 12 (3 × 4) or 16 (4 × 4)"
                )
            if np.isnan(v).all():  # an unknown pose: 12 or 16 nan
                continue
            poses[i] = np.eye(4)
            poses[i][: v.size // 4] = v.reshape(-1, 4)
    K_path = seq / "K.txt"
    h, w = rgb[0].shape[:2]
    if K_path.exists():
        K = read_matrix(K_path, (3, 3))
    else:
        K = _default_K(height, width) * [[w], [h], [1.0]]
    return RawSequence(
        rgb, depth, K, poses, [UNKNOWN_KIND] * n, np.full(n, np.nan, np.float32), sparse=False
    )


@checked
def write_folder(
    stream, root: str | Path, depth_format: str = "npy", depth_scale: float = 1.0 / 256.0
) -> Path:
    """Write ``stream`` as a plain folder (``rgb/``, ``depth/``, ``poses.txt``, ``K.txt``)."""
    root = Path(root)
    if depth_format not in ("npy", "png"):
        raise ValueError(f"depth_format must be 'npy' or 'png', got {depth_format!r}")
    if not 0 < depth_scale < float("inf"):  # a number: @checked; 0 had written 65535 everywhere
        raise ValueError(f"write_folder: depth_scale = {depth_scale!r}; valid: finite and > 0 [m]")
    outputs = [root / n for n in ("rgb", "depth", "poses.txt", "K.txt")]
    check_export(stream, outputs, "write_folder")
    valid = np.asarray(stream.depth)[np.asarray(stream.valid)]
    with np.errstate(all="ignore"):  # a scale of 1e-300 gives inf units: refused below
        units = valid / depth_scale
    if depth_format == "png" and valid.size and not (units.min() >= 1 and units.max() <= 65535):
        raise ValueError(  # 1e-300 had written 65535 everywhere, 1e300 no valid depth at all
            f"write_folder: depth_scale = {depth_scale:g} m stores depths of {valid.min():.3g} … "
            f"{valid.max():.3g} m as {units.min():.3g} … {units.max():.3g}; valid: a scale at "
            "which they fit 16-bit PNGs (1 … 65535 units)"
        )
    (root / "depth").mkdir(parents=True, exist_ok=True)
    for t in range(len(stream)):
        name = f"{t:06d}"
        write_png(root / "rgb" / f"{name}.png", bgr(stream.rgb[t]))
        d = np.where(stream.valid[t], stream.depth[t], 0.0)
        if depth_format == "npy":
            np.save(root / "depth" / f"{name}.npy", d.astype(np.float32))
        else:
            v = np.clip(np.round(d / depth_scale), 0, 65535).astype(np.uint16)
            write_png(root / "depth" / f"{name}.png", v)
    lines = [
        " ".join(repr(float(x)) for x in p[:3].ravel()) for p in stream.poses.astype(np.float64)
    ]
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "K.txt").write_text(
        "\n".join(" ".join(repr(float(x)) for x in r) for r in stream.K) + "\n"
    )
    return root


FORMAT = register_format(
    Format("folder", sequences, frame_count, read, write_folder, scaled_depth=True)
)
