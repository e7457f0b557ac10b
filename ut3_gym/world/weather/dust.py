"""A dust haze (a *near* shift): Koschmieder's law, as fog, with mineral dust's optics.

I_c = J_c·t_c + A_c·(1 − t_c), t_c = exp(−β_c·ℓ), β_c = β·(λ_c / 550 nm)^(−α), β = β_max·s.
Dust particles are large (Ångström exponent α ≈ 0.25, far below haze's ≈ 1.3) and their iron
oxides absorb blue, so the airlight is ochre rather than fog's gray, and the sun's direct light
dims (the scene is lit through the dust layer: J·(1 − d·s)). Constants in ``docs/DESIGN.md``.
"""

from __future__ import annotations

import numpy as np

from ut3_gym.world.shifts import Shift, ShiftFrame, register_shift

DUST_BETA_MAX = 0.08
"""[1/m] Extinction at 550 nm at s = 1 (visibility ln 20 / β ≈ 37 m: a severe dust storm)."""
ANGSTROM = 0.25
"""[-] Ångström exponent of mineral dust extinction (coarse particles: nearly neutral)."""
WAVELENGTHS = (610.0, 550.0, 465.0)
"""[nm] Effective wavelengths of the camera's R, G, B channels."""
DUST_AIRLIGHT = (0.80, 0.64, 0.44)
"""[-] Ochre airlight (R, G, B) at the stream's mean airlight: blue absorbed by iron oxides."""
DIMMING = 0.3
"""[-] Fraction of the direct light lost through the dust layer at s = 1."""


def dust(rgb: np.ndarray, ray: np.ndarray, s: float, airlight: float = 0.8) -> np.ndarray:
    """A dust haze on ``rgb``.

    Args:
        rgb: [H, W, 3] clear image J in [0, 1].
        ray: [H, W] distance along the ray ℓ [m]; ``inf`` (sky) gives pure airlight.
        s: intensity in [0, 1].
        airlight: the stream's airlight draw (0.72–0.88); scales the ochre airlight by
            ``airlight / 0.8``.
    """
    if s <= 0.0:
        return rgb
    beta = DUST_BETA_MAX * s * (np.array(WAVELENGTHS) / 550.0) ** (-ANGSTROM)  # [3]
    ell = np.minimum(ray, 1e4)[..., None]
    t = np.exp(-ell * beta.astype(np.float32)).astype(np.float32)
    a = (np.array(DUST_AIRLIGHT) * (airlight / 0.8)).astype(np.float32)
    lit = rgb * np.float32(1.0 - DIMMING * s)
    return np.clip(lit * t + a * (1.0 - t), 0.0, 1.0).astype(np.float32)


def _apply(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator) -> np.ndarray:
    return dust(rgb, f.render.ray, s, f.airlight)


def _recorded(weather: str, tod: str) -> float | None:
    """A recorded frame labelled ``dust``/``sand``/``haze``: heavy 1, light ⅓, else ⅔."""
    if not any(w in weather for w in ("dust", "sand", "haze")):
        return None
    return 1.0 if "heavy" in weather else 1.0 / 3.0 if "light" in weather else 2.0 / 3.0


SHIFT = register_shift(Shift("dust", _apply, _recorded))
