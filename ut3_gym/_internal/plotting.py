"""The one matplotlib set-up: a file backend (no display is needed or opened) and the project's
colormaps, one per quantity, so every picture shows a quantity the same way."""

from __future__ import annotations

from typing import Any

import numpy as np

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
