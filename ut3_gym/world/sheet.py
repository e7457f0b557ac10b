"""Contact sheets: a stream a person can read at a glance (frames, depth, intensity curve)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.plotting import (
    check_replaceable_picture,
    colorize,
    colormap,
    png_path,
    pyplot,
    save_png,
)
from ut3_gym._internal.schema import BOUNDS, whole
from ut3_gym.world.render import MAX_DEPTH
from ut3_gym.world.stream import Stream


def depth_colormap(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Depth [H, W] in metres → uint8 RGB [H, W, 3] (magma on log depth, near bright).

    Invalid pixels (sky, beyond 80 m) are black.
    """
    d = np.clip(np.where(valid, depth, MAX_DEPTH), 2.0, MAX_DEPTH)
    x = np.log(MAX_DEPTH / d) / np.log(MAX_DEPTH / 2.0)
    rgb = colorize("depth", x)
    rgb = np.where(valid[..., None], rgb, 0.0)
    return (rgb * 255).round().astype(np.uint8)


DPI = 100
"""Sheet resolution [dots per inch]."""
PIXEL_SCALE = 1.25
"""Screen pixels per stream pixel: 64×224 frames show 280 px wide, the sheet ≈ 720 px."""
DEPTH_TICKS = (2, 5, 10, 20, 40, 80)
"""[m] Colour-bar ticks of :func:`depth_colormap`'s log scale."""


def depth_colorbar(fig: Any, cax: Any, fontsize: float = 7) -> Any:
    """A colour bar on ``cax`` for :func:`depth_colormap` (log depth 2–80 m, near bright)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm

    mappable = ScalarMappable(LogNorm(2.0, MAX_DEPTH), colormap("depth_bar"))
    bar = fig.colorbar(mappable, cax=cax)
    bar.set_ticks(list(DEPTH_TICKS), labels=[str(t) for t in DEPTH_TICKS])
    bar.ax.minorticks_off()
    bar.ax.tick_params(labelsize=fontsize)
    bar.set_label("depth [m] (black: sky, > 80 m)", fontsize=fontsize)
    return bar


def contact_sheet(stream: Stream, out: str | Path, n_frames: int = 6) -> Path:
    """Write a PNG: n_frames RGB frames beside their depth, a depth colour bar, the intensity curve.

    The layout is computed from the frames' aspect ratio, so rows sit edge to edge with no empty
    band; each stream pixel is :data:`PIXEL_SCALE` sheet pixels (about a README's width).

    Args:
        stream: the stream to show.
        out: output path (a ``str`` or ``Path`` ending in ``.png``).
        n_frames: frames sampled evenly along the stream.
    """
    if not all(hasattr(stream, a) for a in ("rgb", "depth", "valid", "kind", "intensity")):
        raise TypeError(f"contact_sheet: stream is a {type(stream).__name__}; valid: a Stream")
    if not isinstance(out, str | os.PathLike):  # 5 had been pathlib's TypeError
        raise ValueError(
            f"contact_sheet: out = {out!r}; valid: a path (str or Path) ending in .png"
        )
    out = png_path(out)
    check_replaceable_picture(out)  # before the drawing
    hi = int(BOUNDS["sheet_frames"].hi)
    if not (whole(n_frames) and 1 <= n_frames <= hi) or len(stream) < 1:
        raise ValueError(
            f"contact_sheet: n_frames = {n_frames!r} of a {len(stream)}-frame stream; valid: an "
            f"integer in 1 … {hi} of a stream of ≥ 1 frame"
        )
    plt = pyplot()

    T, H, W = stream.depth.shape
    idx = np.unique(np.linspace(0, T - 1, n_frames).round().astype(int))
    n = len(idx)
    fs = 8
    # inches: left labels, two image columns, colour bar; rows of the images' aspect ratio
    left, gap, bar_gap, bar_w, right = 0.75, 0.06, 0.08, 0.12, 0.62
    img_w = W * PIXEL_SCALE / DPI
    fig_w = left + 2 * img_w + gap + bar_gap + bar_w + right
    img_h = img_w * H / W
    title_h, head_h, row_gap, curve_h, bottom = 0.3, 0.2, 0.05, 1.15, 0.45
    rows_h = n * img_h + (n - 1) * row_gap
    fig_h = title_h + head_h + rows_h + 0.35 + curve_h + bottom
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=DPI)

    def axes(x: float, y_top: float, w: float, h: float) -> Any:
        """Axes at x [in] from the left, y_top [in] from the top."""
        return fig.add_axes((x / fig_w, 1 - (y_top + h) / fig_h, w / fig_w, h / fig_h))

    top = title_h + head_h
    for r, t in enumerate(idx):
        y = top + r * (img_h + row_gap)
        ax = axes(left, y, img_w, img_h)
        ax.imshow(stream.rgb[t], interpolation="nearest", aspect="auto")
        label = f"t={t}\n{stream.kind[t]}\ns={stream.intensity[t]:.2f}"
        ax.set_ylabel(label, fontsize=fs - 1, rotation=0, ha="right", va="center")
        ax.set_xticks([])
        ax.set_yticks([])
        if r == 0:
            ax.set_title("camera frame", fontsize=fs, pad=3)
        ax = axes(left + img_w + gap, y, img_w, img_h)
        depth = depth_colormap(stream.depth[t], stream.valid[t])
        ax.imshow(depth, interpolation="nearest", aspect="auto")
        ax.set_xticks([])
        ax.set_yticks([])
        if r == 0:
            ax.set_title("ground-truth depth", fontsize=fs, pad=3)
    cax = axes(left + 2 * img_w + gap + bar_gap, top, bar_w, rows_h)
    depth_colorbar(fig, cax, fontsize=fs - 1)
    ax = axes(left, top + rows_h + 0.35, 2 * img_w + gap, curve_h)
    ax.plot(np.arange(T), stream.intensity, color="tab:blue", lw=1.2)
    ax.scatter(idx, stream.intensity[idx], color="tab:red", s=10, zorder=3, label="frames shown")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlim(0, T - 1)
    ax.set_xlabel("frame (10 fps)", fontsize=fs)
    ax.set_ylabel("intensity s", fontsize=fs)
    ax.tick_params(labelsize=fs - 1)
    ax.legend(fontsize=fs - 1, loc="upper left", frameon=False)
    ax.grid(alpha=0.3)
    fig.suptitle(
        f"{stream.task} · seed {stream.seed} · {T} frames", fontsize=fs + 1, y=1 - 0.1 / fig_h
    )
    # Written as given, whatever its suffix: the path returned is the file.
    return save_png(fig, out, pil_kwargs={"optimize": True})
