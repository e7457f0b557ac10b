"""The one matplotlib set-up: a file backend (no display is needed or opened) and the project's
colormaps, one per quantity, so every picture shows a quantity the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.files import atomic_write

COLORMAPS = {
    "depth": "magma",  # near bright on log depth (contact sheets, the env's frame)
    "depth_bar": "magma_r",  # the depth colour bar's scale (far at the top)
    "sigma": "viridis",  # the S-head's σ
    "error": "inferno",  # a per-pixel depth error
}
"""Quantity → matplotlib colormap name."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg (file) backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colormap(quantity: str) -> Any:
    """The colormap of ``quantity`` (a key of :data:`COLORMAPS`)."""
    import matplotlib

    return matplotlib.colormaps[COLORMAPS[quantity]]


def colorize(quantity: str, x: np.ndarray) -> np.ndarray:
    """``x`` ∈ [0, 1] [H, W] → float RGB [H, W, 3] in [0, 1] under ``quantity``'s colormap."""
    return colormap(quantity)(x)[..., :3]


PNG_SOFTWARE = "ut3-gym"
"""The ``Software`` text chunk of every PNG the project writes: how a rerun tells its own
earlier picture (which it replaces) from a user's file of the same name (which it refuses)."""


def is_own_png(path: str | Path) -> bool:
    """Whether ``path`` is a PNG that :func:`save_png` wrote (reads its first 4 kB)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    chunk = b"tEXtSoftware\x00" + PNG_SOFTWARE.encode()
    return head.startswith(b"\x89PNG\r\n\x1a\n") and chunk in head


def png_path(path: str | Path) -> Path:
    """``path`` as a ``Path`` when it ends in ``.png``; a ``ValueError`` otherwise (a picture
    under ``notes.txt`` would hide what it is). Drawing functions call it first, before any
    work."""
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"{out}: a picture is written as a .png file; give a path ending in .png")
    return out


def save_png(fig: Any, path: str | Path, **savefig: Any) -> Path:
    """Write ``fig`` to ``path`` as a PNG and close it. Written whole or not at all (a
    temporary file and a rename, :func:`~ut3_gym._internal.files.atomic_write`): a link at
    ``path`` is replaced by the picture, never written through to the file it names. The PNG
    carries :data:`PNG_SOFTWARE` (:func:`is_own_png`). ``path`` ends in ``.png`` (a ``ValueError``
    otherwise: a picture under ``notes.txt`` would hide what it is)."""
    try:
        out = png_path(path)
    except ValueError:
        pyplot().close(fig)
        raise
    savefig["metadata"] = {**savefig.get("metadata", {}), "Software": PNG_SOFTWARE}
    try:
        atomic_write(out, lambda f: fig.savefig(f, format="png", **savefig), suffix=".png")
    finally:
        pyplot().close(fig)
    return out
