"""The one matplotlib set-up: a file backend (no display is needed or opened) and the project's
colormaps, one per quantity, so every picture shows a quantity the same way."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.files import atomic_write
from ut3_gym._internal.paths import path_kind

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
"""The mark of every picture the project writes (a PNG's ``Software`` text chunk, a GIF's
comment): how a rerun tells its own earlier picture (which it replaces) from a user's file of
the same name (which it refuses)."""


def _png_marked(head: bytes) -> bool:
    """Whether a PNG's chunks before its image data hold the text chunk ``Software`` =
    :data:`PNG_SOFTWARE`, exactly (a look-alike text, or the bytes elsewhere, is no mark)."""
    at = 8
    while at + 8 <= len(head):
        size, kind = int.from_bytes(head[at : at + 4], "big"), head[at + 4 : at + 8]
        if kind in (b"IDAT", b"IEND"):
            return False
        if (
            kind == b"tEXt"
            and head[at + 8 : at + 8 + size] == b"Software\x00" + PNG_SOFTWARE.encode()
        ):
            return True
        at += 12 + size
    return False


def _gif_marked(head: bytes) -> bool:
    """Whether a GIF's extension blocks before its first image hold the comment
    :data:`PNG_SOFTWARE`, exactly."""
    if len(head) < 13:
        return False
    at = 13 + (3 << ((head[10] & 7) + 1) if head[10] & 0x80 else 0)  # after the palette
    while at + 2 <= len(head) and head[at] == 0x21:  # an extension: label, sub-blocks, 0
        label, at, data = head[at + 1], at + 2, b""
        while at < len(head) and head[at]:
            data, at = data + head[at + 1 : at + 1 + head[at]], at + 1 + head[at]
        if label == 0xFE and data == PNG_SOFTWARE.encode():
            return True
        at += 1
    return False


def is_own_picture(path: str | Path) -> bool:
    """Whether ``path`` is a PNG or GIF the project wrote (:data:`PNG_SOFTWARE` as its
    ``Software`` chunk or its comment, in its first 4 kB); never raises."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png_marked(head)
    return head.startswith(b"GIF89a") and _gif_marked(head)


def check_replaceable_picture(path: str | Path) -> None:
    """Refuse to write a picture over a file at ``path`` that the project did not write (a
    user's PNG, a notes file, a dangling link): a ``FileExistsError`` naming it. The project's
    own earlier picture is replaced."""
    if os.path.lexists(path) and not is_own_picture(path):
        raise FileExistsError(
            f"{path} exists and no ut3-gym command wrote it ({path_kind(path)}): a picture would "
            "replace it; move it away or give another path"
        )


def png_path(path: str | Path) -> Path:
    """``path`` as a ``Path`` when it ends in ``.png``; a ``ValueError`` otherwise (a picture
    under ``notes.txt`` would hide what it is). Drawing functions call it first, before any
    work."""
    out = Path(path)
    if out.name.lower() == ".png":  # Path(".png").suffix is "": a bare suffix is no name
        raise ValueError(f"{out}: a bare '.png' is no file name; give a name such as curve.png")
    if out.suffix.lower() != ".png":
        raise ValueError(f"{out}: a picture is written as a .png file; give a path ending in .png")
    return out


def save_png(fig: Any, path: str | Path, **savefig: Any) -> Path:
    """Write ``fig`` to ``path`` as a PNG and close it. Written whole or not at all (a
    temporary file and a rename, :func:`~ut3_gym._internal.files.atomic_write`): a link at
    ``path`` to the project's own picture is replaced by the picture, never written through; any
    other file there is refused (:func:`check_replaceable_picture`). The PNG carries
    :data:`PNG_SOFTWARE` (:func:`is_own_picture`). ``path`` ends in ``.png`` (a ``ValueError``
    otherwise: a picture under ``notes.txt`` would hide what it is)."""
    try:
        out = png_path(path)
    except ValueError:
        pyplot().close(fig)
        raise
    try:
        check_replaceable_picture(out)
    except FileExistsError:
        pyplot().close(fig)
        raise
    savefig["metadata"] = {**savefig.get("metadata", {}), "Software": PNG_SOFTWARE}
    try:
        atomic_write(out, lambda f: fig.savefig(f, format="png", **savefig), suffix=".png")
    finally:
        pyplot().close(fig)
    return out
