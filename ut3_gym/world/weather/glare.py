"""A low sun in view (a *far* shift): veiling glare, flare ghosts, exposure drop, clipping.

What is modeled (constants below, their sources in ``docs/DESIGN.md``):

- **The sun** sits low ahead: azimuth ψ from the road's axis (the stream's per-stream angle
  draw, ``f.rain.wind`` ∈ [−0.35, 0.35] rad, which a glare stream does not otherwise use) and an
  elevation that sinks as s grows (e = e₀ − e₁·s); its image direction follows the camera's yaw.
- **Veiling glare** (stray light in the lens; CIE disability glare, L_veil ∝ E/θ²): a warm
  veil L = g·s·θ₀² / (θ² + θ₀²) around the sun, θ the angle from it, plus a wide halo.
- **Exposure**: the auto-exposure meters the sun and darkens the scene by up to
  ``EXPOSURE_DROP``; faces turned towards the camera are backlit and darken further.
- **Flare ghosts**: discs on the line from the sun through the image centre (internal
  reflections between lens elements), tinted, their opacity ∝ s.
- **Clipping**: the sun's disc and the veil's core saturate the sensor.
"""

from __future__ import annotations

import cv2
import numpy as np

from ut3_gym.world.render import FACE_SIDE_Z, intrinsics
from ut3_gym.world.shifts import Shift, ShiftFrame, register_shift

ELEVATION = (0.14, 0.10)
"""[rad] Sun elevation e = e₀ − e₁·s: 8° at the onset, 2.3° at s = 1."""
VEIL_GAIN = 1.1
"""[-] Veil luminance at the sun's direction, relative to full scale, at s = 1."""
VEIL_WIDTH = 0.08
"""[rad] θ₀, the veil's core half-width."""
HALO = (0.4, 0.35)
"""[-, rad] Amplitude and e-folding angle of the wide halo at s = 1."""
SUN_COLOUR = (1.0, 0.86, 0.62)
"""[-] The low sun's warm tint (R, G, B)."""
EXPOSURE_DROP = 0.6
"""[-] Fraction by which the metered exposure darkens the scene at s = 1."""
BACKLIGHT = 0.3
"""[-] Extra darkening of faces turned towards the camera (lit from behind) at s = 1."""
GHOSTS = ((-0.45, 5.0, (0.5, 0.9, 0.6)), (-0.9, 9.0, (0.6, 0.6, 1.0)), (0.55, 3.0, (1.0, 0.7, 0.4)))
"""Flare ghosts: (position along sun → centre, as a multiple of the sun's offset from the
centre; radius [px at 64 rows]; tint)."""
GHOST_ALPHA = 0.22
"""[-] A ghost's opacity at s = 1."""


def glare(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator) -> np.ndarray:
    """A low sun of intensity ``s`` in view of ``rgb`` (the generator is unused: glare has no
    noise, so its frames depend on the stream's geometry alone).

    Args:
        rgb: [H, W, 3] clear image in [0, 1].
        f: the frame's geometry, the camera's yaw and ray slopes ``a`` [W], ``b`` [H].
        s: intensity in [0, 1].
        rng: unused.
    """
    if s <= 0.0:
        return rgb
    r = f.render
    H, W = r.depth.shape
    psi = float(f.rain.wind)
    a_sun = np.tan(psi - f.yaw)  # the sun's horizontal slope in the image
    b_sun = -np.tan(ELEVATION[0] - ELEVATION[1] * s)  # above the horizon (rows grow down)
    theta = np.sqrt(
        (np.arctan(f.a)[None, :] - np.arctan(a_sun)) ** 2
        + (np.arctan(f.b)[:, None] - np.arctan(b_sun)) ** 2
    ).astype(np.float32)  # [H, W] angle from the sun (small-angle sum)
    out = rgb * np.float32(1.0 - EXPOSURE_DROP * s)
    back = (r.face == FACE_SIDE_Z)[..., None]
    out = np.where(back, out * np.float32(1.0 - BACKLIGHT * s), out)
    veil = VEIL_GAIN * s * VEIL_WIDTH**2 / (theta**2 + VEIL_WIDTH**2)
    veil = veil + HALO[0] * s * np.exp(-theta / HALO[1])
    out = out + veil[..., None] * np.array(SUN_COLOUR, np.float32)
    # Ghosts along the line through the image centre.
    K = intrinsics(H, W)
    su, sv = K[0, 2] + a_sun * K[0, 0], K[1, 2] + b_sun * K[1, 1]  # [px] the sun's image
    ghosts = np.zeros_like(out)
    for pos, radius, tint in GHOSTS:
        gu, gv = W / 2 + pos * (su - W / 2), H / 2 + pos * (sv - H / 2)
        disc = np.zeros((H, W), np.float32)
        cv2.circle(disc, (round(gu), round(gv)), round(radius * H / 64), 1.0, -1, cv2.LINE_AA)
        ghosts += cv2.GaussianBlur(disc, (0, 0), sigmaX=1.0)[..., None] * np.array(tint, np.float32)
    out = out + GHOST_ALPHA * s * ghosts
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _apply(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator) -> np.ndarray:
    return glare(rgb, f, s, rng)


SHIFT = register_shift(Shift("glare", _apply))  # recorded labels name no sun glare
