"""Procedural street scenes: a straight road through districts of boxes.

World frame (metres): X to the right of the road's direction, Y **down** (the ground is the
plane Y = 0, the camera sits at Y = −1.65), Z along the road. Every solid is an axis-aligned box
``[x0, x1] × [h0, h1] × [z0, z1]`` where ``h`` is the height above the ground (h = −Y). Boxes are
what the column ray caster in :mod:`ut3_gym.world.render` intersects exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROAD_HALF_WIDTH = 5.5
"""[m] Half width of the carriageway (two lanes and a parking strip each side)."""
LANE_CENTER = 1.75
"""[m] Lateral position of the ego lane's centre."""
CAMERA_HEIGHT = 1.65
"""[m] Camera height above the road (KITTI)."""

# Material ids of boxes and of the ground.
SKY, ROAD, SIDEWALK, VERGE, BUILDING, CAR, POLE, TREE, LAMP = range(9)
MATERIAL_NAMES = ("sky", "road", "sidewalk", "verge", "building", "car", "pole", "tree", "lamp")


@dataclass(frozen=True)
class District:
    """Geometry and palette ranges of a district type."""

    name: str
    setback: tuple[float, float]
    """[m] Distance of façades from the road axis."""
    height: tuple[float, float]
    """[m] Building heights."""
    length: tuple[float, float]
    """[m] Building extent along the road."""
    gap: tuple[float, float]
    """[m] Gap between consecutive buildings."""
    palette: tuple[tuple[float, float, float], ...]
    """Façade base colours (RGB in [0, 1])."""
    car_prob: float
    """Probability that a parking slot holds a car."""
    tree_prob: float
    """Probability of a tree per 12 m of sidewalk."""
    floor: tuple[float, float]
    """[m] Floor height range (window rows)."""
    verge: tuple[float, float, float]
    """Colour of the ground between sidewalk and façade line (lawn, gravel)."""


DISTRICTS = (
    District(
        "downtown",
        setback=(6.5, 9.0),
        height=(12.0, 32.0),
        length=(10.0, 26.0),
        gap=(0.0, 2.0),
        palette=((0.62, 0.62, 0.60), (0.45, 0.50, 0.58), (0.70, 0.66, 0.58), (0.35, 0.38, 0.42)),
        car_prob=0.7,
        tree_prob=0.15,
        floor=(3.0, 3.6),
        verge=(0.55, 0.55, 0.53),
    ),
    District(
        "residential",
        setback=(8.0, 14.0),
        height=(5.0, 10.0),
        length=(8.0, 14.0),
        gap=(2.0, 7.0),
        palette=((0.66, 0.38, 0.30), (0.80, 0.72, 0.56), (0.86, 0.84, 0.78), (0.55, 0.60, 0.45)),
        car_prob=0.45,
        tree_prob=0.6,
        floor=(2.7, 3.1),
        verge=(0.30, 0.45, 0.22),
    ),
    District(
        "industrial",
        setback=(9.0, 16.0),
        height=(6.0, 13.0),
        length=(20.0, 40.0),
        gap=(3.0, 10.0),
        palette=((0.52, 0.54, 0.56), (0.40, 0.46, 0.55), (0.62, 0.58, 0.50), (0.30, 0.42, 0.40)),
        car_prob=0.25,
        tree_prob=0.1,
        floor=(4.0, 5.0),
        verge=(0.48, 0.45, 0.40),
    ),
)


@dataclass(frozen=True)
class Scene:
    """Boxes of a street, as column arrays of length N (one entry per box).

    ``lo``/``hi`` are [N, 3] corners (x, h, z) in metres; ``material`` [N] int; ``color`` [N, 3]
    base albedo; ``param`` [N, 4] per-box texture parameters (window spacing along the façade
    [m], floor height [m], window fraction, texture seed). ``lamps`` [L, 3] are light positions
    (x, h, z) of street lamps. ``districts`` [D, 2] hold (z_start [m], district index).
    """

    lo: np.ndarray
    hi: np.ndarray
    material: np.ndarray
    color: np.ndarray
    param: np.ndarray
    lamps: np.ndarray
    districts: np.ndarray
    verge_colors: np.ndarray

    def district_at(self, z: np.ndarray) -> np.ndarray:
        """District index at road positions ``z`` [m] (any shape)."""
        i = np.searchsorted(self.districts[:, 0], z, side="right") - 1
        return self.districts[np.clip(i, 0, len(self.districts) - 1), 1].astype(np.int64)


