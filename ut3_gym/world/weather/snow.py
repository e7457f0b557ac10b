"""Snowfall (a *far* shift): falling flakes, settling snow and a bright veil.

What is modeled (constants below, their sources in ``docs/DESIGN.md``):

- **Settling snow**: upward faces (the ground, box tops) whiten towards snow's albedo as the
  cover c = s^1.5 grows, patchy where tyres and feet clear it (road less than sidewalk and verge),
  lit by the face's daylight shading; the sky turns a flat overcast white.
- **Veil**: Koschmieder's law with snowfall's extinction β = β_max·s and a bright airlight.
- **Flakes**: N = N_max·s flakes per frame at depths d ∈ [0.3, 15] m (uniform in 1/d), each a
  disc of diameter D = 5–12 mm imaged at r = f·D / (2d) px, drawn only in front of the scene;
  flakes nearer than the focus distance are defocused into faint, wide discs (circle of
  confusion ∝ 1/d − 1/d_focus), as falling snow looks to a dashcam.
"""

from __future__ import annotations

import cv2
import numpy as np

from ut3_gym.world.render import FACE_GROUND, FACE_TOP, intrinsics
from ut3_gym.world.scene import ROAD, SKY
from ut3_gym.world.shifts import Shift, ShiftFrame, register_shift

SNOW_ALBEDO = (0.90, 0.92, 0.95)
"""[-] Albedo of fresh snow (0.8–0.95) with a faint blue cast."""
SNOW_BETA_MAX = 0.035
"""[1/m] Extinction at s = 1: heavy snowfall, visibility ln 20 / β ≈ 85 m."""
SNOW_AIRLIGHT = 0.9
"""[-] The veil's airlight: overcast light scattered by snow."""
FLAKES_MAX = 450
"""[flakes per frame] Flakes in view at s = 1."""
FLAKE_DIAMETER = (0.005, 0.012)
"""[m] Snowflake diameters (aggregates of a few mm to ≈ 1 cm)."""
FOCUS = 2.0
"""[m] Distance below which a flake is out of focus."""
ROAD_CLEARING = 0.45
"""[-] Fraction of the road's cover that traffic clears."""


def snow(
    rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator, fx: float
) -> np.ndarray:
    """Snowfall of intensity ``s`` on ``rgb``.

    Args:
        rgb: [H, W, 3] clear image in [0, 1].
        f: the frame's geometry and conditions.
        s: intensity in [0, 1].
        rng: source of the flakes.
        fx: [px] horizontal focal length.
    """
    if s <= 0.0:
        return rgb
    r = f.render
    H, W = r.depth.shape
    up = (r.face == FACE_GROUND) | (r.face == FACE_TOP)
    x, z = r.points[..., 0], r.points[..., 2]
    patch = 0.5 + 0.5 * np.sin(1.7 * x + 2.3 * np.sin(0.9 * z)) * np.cos(1.1 * z + 0.6 * x)
    cover = s**1.5 * np.clip(0.55 + 0.6 * patch, 0.0, 1.0)
    cover = np.where(r.material == ROAD, cover * (1.0 - ROAD_CLEARING), cover)
    cover = np.where(up & (r.material != SKY), cover, 0.0)[..., None].astype(np.float32)
    white = np.array(SNOW_ALBEDO, np.float32) * (0.35 + 0.65 * r.shade[..., None])
    out = rgb * np.float32(1.0 - 0.25 * s)  # overcast: less direct light
    out = out * (1.0 - cover) + white * cover
    sky = (r.material == SKY)[..., None]
    out = np.where(sky, out * (1.0 - 0.7 * s) + np.float32(0.85) * 0.7 * s, out)
    t = np.exp(-SNOW_BETA_MAX * s * np.minimum(r.ray, 1e4))[..., None].astype(np.float32)
    out = out * t + np.float32(SNOW_AIRLIGHT) * (1.0 - t)
    # Flakes: sharp discs beyond the focus distance, faint wide blurs nearer.
    n = round(FLAKES_MAX * s)
    if n:
        u = rng.uniform(0, W, n)
        v = rng.uniform(0, H, n)
        d = 1.0 / rng.uniform(1.0 / 15.0, 1.0 / 0.3, n)
        diameter = rng.uniform(*FLAKE_DIAMETER, n)
        scene = r.depth[np.clip(v.astype(int), 0, H - 1), np.clip(u.astype(int), 0, W - 1)]
        front = d < np.where(np.isfinite(scene) & (scene > 0), scene, np.inf)
        radius = fx * diameter / (2.0 * d)
        blur = np.maximum(0.0, 1.0 / d - 1.0 / FOCUS) * 2.5 * (H / 64.0)  # [px] defocus
        sharp = np.zeros((H, W), np.float32)
        soft: np.ndarray = np.zeros((H, W), np.float32)
        for i in np.flatnonzero(front):
            centre = (round(u[i]), round(v[i]))
            if blur[i] < 1.0:
                rad = max(1, round(radius[i]))
                cv2.circle(sharp, centre, rad, min(1.0, 0.5 + radius[i]), -1, cv2.LINE_AA)
            else:
                rad = round(radius[i] + blur[i])
                cv2.circle(soft, centre, rad, float(np.clip(0.9 / (1 + blur[i]), 0.1, 0.5)), -1)
        if soft.any():
            soft = cv2.GaussianBlur(soft, (0, 0), sigmaX=1.5)
        layer = np.clip(np.maximum(sharp, soft), 0.0, 1.0)[..., None]
        out = out * (1.0 - layer) + np.float32(0.95) * layer
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _apply(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator) -> np.ndarray:
    H, W = f.render.depth.shape
    return snow(rgb, f, s, rng, float(intrinsics(H, W)[0, 0]))


def _recorded(weather: str, tod: str) -> float | None:
    """A recorded frame labelled ``snow``: heavy 1, light ⅓, else ⅔."""
    if "snow" not in weather:
        return None
    return 1.0 if "heavy" in weather else 1.0 / 3.0 if "light" in weather else 2.0 / 3.0


SHIFT = register_shift(Shift("snow", _apply, _recorded))
