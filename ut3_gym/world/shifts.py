"""Physically modeled domain shifts, each a function of the clear image, the frame's geometry,
its intensity s ∈ [0, 1] and a generator, and the registry of shifts (:data:`SHIFTS`).

Images are float32 [H, W, 3] in [0, 1]; ``ray`` is the distance along each pixel's ray [m]
(``inf`` for sky). At s = 0 every shift returns the clear image unchanged. Physical models
(``docs/DESIGN.md``, *Physical models of the shifts*): Koschmieder's law as in Foggy
Cityscapes for fog; RoboDepth's low-light corruption (gain, γ = 2, Poisson–Gaussian noise) for
night; rain streaks, veil and wet road as in rain-rendering work on SHIFT/KITTI.

Every shift is registered with one signature, ``apply(rgb, frame, s, rng) -> rgb``, where
``frame`` (:class:`ShiftFrame`) reaches the render and everything else a shift may need (scene,
camera, ray slopes, per-stream conditions). :data:`SHIFTS` is the one table that the renderer
(:func:`ut3_gym.world.stream.render_stream`), task specs (a task's ``shift`` and
``mixed_kinds``) and the recorded-data conditions (:func:`recorded_condition`) read. Adding a
shift is one :func:`register_shift` call and one ``envs/*.toml`` naming it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ut3_gym._internal.registry import Registry
from ut3_gym.world.render import Render
from ut3_gym.world.scene import ROAD, SIDEWALK, Scene

FOG_BETA_MAX = 0.1
"""[1/m] Extinction coefficient at s = 1 (visibility ln 20 / β ≈ 30 m)."""
NIGHT_GAIN_MIN = 0.03
"""[-] Exposure at s = 1, relative to day."""
NIGHT_GAMMA_MAX = 2.0
"""[-] Tone-curve exponent at s = 1."""
POISSON_SCALE = (600.0, 30.0)
"""[photons per unit intensity] Poisson scale from light to full night (RoboDepth 10·[60 … 3])."""
GAUSS_SIGMA = (0.008, 0.038)
"""[-] Read-noise σ from light to full night (RoboDepth 0.1·[.08 … .38])."""
RAIN_BETA_MAX = 0.02
"""[1/m] Extinction of the rain veil at s = 1."""


def _lerp(a: float, b: float, s: float) -> float:
    return a + (b - a) * s


def _soft_clip(x: np.ndarray, knee: float = 0.7) -> np.ndarray:
    """Identity below ``knee``, an exponential shoulder up to 1 above it (sensor saturation)."""
    over = np.maximum(x - knee, 0.0)
    return np.where(x > knee, knee + (1.0 - knee) * (1.0 - np.exp(-over / (1.0 - knee))), x)


def fog(rgb: np.ndarray, ray: np.ndarray, s: float, airlight: float = 0.8) -> np.ndarray:
    """Koschmieder fog: I = J·t + A·(1 − t), t = exp(−β·ℓ), β = β_max·s.

    Args:
        rgb: [H, W, 3] clear image J.
        ray: [H, W] distance along the ray ℓ [m]; ``inf`` (sky) gives pure airlight.
        s: intensity in [0, 1].
        airlight: A, a bright gray.
    """
    if s <= 0.0:
        return rgb
    beta = FOG_BETA_MAX * s
    t = np.exp(-beta * np.minimum(ray, 1e4))[..., None].astype(np.float32)
    return (rgb * t + np.float32(airlight) * (1.0 - t)).astype(np.float32)


@dataclass(frozen=True)
class NightLights:
    """Light sources of a night frame."""

    lamps: np.ndarray
    """[L, 3] street-lamp positions (x, h, z) in the world [m]."""
    camera: np.ndarray
    """[3] camera position (x, h, z) [m]."""
    yaw: float
    """[rad] camera yaw."""


def night(
    rgb: np.ndarray,
    render: Render,
    lights: NightLights,
    a: np.ndarray,
    b: np.ndarray,
    s: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Day → night: tone curve to a few percent of day, headlights, street lamps, noise.

    Exposure gain g = exp(s·ln g_min) and γ = 1 + (γ_max − 1)·s darken the day image; the
    headlight cone (1/ℓ² fall-off) and lamps (1/d² with a cosine term) light the albedo; lit
    windows, lamp heads and tail lights emit; Poisson–Gaussian sensor noise grows with s.

    Args:
        rgb: [H, W, 3] clear image.
        render: the frame's geometry (albedo, emissive, points, ray).
        lights: lamp and camera positions.
        a: [W] horizontal ray slopes (u − c_x)/f_x.
        b: [H] vertical ray slopes (v − c_y)/f_y.
        s: intensity in [0, 1].
        rng: noise source.
    """
    if s <= 0.0:
        return rgb
    gain = float(np.exp(s * np.log(NIGHT_GAIN_MIN)))
    gamma = 1.0 + (NIGHT_GAMMA_MAX - 1.0) * s
    out = gain * np.power(rgb, gamma, dtype=np.float32)
    on = float(np.clip((s - 0.1) / 0.4, 0.0, 1.0))  # lights switch on as it gets dark
    if on > 0:
        ray = np.minimum(render.ray, 1e4)
        # Headlights: a dipped cone around the optical axis.
        cone = np.exp(-((a[None, :] / 0.45) ** 2) - ((b[:, None] - 0.12) / 0.14) ** 2)
        e_head = 30.0 * cone / (ray**2 + 6.0)
        # Street lamps within 60 m of the camera.
        pts = render.points
        near = np.abs(lights.lamps[:, 2] - lights.camera[2]) < 60.0
        e_lamp = np.zeros(ray.shape, dtype=np.float32)
        for lx, lh, lz in lights.lamps[near]:
            dxl, dhl, dzl = lx - pts[..., 0], lh - pts[..., 1], lz - pts[..., 2]
            d2 = dxl**2 + dhl**2 + dzl**2 + 0.25
            cos = np.clip(dhl / np.sqrt(d2), 0.15, 1.0)
            e_lamp += 18.0 * cos / d2
        sky = render.material == 0
        e = np.where(sky, 0.0, e_head + e_lamp)[..., None]
        lit = render.albedo * e * np.array([1.0, 0.92, 0.78], np.float32)
        out = _soft_clip(out + on * (lit + render.emissive))
    # Poisson–Gaussian noise on the exposed signal.
    scale = float(np.exp(_lerp(np.log(POISSON_SCALE[0]), np.log(POISSON_SCALE[1]), s)))
    sigma = _lerp(GAUSS_SIGMA[0], GAUSS_SIGMA[1], s) * s
    out = np.clip(out, 0.0, 1.0)
    noisy = rng.poisson(out * scale).astype(np.float32) / scale
    noisy += rng.normal(0.0, sigma, size=out.shape).astype(np.float32)
    return np.clip(noisy, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class RainState:
    """Per-stream rain parameters that persist across frames."""

    wind: float
    """[rad] Slant of the streaks from vertical."""
    droplets: np.ndarray
    """[D, 4] lens droplets (u0 [px], v0 [px], radius [px], drift [px/frame])."""


def draw_rain_state(rng: np.random.Generator, height: int, width: int) -> RainState:
    """Wind slant and a set of lens droplets for one stream."""
    n = 8
    drops = np.stack(
        [
            rng.uniform(0, width, n),
            rng.uniform(0, height, n),
            rng.uniform(2.5, 6.0, n),
            rng.uniform(0.05, 0.4, n),
        ],
        axis=1,
    ).astype(np.float32)
    return RainState(wind=float(rng.uniform(-0.35, 0.35)), droplets=drops)


def rain(
    rgb: np.ndarray,
    render: Render,
    b: np.ndarray,
    state: RainState,
    frame: int,
    s: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Clear → rain: overcast dimming, a weak veil, a wet road with sheen, streaks, droplets.

    Veil: I = J·e^(−βℓ) + A·(1 − e^(−βℓ)), β = 0.02·s. The road and sidewalk darken by up to
    45 % and reflect the scene above the horizon (mirror about the horizon row) with a Fresnel-like
    weight that grows towards grazing angles. Streaks: drops at depth d ∈ [0.5, 12] m with length
    ∝ 1/d and opacity ∝ 1/d, drawn only where the drop is in front of the scene. Droplets on the
    lens blur the image inside small discs.

    Args:
        rgb: [H, W, 3] clear image.
        render: the frame's geometry.
        b: [H] vertical ray slopes.
        state: wind and droplets of the stream.
        frame: frame index (droplets drift).
        s: intensity in [0, 1].
        rng: source of the streaks.
    """
    if s <= 0.0:
        return rgb
    H, W = render.depth.shape
    out = rgb * np.float32(1.0 - 0.3 * s)
    # Wet ground: darker, reflective.
    wet = (render.material == ROAD) | (render.material == SIDEWALK)
    cy = round(H / 2)
    rows = np.clip(2 * cy - np.arange(H), 0, H - 1)
    mirror = cv2.GaussianBlur(out[rows], (0, 0), sigmaX=0.8, sigmaY=1.5)
    grazing = np.clip(1.0 - b / max(float(b.max()), 1e-6), 0.0, 1.0) ** 3  # [H]
    puddle = 0.5 + 0.5 * np.sin(
        render.points[..., 2] * 0.7 + np.sin(render.points[..., 0] * 1.3) * 2
    )
    refl = (0.55 * s * grazing[:, None] * (0.4 + 0.6 * puddle))[..., None]
    ground = out * np.float32(1.0 - 0.45 * s) * (1.0 - refl) + mirror * refl
    out = np.where(wet[..., None], ground, out)
    # Veil.
    t = np.exp(-RAIN_BETA_MAX * s * np.minimum(render.ray, 1e4))[..., None]
    out = out * t + np.float32(0.62) * (1.0 - t)
    # Streaks.
    layer = np.zeros((H, W), dtype=np.float32)
    n = round(260 * s)
    if n:
        u = rng.uniform(0, W, n)
        v = rng.uniform(-4, H, n)
        d = 1.0 / rng.uniform(1.0 / 12.0, 1.0 / 0.5, n)
        scene = render.depth[np.clip(v.astype(int), 0, H - 1), np.clip(u.astype(int), 0, W - 1)]
        scene = np.where(scene > 0, scene, np.inf)
        front = d < scene
        length = np.clip(10.0 / d, 1.5, 14.0) * (H / 64.0)
        ang = state.wind + rng.normal(0, 0.05, n)
        du, dv = np.sin(ang) * length, np.cos(ang) * length
        alpha = np.clip(0.6 / d, 0.08, 0.45)
        for lo, hi in ((0.0, 0.25), (0.25, 0.4), (0.4, 1.0)):
            sel = front & (alpha >= lo) & (alpha < hi)
            if not sel.any():
                continue
            pts = np.stack([u[sel], v[sel], u[sel] + du[sel], v[sel] + dv[sel]], axis=1)
            lines = [p.reshape(2, 2).round().astype(np.int32) for p in pts]
            streak = np.zeros_like(layer)
            cv2.polylines(streak, lines, False, 1.0, thickness=1, lineType=cv2.LINE_AA)
            layer = np.maximum(layer, streak * float(alpha[sel].mean()))
    out = out * (1.0 - layer[..., None]) + np.float32(0.85) * layer[..., None]
    # Lens droplets: blurred discs.
    count = round(len(state.droplets) * s)
    if count:
        blurred = cv2.GaussianBlur(out, (0, 0), sigmaX=2.5)
        mask = np.zeros((H, W), dtype=np.float32)
        for u0, v0, r, drift in state.droplets[:count]:
            vc = (v0 + drift * frame) % (H + 2 * r) - r
            cv2.circle(mask, (round(u0), round(vc)), round(r), 1.0, -1, cv2.LINE_AA)
        soft = cv2.GaussianBlur(mask, (0, 0), sigmaX=1.0)[..., None]
        out = out * (1.0 - soft) + (blurred * 1.08) * soft
    return np.clip(out, 0.0, 1.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The registry
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ShiftFrame:
    """What a shift can reach for one frame: its geometry and the stream's conditions."""

    render: Render
    """The frame's geometry (albedo, emissive, depth, ray, material, points)."""
    scene: Scene
    """The stream's street (lamp positions and the like)."""
    camera: np.ndarray
    """[3] float32 camera position (x, h, z) [m]."""
    yaw: float
    """[rad] Camera yaw."""
    a: np.ndarray
    """[W] horizontal ray slopes (u − c_x)/f_x."""
    b: np.ndarray
    """[H] vertical ray slopes (v − c_y)/f_y."""
    frame: int
    """Frame index t in the stream."""
    airlight: float
    """[-] The stream's fog airlight A."""
    rain: RainState
    """The stream's wind and lens droplets."""


ShiftFn = Callable[[np.ndarray, ShiftFrame, float, np.random.Generator], np.ndarray]
"""``apply(rgb [H, W, 3] float32 in [0, 1], frame, s ∈ [0, 1], rng) -> rgb``."""


@dataclass(frozen=True)
class Shift:
    """One registered domain shift."""

    name: str
    """A task's ``shift`` value and the per-frame ``kind`` where s > 0, e.g. ``fog``."""
    apply: ShiftFn
    """The shift itself; at s = 0 it must return ``rgb`` unchanged."""
    recorded: Callable[[str, str], float | None] | None = None
    """(weather, time of day) attribute strings of a recorded frame (lower case) → this
    shift's intensity, or ``None`` when the frame does not show it."""
    precedence: int = 0
    """Lower first when a recorded frame shows several shifts (weather before time of day)."""


NO_SHIFT = "none"
"""A task ``shift`` that renders clear streams."""
MIXED = "mixed"
"""A task ``shift`` that visits several registered shifts (its ``mixed_kinds``)."""
SHIFTS: Registry[Shift] = Registry("shift", reserved=(NO_SHIFT, MIXED, "clear", "unknown"))
"""Registered shifts by name, in registration order."""


def register_shift(shift: Shift) -> Shift:
    """Add ``shift`` to :data:`SHIFTS` (a different shift of the same name is an error)."""
    return SHIFTS.register(shift)


def shift_fingerprint(name: str) -> str | None:
    """A hash of the module file of a shift registered from outside this package, or ``None``
    for the package's own shifts (their code is in :data:`ut3_gym.world.stream.WORLD_VERSION`
    and the tables' cell version). It enters the task's stream digest, and so the stream, table
    and trace keys: a user's shift whose code changed never reuses what its old code cached."""
    import hashlib
    import inspect

    if name in (NO_SHIFT, MIXED) or name not in SHIFTS:
        return None
    fn = SHIFTS[name].apply
    module = getattr(fn, "__module__", "") or ""
    if module == "ut3_gym" or module.startswith("ut3_gym."):  # the package's own shifts
        return None
    try:
        source = Path(inspect.getsourcefile(fn) or "").read_bytes()
    except (OSError, TypeError):
        code = getattr(fn, "__code__", None)  # no file (a REPL): the compiled code
        source = repr((code.co_code, code.co_consts)).encode() if code else repr(fn).encode()
    return hashlib.sha256(source).hexdigest()[:16]


def get_shift(name: str) -> Shift:
    """The registered shift ``name``; an unknown one names the valid ones."""
    return SHIFTS.lookup(name)


def recorded_condition(weather: str, tod: str) -> tuple[str, float] | None:
    """(kind, intensity) of the first registered shift (by precedence) that a recorded frame's
    weather and time-of-day attributes show, or ``None``."""
    for shift in sorted(SHIFTS.values(), key=lambda sh: sh.precedence):
        if shift.recorded is not None:
            level = shift.recorded(weather, tod)
            if level is not None:
                return shift.name, level
    return None


def _weather_level(word: str) -> Callable[[str, str], float | None]:
    def level(weather: str, tod: str) -> float | None:
        if word not in weather:
            return None
        if "heavy" in weather:
            return 1.0
        if "small" in weather or "light" in weather:
            return 1.0 / 3.0
        return 2.0 / 3.0

    return level


def _night_level(weather: str, tod: str) -> float | None:
    if "night" in tod:
        return 1.0
    if "dawn" in tod or "dusk" in tod:
        return 0.5
    return None


def _apply_fog(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator) -> np.ndarray:
    return fog(rgb, f.render.ray, s, f.airlight)


def _apply_night(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator):
    lights = NightLights(lamps=f.scene.lamps, camera=f.camera, yaw=f.yaw)
    return night(rgb, f.render, lights, f.a, f.b, s, rng)


def _apply_rain(rgb: np.ndarray, f: ShiftFrame, s: float, rng: np.random.Generator):
    return rain(rgb, f.render, f.b, f.rain, f.frame, s, rng)


register_shift(Shift("fog", _apply_fog, _weather_level("fog")))
register_shift(Shift("night", _apply_night, _night_level, precedence=1))
register_shift(Shift("rain", _apply_rain, _weather_level("rain")))


__all__ = [
    "MIXED",
    "NO_SHIFT",
    "SHIFTS",
    "NightLights",
    "RainState",
    "Shift",
    "ShiftFrame",
    "draw_rain_state",
    "fog",
    "get_shift",
    "night",
    "rain",
    "recorded_condition",
    "register_shift",
]