class _Boxes:
    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def add(
        self,
        x: tuple[float, float],
        h: tuple[float, float],
        z: tuple[float, float],
        material: int,
        color: tuple[float, float, float] | np.ndarray,
        param: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        self.rows.append((x[0], h[0], z[0], x[1], h[1], z[1], material, *color, *param))


def make_scene(rng: np.random.Generator, z_start: float, z_end: float) -> Scene:
    """Generate a street from ``z_start`` to ``z_end`` [m] (plus 90 m of look-ahead).

    Args:
        rng: the only source of randomness (a scene is a pure function of its state).
        z_start: [m] first road position the camera will occupy.
        z_end: [m] last road position the camera will occupy.
    """
    z0, z1 = z_start - 20.0, z_end + 100.0
    # Districts: segments of 120–260 m, never the same type twice in a row.
    bounds: list[tuple[float, int]] = []
    z, last = z0, -1
    while z < z1:
        d = int(rng.integers(len(DISTRICTS)))
        if d == last:
            d = (d + 1) % len(DISTRICTS)
        bounds.append((z, d))
        last = d
        z += float(rng.uniform(120.0, 260.0))
    districts = np.array(bounds, dtype=np.float64)

    def district_of(zq: float) -> District:
        i = int(np.searchsorted(districts[:, 0], zq, side="right") - 1)
        return DISTRICTS[int(districts[max(i, 0), 1])]

    boxes = _Boxes()
    lamps: list[tuple[float, float, float]] = []
    for side in (-1.0, 1.0):
        # Buildings.
        z = z0 + float(rng.uniform(0.0, 5.0))
        while z < z1:
            dist = district_of(z)
            length = float(rng.uniform(*dist.length))
            setback = float(rng.uniform(*dist.setback))
            height = float(rng.uniform(*dist.height))
            depth = float(rng.uniform(8.0, 16.0))
            base = np.asarray(dist.palette[int(rng.integers(len(dist.palette)))])
            color = np.clip(base * rng.uniform(0.85, 1.15) + rng.normal(0, 0.03, 3), 0.05, 0.95)
            spacing = float(rng.uniform(2.2, 3.6))
            floor = float(rng.uniform(*dist.floor))
            frac = float(rng.uniform(0.35, 0.65))
            xs = (setback, setback + depth) if side > 0 else (-setback - depth, -setback)
            boxes.add(
                xs,
                (0.0, height),
                (z, z + length),
                BUILDING,
                color,
                (spacing, floor, frac, float(rng.integers(1 << 20))),
            )
            z += length + float(rng.uniform(*dist.gap))
        # Parked cars in the parking strip.
        z = z0 + float(rng.uniform(0.0, 4.0))
        while z < z1:
            dist = district_of(z)
            length = float(rng.uniform(3.8, 4.8))
            if rng.random() < dist.car_prob:
                width = float(rng.uniform(1.7, 1.95))
                xc = side * float(rng.uniform(4.4, 4.7))
                color = rng.uniform(0.08, 0.9, 3) * (0.5 if rng.random() < 0.3 else 1.0)
                boxes.add(
                    (xc - width / 2, xc + width / 2),
                    (0.15, float(rng.uniform(1.35, 1.6))),
                    (z, z + length),
                    CAR,
                    color,
                    (0.0, 0.0, 0.0, float(rng.integers(1 << 20))),
                )
            z += length + float(rng.uniform(0.6, 3.0))
        # Street lamps every 22–32 m; a head over the road that glows at night.
        z = z0 + float(rng.uniform(0.0, 20.0))
        while z < z1:
            xp = side * 6.0
            boxes.add((xp - 0.1, xp + 0.1), (0.0, 6.8), (z - 0.1, z + 0.1), POLE, (0.3, 0.3, 0.32))
            xh = xp - side * 0.9
            boxes.add(
                (xh - 0.35, xh + 0.35), (6.6, 6.85), (z - 0.2, z + 0.2), LAMP, (0.85, 0.85, 0.8)
            )
            lamps.append((xh, 6.55, z))
            z += float(rng.uniform(22.0, 32.0))
        # Trees on the sidewalk.
        z = z0 + float(rng.uniform(0.0, 12.0))
        while z < z1:
            dist = district_of(z)
            if rng.random() < dist.tree_prob:
                xt = side * float(rng.uniform(6.6, 7.2))
                trunk = float(rng.uniform(2.0, 2.8))
                crown = float(rng.uniform(1.2, 1.8))
                boxes.add(
                    (xt - 0.17, xt + 0.17),
                    (0.0, trunk),
                    (z - 0.17, z + 0.17),
                    TREE,
                    (0.33, 0.24, 0.16),
                )
                green = np.array([0.18, 0.38, 0.14]) * rng.uniform(0.75, 1.25)
                boxes.add(
                    (xt - crown, xt + crown),
                    (trunk, trunk + float(rng.uniform(2.5, 4.0))),
                    (z - crown, z + crown),
                    TREE,
                    np.clip(green, 0, 1),
                    (0.0, 0.0, 1.0, float(rng.integers(1 << 20))),
                )
            z += 12.0
    rows = np.array(boxes.rows, dtype=np.float64)
    return Scene(
        lo=rows[:, 0:3].astype(np.float32),
        hi=rows[:, 3:6].astype(np.float32),
        material=rows[:, 6].astype(np.int64),
        color=rows[:, 7:10].astype(np.float32),
        param=rows[:, 10:14].astype(np.float32),
        lamps=np.array(lamps, dtype=np.float32),
        districts=districts,
        verge_colors=np.array([d.verge for d in DISTRICTS], dtype=np.float32),
    )
