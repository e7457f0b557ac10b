"""Exact column ray casting of a :class:`~ut3_gym.world.scene.Scene` from a yawing camera.

The camera has no pitch or roll, so every image column is a vertical plane of rays that shares
one horizontal direction. Each column is first cast in the ground plane against the boxes'
footprints (a 2-D slab test, [W, N]); the first ``M`` footprints it crosses are then resolved per
pixel in height (side face, top or bottom, [H, W, M]). Ground hits are analytic: a pixel row v
below the horizon meets the road at z = f_y·h / (v − c_y). Depth is the camera z-coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ut3_gym._internal.schema import BOUNDS, whole
from ut3_gym.world.scene import (
    BUILDING,
    CAMERA_HEIGHT,
    CAR,
    LAMP,
    ROAD,
    ROAD_HALF_WIDTH,
    SIDEWALK,
    SKY,
    TREE,
    VERGE,
    Scene,
)

MAX_DEPTH = 80.0
"""[m] Depth beyond which pixels are invalid (and the renderer stops caring)."""
MAX_HITS = 10
"""Footprints resolved per column; more lie behind a full-height façade in practice."""

# Face ids of a hit.
FACE_GROUND, FACE_SIDE_X, FACE_SIDE_Z, FACE_TOP, FACE_BOTTOM, FACE_SKY = range(6)


def _check_size(height: Any, width: Any, name: str) -> None:
    """Raise ``ValueError`` unless ``height`` and ``width`` are whole numbers of pixels in 1 …
    ``BOUNDS["frame_side"]`` (by hand, cheaply: ``intrinsics(nan, 4)`` had been a NaN matrix,
    ``Renderer(0, 0)`` numpy's zero-size error)."""
    top = int(BOUNDS["frame_side"].hi)
    for label, v in (("height", height), ("width", width)):
        if not whole(v) or not 1 <= v <= top:
            raise ValueError(f"{name}: {label} = {v!r}; valid: an integer in 1 … {top} px")


def intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI-like pinhole K [3, 3] (float32) scaled to ``height`` × ``width`` pixels (whole
    numbers in 1 … ``BOUNDS["frame_side"]``: a ``ValueError`` if not).

    Normalized K = [[0.58, 0, 0.5], [0, 1.92, 0.5]] (monodepth2's KITTI intrinsics); pixel
    coordinates are integer indices (column u, row v), so c_x = 0.5·W and c_y = 0.5·H.
    """
    _check_size(height, width, "intrinsics")
    return np.array(
        [[0.58 * width, 0.0, 0.5 * width], [0.0, 1.92 * height, 0.5 * height], [0.0, 0.0, 1.0]],
        dtype=np.float32,
    )


@dataclass
class Render:
    """One rendered frame, before any domain shift. Arrays are [H, W] unless noted."""

    albedo: np.ndarray
    """[H, W, 3] float32 surface colour in [0, 1] before lighting."""
    shade: np.ndarray
    """[H, W] float32 daylight shading factor (sun and sky on the face's orientation)."""
    emissive: np.ndarray
    """[H, W, 3] float32 light emitted at night (lit windows, lamp heads, tail lights)."""
    depth: np.ndarray
    """[H, W] float32 z-depth [m]; ``inf`` for sky."""
    ray: np.ndarray
    """[H, W] float32 distance along the ray [m] (ℓ = z·‖K⁻¹p‖); ``inf`` for sky."""
    material: np.ndarray
    """[H, W] int8 material id (see :mod:`ut3_gym.world.scene`)."""
    face: np.ndarray
    """[H, W] int8 face id (ground, side-x, side-z, top, bottom, sky)."""
    points: np.ndarray
    """[H, W, 3] float32 world position (x, h, z) of the hit [m]; h is height above ground."""

    def day(self, sky: np.ndarray) -> np.ndarray:
        """The clear-day image [H, W, 3] in [0, 1], with a faint aerial perspective to ``sky``."""
        img = self.albedo * self.shade[..., None]
        haze = np.exp(-0.004 * np.minimum(self.ray, 1e4))[..., None]
        return (img * haze + sky * (1.0 - haze)).astype(np.float32)


def _hash(*ints: Any) -> Any:
    """Deterministic per-cell noise in [0, 1) from integer lattice coordinates."""
    h: Any = np.uint32(2166136261)
    for k, i in enumerate(ints):
        h = (
            h ^ (np.asarray(i).astype(np.int64).astype(np.uint32) * np.uint32(0x9E3779B1 + 2 * k))
        ) * np.uint32(16777619)
        h = h ^ (h >> np.uint32(15))
    h = h * np.uint32(0x85EBCA6B)
    h = h ^ (h >> np.uint32(13))
    return (h.astype(np.float32) / np.float32(4294967296.0)).astype(np.float32)


class Renderer:
    """Renders a scene at a fixed resolution (``height`` × ``width`` px, whole numbers in 1 …
    ``BOUNDS["frame_side"]``); per-pixel ray constants are computed once."""

    def __init__(self, height: int, width: int) -> None:
        _check_size(height, width, "Renderer")
        self.height, self.width = height, width
        self.K = intrinsics(height, width)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        self.a = ((np.arange(width, dtype=np.float32) - cx) / fx).astype(np.float32)  # [W]
        self.b = ((np.arange(height, dtype=np.float32) - cy) / fy).astype(np.float32)  # [H]
        self.ray_norm = np.sqrt(1.0 + self.a[None, :] ** 2 + self.b[:, None] ** 2).astype(
            np.float32
        )
        with np.errstate(divide="ignore"):
            ground = np.where(self.b > 0, CAMERA_HEIGHT / np.where(self.b > 0, self.b, 1.0), np.inf)
        self.ground_z = ground.astype(np.float32)  # [H]
        bs = np.where(np.abs(self.b) < 1e-9, 1e-9, self.b).astype(np.float32)
        self.inv_b = (1.0 / bs).astype(np.float32)  # [H]
        # Daylight sky [H, 1, 3]: pale at the horizon, deeper blue above.
        t = np.clip(-self.b / max(1e-6, float(-self.b.min())), 0.0, 1.0)[:, None, None]
        horizon = np.array([0.78, 0.84, 0.92], np.float32)
        zenith = np.array([0.42, 0.58, 0.86], np.float32)
        self.sky = (horizon * (1 - t) + zenith * t).astype(np.float32)

    def cast(self, scene: Scene, cam_x: float, cam_z: float, yaw: float) -> Render:
        """Render the scene from camera position (``cam_x``, −1.65, ``cam_z``) [m], ``yaw`` [rad].

        Yaw rotates the optical axis from +Z towards +X.
        """
        H, W = self.height, self.width
        c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        dx = self.a * c + s  # [W], world x per metre of z-depth
        dz = -self.a * s + c  # [W]
        # Cull boxes outside the view range (behind, beyond 80 m, far sideways).
        lo, hi = scene.lo, scene.hi
        keep = (hi[:, 2] > cam_z - 2.0) & (lo[:, 2] < cam_z + MAX_DEPTH + 10.0)
        idx = np.nonzero(keep)[0]
        lo, hi = lo[idx], hi[idx]
        if len(idx) == 0:  # nothing to hit but the ground: a dummy box far behind the camera
            idx = np.zeros(1, dtype=np.int64)
            lo = np.array([[0.0, 0.0, -1e6]], np.float32)
            hi = np.array([[0.0, 0.0, -1e6]], np.float32)
        inv_dx = 1.0 / np.where(np.abs(dx) < 1e-9, 1e-9, dx)
        inv_dz = 1.0 / np.where(np.abs(dz) < 1e-9, 1e-9, dz)
        tx0 = (lo[None, :, 0] - cam_x) * inv_dx[:, None]  # [W, N]
        tx1 = (hi[None, :, 0] - cam_x) * inv_dx[:, None]
        tz0 = (lo[None, :, 2] - cam_z) * inv_dz[:, None]
        tz1 = (hi[None, :, 2] - cam_z) * inv_dz[:, None]
        txn, txf = np.minimum(tx0, tx1), np.maximum(tx0, tx1)
        tzn, tzf = np.minimum(tz0, tz1), np.maximum(tz0, tz1)
        tn, tf = np.maximum(txn, tzn), np.minimum(txf, tzf)
        hit = (tn <= tf) & (tf > 1e-3) & (tn < MAX_DEPTH + 20.0)
        tn = np.where(hit, np.maximum(tn, 1e-3), np.inf).astype(np.float32)
        m = min(MAX_HITS, tn.shape[1])
        order = (
            np.argpartition(tn, m - 1, axis=1)[:, :m] if tn.shape[1] > m else np.argsort(tn, axis=1)
        )
        cols = np.arange(W)[:, None]
        tn_m, tf_m = tn[cols, order], tf[cols, order]  # [W, M]
        face_m = np.where(txn[cols, order] > tzn[cols, order], FACE_SIDE_X, FACE_SIDE_Z)
        h0 = lo[order, 1]  # [W, M]
        h1 = hi[order, 1]
        # Per pixel: height of the ray where it enters the footprint.
        b = self.b[:, None, None]  # [H, 1, 1]
        inv_b = self.inv_b[:, None, None]
        with np.errstate(invalid="ignore"):  # inf·0 on the horizon row is a miss either way
            hn = CAMERA_HEIGHT - tn_m[None] * b  # [H, W, M]
        side = (hn >= h0[None]) & (hn <= h1[None])
        t_top = (CAMERA_HEIGHT - h1[None]) * inv_b
        top = (hn > h1[None]) & (b > 0) & (t_top <= tf_m[None])
        t_bot = (CAMERA_HEIGHT - h0[None]) * inv_b
        bot = (hn < h0[None]) & (b < 0) & (t_bot <= tf_m[None]) & (t_bot > 0)
        t_hit = np.where(side, tn_m[None], np.where(top, t_top, np.where(bot, t_bot, np.inf)))
        j = np.argmin(t_hit, axis=2)  # [H, W]
        z_obj = np.take_along_axis(t_hit, j[..., None], axis=2)[..., 0]
        obj = idx[order[np.arange(W)[None, :], j]]  # [H, W] global box index
        face = np.where(
            np.take_along_axis(side, j[..., None], axis=2)[..., 0],
            face_m[np.arange(W)[None, :], j],
            np.where(np.take_along_axis(top, j[..., None], axis=2)[..., 0], FACE_TOP, FACE_BOTTOM),
        )
        z_ground = np.broadcast_to(self.ground_z[:, None], (H, W))
        is_obj = z_obj < z_ground
        depth = np.where(is_obj, z_obj, z_ground).astype(np.float32)
        is_sky = ~np.isfinite(depth) | (depth > 1e4)
        depth = np.where(is_sky, np.inf, depth).astype(np.float32)
        face = np.where(is_obj, face, np.where(is_sky, FACE_SKY, FACE_GROUND)).astype(np.int8)
        zc = np.where(is_sky, 0.0, depth)
        px = cam_x + zc * dx[None, :]
        pz = cam_z + zc * dz[None, :]
        ph = CAMERA_HEIGHT - zc * self.b[:, None]
        points = np.stack([px, ph, pz], axis=-1).astype(np.float32)
        albedo, material, emissive = self._materials(
            scene, obj, is_obj, is_sky, face, px, ph, pz, dx, dz
        )
        shade = self._shade(face, obj, scene, dx)
        return Render(
            albedo=albedo,
            shade=shade,
            emissive=emissive,
            depth=depth,
            ray=(depth * self.ray_norm).astype(np.float32),
            material=material,
            face=face,
            points=points,
        )

    def _shade(self, face: np.ndarray, obj: np.ndarray, scene: Scene, dx: np.ndarray) -> np.ndarray:
        """Sun-and-sky shading per face orientation (sun high, from the right and ahead)."""
        shade = np.full(face.shape, 0.9, dtype=np.float32)  # ground
        # Side faces parallel to the road: the face normal points to the road axis.
        cx = 0.5 * (scene.lo[obj, 0] + scene.hi[obj, 0])
        normal_pos = cx < 0  # box on the left: its visible face points to +x
        shade = np.where(face == FACE_SIDE_X, np.where(normal_pos, 0.95, 0.62), shade)
        shade = np.where(face == FACE_SIDE_Z, 0.78, shade)
        shade = np.where(face == FACE_TOP, 1.0, shade)
        shade = np.where(face == FACE_BOTTOM, 0.35, shade)
        return np.where(face == FACE_SKY, 1.0, shade).astype(np.float32)

    def _materials(
        self,
        scene: Scene,
        obj: np.ndarray,
        is_obj: np.ndarray,
        is_sky: np.ndarray,
        face: np.ndarray,
        px: np.ndarray,
        ph: np.ndarray,
        pz: np.ndarray,
        dx: np.ndarray,
        dz: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        H, W = obj.shape
        mat = np.where(is_obj, scene.material[obj], ROAD)
        ax = np.abs(px)
        mat = np.where(~is_obj & (ax > ROAD_HALF_WIDTH), SIDEWALK, mat)
        mat = np.where(~is_obj & (ax > ROAD_HALF_WIDTH + 3.2), VERGE, mat)
        mat = np.where(is_sky, SKY, mat).astype(np.int8)
        albedo = np.empty((H, W, 3), dtype=np.float32)
        emissive = np.zeros((H, W, 3), dtype=np.float32)

        # Ground: asphalt with grain and patches, lane markings; sidewalk tiles; verge.
        fine = _hash(np.floor(px * 3.0), np.floor(pz * 3.0))
        coarse = _hash(np.floor(px * 0.5) + 7, np.floor(pz * 0.5) + 11)
        road = 0.30 + 0.10 * (fine - 0.5) + 0.07 * (coarse - 0.5)
        dash = (np.abs(px) < 0.08) & (np.mod(pz, 9.0) < 3.0)
        edge = np.abs(ax - 3.65) < 0.07
        road = np.where(dash | edge, 0.85, road)
        tile = (np.mod(px, 1.2) < 0.05) | (np.mod(pz, 1.2) < 0.05)
        walk = 0.58 + 0.06 * (fine - 0.5) - 0.15 * tile
        curb = np.abs(ax - ROAD_HALF_WIDTH) < 0.12
        walk = np.where(curb, 0.75, walk)
        verge = scene.verge_colors[scene.district_at(pz)] * (0.8 + 0.4 * coarse[..., None])
        verge = verge * (0.85 + 0.3 * fine[..., None])
        g = np.where(mat == ROAD, road, walk)[..., None] * np.array([1.0, 1.0, 1.02], np.float32)
        albedo[:] = np.where((mat == VERGE)[..., None], verge, g)

        # Boxes: base colour with texture.
        base = scene.color[obj]  # [H, W, 3]
        param = scene.param[obj]  # [H, W, 4]
        along = np.where(face == FACE_SIDE_X, pz, px)
        seed = param[..., 3]
        # Buildings: window grid, floor lines, plaster grain.
        spacing = np.maximum(param[..., 0], 1.0)
        floor = np.maximum(param[..., 1], 1.0)
        frac = param[..., 2]
        col = np.floor(along / spacing)
        row = np.floor(ph / floor)
        fs = along / spacing - col
        fh = ph / floor - row
        top_h = scene.hi[obj, 1]
        window = (np.abs(fs - 0.5) < frac / 2) & (fh > 0.28) & (fh < 0.82) & (ph < top_h - 0.6)
        window &= (face == FACE_SIDE_X) | (face == FACE_SIDE_Z)
        cell = _hash(col, row, seed)
        grain = _hash(np.floor(along * 4.0), np.floor(ph * 4.0), seed)
        wall = base * (0.92 + 0.16 * grain[..., None])
        wall = np.where(((fh < 0.06) & (face != FACE_TOP))[..., None], wall * 0.8, wall)
        glass = np.stack([0.12 + 0.2 * cell, 0.15 + 0.2 * cell, 0.2 + 0.22 * cell], axis=-1)
        bld = np.where(window[..., None], glass, wall)
        bld = np.where((face == FACE_TOP)[..., None], base * 0.7, bld)
        lit = window & (cell > 0.55)
        # Cars: glass band on top, dark wheels and bumper, red tail lights on the rear face.
        h_top = scene.hi[obj, 1]
        car = np.where(((ph > h_top - 0.5) & (face != FACE_TOP))[..., None], np.float32(0.12), base)
        car = np.where((ph < 0.45)[..., None], np.float32(0.07), car)
        lat = np.abs(px - 0.5 * (scene.lo[obj, 0] + scene.hi[obj, 0]))
        tail = (face == FACE_SIDE_Z) & (ph > 0.72) & (ph < 0.95) & (lat > 0.55)
        car = np.where(tail[..., None], np.array([0.7, 0.05, 0.05], np.float32), car)
        # Trees: leafy noise on crowns, bark on trunks.
        leaf = _hash(np.floor(along * 5.0), np.floor(ph * 5.0), seed + 3)
        tree = base * (0.7 + 0.6 * leaf[..., None])

        box = np.where((mat == BUILDING)[..., None], bld, base)
        box = np.where((mat == CAR)[..., None], car, box)
        box = np.where((mat == TREE)[..., None], tree, box)
        albedo = np.where(is_obj[..., None], box, albedo)
        albedo = np.where(is_sky[..., None], self.sky, albedo).astype(np.float32)

        warm = np.array([1.0, 0.82, 0.5], np.float32)
        emissive = np.where(
            (lit & (mat == BUILDING))[..., None], warm * (0.5 + 0.5 * cell[..., None]), emissive
        )
        emissive = np.where(
            (mat == LAMP)[..., None] & (face == FACE_BOTTOM)[..., None], warm * 3.0, emissive
        )
        emissive = np.where(
            (mat == LAMP)[..., None] & (face != FACE_BOTTOM)[..., None], warm * 1.2, emissive
        )
        emissive = np.where(
            (tail & (mat == CAR))[..., None], np.array([1.0, 0.1, 0.05], np.float32), emissive
        )
        return np.clip(albedo, 0.0, 1.0), mat, emissive.astype(np.float32)
