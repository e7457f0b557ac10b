"""Contact sheets: a stream a person can read at a glance (frames, depth, intensity curve)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ut3_gym.world.render import MAX_DEPTH
from ut3_gym.world.stream import Stream


def depth_colormap(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Depth [H, W] in metres → uint8 RGB [H, W, 3] (magma on log depth, near bright).

    Invalid pixels (sky, beyond 80 m) are black.
    """
    import matplotlib

    d = np.clip(np.where(valid, depth, MAX_DEPTH), 2.0, MAX_DEPTH)
    x = np.log(MAX_DEPTH / d) / np.log(MAX_DEPTH / 2.0)
    rgb = matplotlib.colormaps["magma"](x)[..., :3]
    rgb = np.where(valid[..., None], rgb, 0.0)
    return (rgb * 255).round().astype(np.uint8)


def contact_sheet(stream: Stream, out: str | Path, n_frames: int = 6) -> Path:
    """Write a PNG: n_frames RGB frames (top), their depth (middle), the intensity curve (bottom).

    Args:
        stream: the stream to show.
        out: output path (``.png``).
        n_frames: frames sampled evenly along the stream.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = len(stream)
    idx = np.unique(np.linspace(0, T - 1, n_frames).round().astype(int))
    n = len(idx)
    fig = plt.figure(figsize=(7.2, 1.05 * n + 1.4), dpi=150)
    grid = fig.add_gridspec(n + 1, 2, height_ratios=[1] * n + [1.6], hspace=0.25, wspace=0.03)
    for r, t in enumerate(idx):
        ax = fig.add_subplot(grid[r, 0])
        ax.imshow(stream.rgb[t], interpolation="nearest")
        ax.set_ylabel(f"t={t}\n{stream.kind[t]}\ns={stream.intensity[t]:.2f}", fontsize=6)
        ax.set_xticks([])
        ax.set_yticks([])
        ax = fig.add_subplot(grid[r, 1])
        ax.imshow(depth_colormap(stream.depth[t], stream.valid[t]), interpolation="nearest")
        ax.axis("off")
        if r == 0:
            fig.axes[-2].set_title("camera frame", fontsize=7)
            ax.set_title("ground-truth depth (near bright, 2–80 m log)", fontsize=7)
    ax = fig.add_subplot(grid[n, :])
    ax.plot(np.arange(T), stream.intensity, color="tab:blue", lw=1.2)
    ax.scatter(idx, stream.intensity[idx], color="tab:red", s=8, zorder=3)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlim(0, T - 1)
    ax.set_xlabel("frame (10 fps)", fontsize=7)
    ax.set_ylabel("intensity s", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{stream.task} · seed {stream.seed} · {T} frames", fontsize=8, y=0.995)
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
