"""Seeded procedural maps in three styles, after the kinds of maps TravelUAV flies in:

- city: dense blocks of tall buildings (30-120 m) along 14-22 m streets, a few plazas and
  parking lots; streets are narrow enough that a drone flying along one at 20-40 m altitude sees
  facades within 20 m to its sides, and open enough (plazas, crossings) for lateral-clear views.
- town: low houses (4-9 m) and shops (6-16 m) on a wider road grid, with open dirt or paved lots,
  greens and trees.
- park: grass with dirt paths, a pond, forest clusters of broadleaf and pine trees (8-25 m),
  meadows, a parking lot and a few small buildings.

A map is a name plus a seed: the seed defaults to a stable hash (sha256) of the name, so the same
name always builds the same world. Maps span 400 m x 400 m (half extent 200 m).
Static names are "<kind>_<index>" (building, tower, house, shop, tree, pine, pavilion, hut); the
catalogue words its context phrases by that kind.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable
from functools import lru_cache

import cv2
import numpy as np

from aerialvla.kernel import fdlibm
from aerialvla.kernel.errors import AerialVLAError
from aerialvla.sim.catalogue import place_targets
from aerialvla.sim.world import PATTERN_WINDOWS, Box, Cylinder, Ground, Primitive, Sphere, World

HALF_EXTENT = 200.0
GROUND_RES = 0.5  # metres per ground texture cell
_MARGIN = 40.0  # ground texture beyond the map edge
TARGETS_PER_MAP = 10

CLASS_NAMES = ("grass", "road", "sidewalk", "lot", "plaza", "dirt", "water", "marking", "floor")
_CLS = {n: i for i, n in enumerate(CLASS_NAMES)}
# Base colour and (low-frequency, per-cell) brightness variation of each ground class.
_CLASS_LOOK = {
    "grass": ((78, 122, 52), 0.18, 10.0),
    "road": ((72, 72, 76), 0.06, 5.0),
    "sidewalk": ((158, 154, 146), 0.05, 6.0),
    "lot": ((112, 110, 106), 0.08, 6.0),
    "plaza": ((176, 164, 142), 0.06, 7.0),
    "dirt": ((146, 118, 82), 0.12, 9.0),
    "water": ((52, 92, 128), 0.05, 2.0),
    "marking": ((226, 224, 214), 0.02, 3.0),
    "floor": ((90, 90, 90), 0.0, 0.0),
}


def seed_of(map_name: str) -> int:
    """Stable 63-bit seed of a map name (sha256; never Python's salted hash())."""
    return int.from_bytes(hashlib.sha256(map_name.encode("utf-8")).digest()[:8], "big") >> 1


class _Builder:
    """Collects static primitives and paints the ground class raster of one map."""

    def __init__(self, rng: np.random.Generator, half: float = HALF_EXTENT) -> None:
        self.rng = rng
        self.half = half
        self.x0 = -half - _MARGIN
        size = int(round(2 * (half + _MARGIN) / GROUND_RES))
        self.classes = np.full((size, size), _CLS["grass"], dtype=np.uint8)
        self.static: list[Primitive] = []
        self.counts: dict[str, int] = {}
        self.trees: list[tuple[float, float, float]] = []  # x, y, crown radius

    def _cell(self, v: float) -> int:
        return min(max(int(round((v - self.x0) / GROUND_RES)), 0), self.classes.shape[0])

    def paint(self, x0: float, y0: float, x1: float, y1: float, cls: str) -> None:
        self.classes[self._cell(x0):self._cell(x1), self._cell(y0):self._cell(y1)] = _CLS[cls]

    def paint_mask(self, mask: np.ndarray, cls: str) -> None:
        self.classes[mask] = _CLS[cls]

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.x0 + (np.arange(self.classes.shape[0]) + 0.5) * GROUND_RES
        return np.meshgrid(c, c, indexing="ij")

    def name(self, kind: str) -> str:
        k = self.counts.get(kind, 0)
        self.counts[kind] = k + 1
        return f"{kind}_{k:03d}"

    def seg(self) -> int:
        return 1 + len(self.static) % 99

    def box(self, lo, hi, color, name: str, pattern: str = "plain") -> None:
        self.static.append(Box(tuple(map(float, lo)), tuple(map(float, hi)), tuple(map(int, color)),
                               name, self.seg(), pattern))

    def building(self, x0, y0, x1, y1, height, color, kind="building") -> None:
        self.box((x0, y0, -height), (x1, y1, 0.0), color, self.name(kind), PATTERN_WINDOWS)
        self.paint(x0, y0, x1, y1, "floor")

    def tree(self, x: float, y: float, height: float, pine: bool) -> None:
        rng = self.rng
        if pine:
            name = self.name("pine")
            seg = self.seg()
            trunk_top = -0.25 * height
            self.static.append(Cylinder(x, y, 0.3, trunk_top, 0.0, (92, 64, 40), name, seg))
            base_r = rng.uniform(2.2, 3.2)
            tiers = 3
            # Overlapping tiers, each 1.15 spacings tall, the top one ending at the tree's height.
            spacing = (height + trunk_top) / (tiers - 1 + 1.15)
            for t in range(tiers):
                r = base_r * (1.0 - t / (tiers + 0.5))
                z_bottom = trunk_top - t * spacing
                self.static.append(Cylinder(x, y, r, z_bottom - spacing * 1.15, z_bottom,
                                            (38, 82 + 6 * t, 44), name, seg))
            self.trees.append((x, y, base_r))
        else:
            name = self.name("tree")
            seg = self.seg()
            crown = rng.uniform(0.22, 0.3) * height
            trunk_top = -(height - 1.6 * crown)
            self.static.append(Cylinder(x, y, rng.uniform(0.22, 0.4), trunk_top, 0.0, (96, 70, 46),
                                        name, seg))
            green = (int(rng.integers(50, 80)), int(rng.integers(105, 140)), int(rng.integers(40, 60)))
            self.static.append(Sphere((x, y, -(height - crown)), crown, green, name, seg))
            self.trees.append((x, y, crown))

    def tree_fits(self, x: float, y: float, r: float, spacing: float) -> bool:
        return all((x - tx) ** 2 + (y - ty) ** 2 >= (r + tr + spacing) ** 2 for tx, ty, tr in self.trees)

    def ground(self, outside: str) -> Ground:
        """Colour raster from the classes: base colour, patchy low-frequency and per-cell noise."""
        rng = self.rng
        size = self.classes.shape[0]
        coarse = rng.normal(0.0, 1.0, size=(size // 24 + 2, size // 24 + 2)).astype(np.float32)
        patches = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
        fine = rng.normal(0.0, 1.0, size=(size, size)).astype(np.float32)
        base = np.array([_CLASS_LOOK[n][0] for n in CLASS_NAMES], dtype=np.float32)[self.classes]
        low = np.array([_CLASS_LOOK[n][1] for n in CLASS_NAMES], dtype=np.float32)[self.classes]
        cell = np.array([_CLASS_LOOK[n][2] for n in CLASS_NAMES], dtype=np.float32)[self.classes]
        colors = base * (1.0 + low * patches)[..., None] + (cell * fine)[..., None]
        return Ground(
            origin=(self.x0, self.x0), resolution=GROUND_RES,
            colors=np.clip(colors + 0.5, 0, 255).astype(np.uint8), classes=self.classes,
            class_names=CLASS_NAMES, outside_color=_CLASS_LOOK[outside][0], outside_class=outside,
        )


def _axis_layout(rng: np.random.Generator, half: float, block: tuple[float, float],
                 street: tuple[float, float]) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Alternating streets and blocks along one axis from -half to half: (blocks, streets)."""
    blocks, streets = [], []
    pos = -half - 5.0
    while True:
        w = rng.uniform(*street)
        streets.append((pos, pos + w))
        pos += w
        b = rng.uniform(*block)
        if pos + b > half + 5.0:
            break
        blocks.append((pos, pos + b))
        pos += b
    return blocks, streets


def _paint_streets(b: _Builder, xs_streets, ys_streets, lane_dash: bool) -> None:
    """Roads over the whole map along the street bands, with dashed centre lines."""
    lim = b.half + _MARGIN
    for s0, s1 in xs_streets:
        b.paint(s0, -lim, s1, lim, "road")
    for s0, s1 in ys_streets:
        b.paint(-lim, s0, lim, s1, "road")
    if not lane_dash:
        return
    for s0, s1 in xs_streets:
        c = (s0 + s1) / 2
        for y in np.arange(-lim, lim, 9.0):
            b.paint(c - 0.15, y, c + 0.15, y + 4.5, "marking")
    for s0, s1 in ys_streets:
        c = (s0 + s1) / 2
        for x in np.arange(-lim, lim, 9.0):
            b.paint(x, c - 0.15, x + 4.5, c + 0.15, "marking")
    # Crossings stay plain asphalt.
    for x0, x1 in xs_streets:
        for y0, y1 in ys_streets:
            b.paint(x0, y0, x1, y1, "road")


def _split(rng: np.random.Generator, lo: float, hi: float, target: float) -> list[tuple[float, float]]:
    """Cut [lo, hi] into pieces of about `target` length with jittered cuts."""
    n = max(1, int(round((hi - lo) / target)))
    cuts = np.linspace(lo, hi, n + 1)
    if n > 1:
        cuts[1:-1] += rng.uniform(-0.15, 0.15, n - 1) * (hi - lo) / n
    return list(zip(cuts[:-1], cuts[1:]))


_FACADES = ((150, 148, 142), (176, 170, 158), (120, 124, 132), (138, 112, 96), (96, 108, 124),
            (188, 184, 174), (110, 100, 92), (160, 150, 130))


def _build_city(b: _Builder) -> None:
    rng = b.rng
    xb, xs = _axis_layout(rng, b.half, (42.0, 60.0), (14.0, 22.0))
    yb, ys = _axis_layout(rng, b.half, (42.0, 60.0), (14.0, 22.0))
    b.classes[:] = _CLS["lot"]  # paved to the horizon
    _paint_streets(b, xs, ys, lane_dash=True)
    for bx0, bx1 in xb:
        for by0, by1 in yb:
            b.paint(bx0, by0, bx1, by1, "sidewalk")
            ix0, iy0, ix1, iy1 = bx0 + 3.0, by0 + 3.0, bx1 - 3.0, by1 - 3.0
            kind = rng.random()
            if kind < 0.12:  # plaza with a few trees
                b.paint(ix0, iy0, ix1, iy1, "plaza")
                for _ in range(int(rng.integers(2, 6))):
                    x, y = rng.uniform(ix0 + 3, ix1 - 3), rng.uniform(iy0 + 3, iy1 - 3)
                    if b.tree_fits(x, y, 3.0, 4.0):
                        b.tree(x, y, rng.uniform(8.0, 13.0), pine=False)
                continue
            if kind < 0.22:  # parking lot with bay lines
                b.paint(ix0, iy0, ix1, iy1, "lot")
                for x in np.arange(ix0 + 2.0, ix1 - 2.0, 2.6):
                    b.paint(x, iy0 + 2.0, x + 0.15, iy0 + 7.0, "marking")
                    b.paint(x, iy1 - 7.0, x + 0.15, iy1 - 2.0, "marking")
                continue
            for lx0, lx1 in _split(rng, ix0, ix1, 24.0):
                for ly0, ly1 in _split(rng, iy0, iy1, 24.0):
                    g = rng.uniform(0.5, 2.5, size=4)
                    x0, y0, x1, y1 = lx0 + g[0], ly0 + g[1], lx1 - g[2], ly1 - g[3]
                    u = rng.random()
                    height = rng.uniform(30, 60) if u < 0.6 else rng.uniform(60, 90) if u < 0.9 \
                        else rng.uniform(90, 120)
                    colour = np.array(_FACADES[int(rng.integers(len(_FACADES)))]) + rng.integers(-8, 9, 3)
                    if height > 70 and min(x1 - x0, y1 - y0) > 16:
                        # A tower on a podium: the setback leaves a ledge at podium height.
                        podium = rng.uniform(12, 24)
                        b.building(x0, y0, x1, y1, podium, colour * 0.9)
                        s = rng.uniform(2.5, 5.0)
                        b.box((x0 + s, y0 + s, -height), (x1 - s, y1 - s, -podium), colour,
                              b.name("tower"), PATTERN_WINDOWS)
                    else:
                        b.building(x0, y0, x1, y1, height, colour)


_ROOFS = ((150, 60, 45), (110, 60, 45), (80, 80, 86), (60, 64, 70), (140, 90, 60))
_WALLS = ((220, 210, 190), (200, 190, 170), (236, 230, 220), (180, 160, 140), (190, 200, 205),
          (210, 180, 150))


def _house(b: _Builder, x0: float, y0: float, x1: float, y1: float) -> None:
    rng = b.rng
    wall = np.array(_WALLS[int(rng.integers(len(_WALLS)))])
    roof = _ROOFS[int(rng.integers(len(_ROOFS)))]
    h = rng.uniform(3.5, 6.5)
    name = b.name("house")
    b.box((x0, y0, -h), (x1, y1, 0.0), wall, name, PATTERN_WINDOWS)
    b.paint(x0, y0, x1, y1, "floor")
    # Stepped roof: a wide low slab and a narrower ridge.
    b.box((x0 - 0.4, y0 - 0.4, -h - 1.0), (x1 + 0.4, y1 + 0.4, -h), roof, name)
    inset = 0.3 * min(x1 - x0, y1 - y0)
    b.box((x0 + inset, y0 + 0.6, -h - 2.2), (x1 - inset, y1 - 0.6, -h - 1.0), roof, name)


def _build_town(b: _Builder) -> None:
    rng = b.rng
    xb, xs = _axis_layout(rng, b.half, (55.0, 85.0), (10.0, 13.0))
    yb, ys = _axis_layout(rng, b.half, (55.0, 85.0), (10.0, 13.0))
    _paint_streets(b, xs, ys, lane_dash=True)
    for bx0, bx1 in xb:
        for by0, by1 in yb:
            b.paint(bx0, by0, bx1, by1, "sidewalk")
            ix0, iy0, ix1, iy1 = bx0 + 2.0, by0 + 2.0, bx1 - 2.0, by1 - 2.0
            b.paint(ix0, iy0, ix1, iy1, "grass")
            kind = rng.random()
            if kind < 0.45:  # houses in two rows facing the streets, gardens and trees behind
                depth = min(14.0, (iy1 - iy0) / 2 - 4.0)
                for row_y0, row_y1 in ((iy0 + 3.0, iy0 + 3.0 + depth), (iy1 - 3.0 - depth, iy1 - 3.0)):
                    for lx0, lx1 in _split(rng, ix0 + 1.0, ix1 - 1.0, 15.0):
                        w = min(lx1 - lx0 - 3.0, rng.uniform(8.0, 11.0))
                        d = min(depth, rng.uniform(8.0, 10.0))
                        cx = (lx0 + lx1) / 2
                        y_lo = row_y0 if row_y0 < (iy0 + iy1) / 2 else row_y1 - d
                        _house(b, cx - w / 2, y_lo, cx + w / 2, y_lo + d)
                _scatter_trees(b, ix0 + 2, iy0 + depth + 6, ix1 - 2, iy1 - depth - 6,
                               int(rng.integers(1, 5)), (7.0, 12.0), pine_share=0.2)
            elif kind < 0.65:  # shops with a parking lot in front
                b.paint(ix0, iy0, ix1, iy1, "lot")
                for lx0, lx1 in _split(rng, ix0 + 2.0, ix1 - 2.0, 26.0):
                    depth = rng.uniform(14.0, 22.0)
                    height = rng.uniform(6.0, 16.0)
                    colour = np.array(_FACADES[int(rng.integers(len(_FACADES)))])
                    b.building(lx0 + 1.0, iy1 - 2.0 - depth, lx1 - 1.0, iy1 - 2.0, height, colour, "shop")
                for x in np.arange(ix0 + 3.0, ix1 - 3.0, 2.6):
                    b.paint(x, iy0 + 3.0, x + 0.15, iy0 + 8.0, "marking")
            elif kind < 0.85:  # open lot: bare earth or old paving, a tree or two at the edge
                b.paint(ix0, iy0, ix1, iy1, "dirt" if rng.random() < 0.6 else "lot")
                _scatter_trees(b, ix0 + 2, iy0 + 2, ix1 - 2, iy0 + 6, int(rng.integers(0, 3)),
                               (7.0, 11.0), pine_share=0.0)
            else:  # green with trees
                _scatter_trees(b, ix0 + 3, iy0 + 3, ix1 - 3, iy1 - 3, int(rng.integers(4, 10)),
                               (8.0, 15.0), pine_share=0.3)


def _scatter_trees(b: _Builder, x0, y0, x1, y1, n: int, heights: tuple[float, float],
                   pine_share: float, spacing: float = 3.0, allowed: set[int] | None = None) -> int:
    """Up to n trees in the rectangle, keeping `spacing` between crowns; returns how many."""
    rng = b.rng
    placed = 0
    if x1 <= x0 or y1 <= y0:
        return 0
    for _ in range(n * 6):
        if placed >= n:
            break
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if allowed is not None:
            i, j = b._cell(x), b._cell(y)
            if int(b.classes[i, j]) not in allowed:
                continue
        h = rng.uniform(*heights)
        r = 0.3 * h
        if b.tree_fits(x, y, r, spacing):
            b.tree(x, y, h, pine=rng.random() < pine_share)
            placed += 1
    return placed


def _sin(a: np.ndarray) -> np.ndarray:
    """np.sin through fdlibm: np.sin calls the C library, whose last bit depends on the machine."""
    return np.array([fdlibm.sin(v) for v in a.tolist()])


def _build_park(b: _Builder) -> None:
    rng = b.rng
    gx, gy = b.cell_centres()
    # A pond: an ellipse with a wobbly shore.
    px, py = rng.uniform(-90, 90, size=2)
    ra, rb = rng.uniform(22, 40), rng.uniform(16, 30)
    # The shore's wobble, sin(3a + phase) and sin(5a) of each cell's angle a about the centre, by
    # multiple-angle formulas in (cos a, sin a): np.arctan2 over an array runs a SIMD kernel the
    # CPU chooses, whose last bits differ from machine to machine.
    dx, dy = gx - px, gy - py
    r = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-9)
    c, s = dx / r, dy / r
    phase = rng.uniform(0, 6.3)
    sin3, cos3 = s * (3.0 - 4.0 * s * s), c * (4.0 * c * c - 3.0)
    sin5 = s * (5.0 - s * s * (20.0 - 16.0 * s * s))
    wobble = 1.0 + 0.12 * (sin3 * fdlibm.cos(phase) + cos3 * fdlibm.sin(phase)) + 0.07 * sin5
    pond = ((gx - px) / ra) ** 2 + ((gy - py) / rb) ** 2 <= wobble ** 2
    # Winding dirt paths: smooth random curves across the map, 3-5 m wide.
    path = np.zeros_like(pond)
    for _ in range(4):
        horizontal = rng.random() < 0.5
        t = np.linspace(-b.half - _MARGIN, b.half + _MARGIN, 200)
        offset = rng.uniform(-150, 150) + sum(
            rng.uniform(8, 30) * _sin(t / rng.uniform(30, 90) + rng.uniform(0, 6.3)) for _ in range(2))
        pts = np.stack([t, offset], axis=1) if horizontal else np.stack([offset, t], axis=1)
        cells = ((pts - b.x0) / GROUND_RES).astype(np.int32)[:, ::-1]  # (col=y, row=x) for cv2
        canvas = np.zeros(path.shape, dtype=np.uint8)
        cv2.polylines(canvas, [cells.reshape(-1, 1, 2)], False, 1,
                      thickness=int(rng.uniform(3, 5) / GROUND_RES))
        path |= canvas.astype(bool)
    b.paint_mask(path, "dirt")
    b.paint_mask(pond, "water")
    # A parking lot by the south edge with an access road.
    lx = rng.uniform(-120, 120)
    b.paint(-b.half - _MARGIN, lx - 5, -b.half + 20, lx + 5, "road")
    b.paint(-b.half + 20, lx - 25, -b.half + 50, lx + 25, "lot")
    for y in np.arange(lx - 23, lx + 23, 2.6):
        b.paint(-b.half + 22, y, -b.half + 27, y + 0.15, "marking")
    # A paved plaza with a pavilion and a small park building.
    qx, qy = rng.uniform(-60, 60, size=2)
    if np.hypot(qx - px, qy - py) < ra + 40:
        qx, qy = -px * 0.8, -py * 0.8
    b.paint(qx - 20, qy - 20, qx + 20, qy + 20, "plaza")
    roof = _ROOFS[int(rng.integers(len(_ROOFS)))]
    name, seg = b.name("pavilion"), b.seg()
    for sx in (-4.0, 4.0):
        for sy in (-4.0, 4.0):
            b.static.append(Cylinder(qx + sx, qy + sy, 0.25, -3.5, 0.0, (220, 220, 215), name, seg))
    b.box((qx - 5, qy - 5, -4.2), (qx + 5, qy + 5, -3.5), roof, name)
    b.building(qx + 10, qy - 15, qx + 17, qy - 9, 3.5, (200, 190, 170), "hut")
    # Forest clusters and scattered trees, not on water, paths or paving.
    grass_only = {_CLS["grass"]}
    for _ in range(int(rng.integers(5, 8))):
        cx, cy = rng.uniform(-170, 170, size=2)
        rad = rng.uniform(25, 45)
        _scatter_trees(b, cx - rad, cy - rad, cx + rad, cy + rad, int(rng.integers(18, 32)),
                       (10.0, 25.0), pine_share=rng.uniform(0.1, 0.7), spacing=1.5, allowed=grass_only)
    _scatter_trees(b, -b.half + 5, -b.half + 5, b.half - 5, b.half - 5, 40, (8.0, 18.0),
                   pine_share=0.3, spacing=6.0, allowed=grass_only)


MAP_STYLES: dict[str, Callable[[_Builder], None]] = {
    "city": _build_city,
    "town": _build_town,
    "park": _build_park,
}
DEFAULT_MAPS = ("CityBlocks", "LowTown", "ForestPark")
_MAP_TABLE = {"CityBlocks": "city", "LowTown": "town", "ForestPark": "park"}
# Unknown names: the last of these words in the name picks the style (NewYorkCity -> city,
# Carla_Town03 -> town, ModularPark -> park).
_STYLE_WORDS = {"city": "city", "blocks": "city", "urban": "city", "town": "town",
                "village": "town", "park": "park", "forest": "park"}
_OUTSIDE = {"city": "lot", "town": "grass", "park": "grass"}


class MapNameError(AerialVLAError, ValueError):
    """A map name that is not a name: a map's files go to OUT/<map>/, so it must be one plain
    path component."""


MAP_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")  # no separator, no "..", not hidden


def check_map_name(map_name: object) -> str:
    """`map_name` when it is a map name (letters, digits, '_', '-', '.', not starting with '.'),
    else MapNameError: every map name given to the toolkit passes here before anything is built
    or written under it."""
    if not (isinstance(map_name, str) and MAP_NAME.fullmatch(map_name)):
        raise MapNameError(f"map name {map_name!r} is not a name: use letters, digits, '_', '-' and '.' "
                           "(not first), e.g. CityBlocks")
    return map_name


def style_of(map_name: str) -> str:
    check_map_name(map_name)
    if map_name in _MAP_TABLE:
        return _MAP_TABLE[map_name]
    lower = map_name.lower()
    found = [(lower.rfind(word), style) for word, style in _STYLE_WORDS.items() if word in lower]
    if not found:
        raise ValueError(f"map {map_name!r}: no style; use one of {DEFAULT_MAPS} or a name containing "
                         f"one of {sorted(_STYLE_WORDS)}")
    return max(found)[1]


def build_world(map_name: str, *, seed: int | None = None) -> World:
    """The world of `map_name`: style from the name, layout and TARGETS_PER_MAP targets (with their
    distractors) from `seed` (default: seed_of(map_name)). Deterministic."""
    style = style_of(map_name)
    seed = seed_of(map_name) if seed is None else int(seed)
    layout_seq, object_seq = np.random.SeedSequence(seed).spawn(2)
    builder = _Builder(np.random.default_rng(layout_seq))
    MAP_STYLES[style](builder)
    world = World(name=map_name, seed=seed, style=style, half_extent=HALF_EXTENT,
                  static=builder.static, ground=builder.ground(_OUTSIDE[style]))
    place_targets(world, np.random.default_rng(object_seq), TARGETS_PER_MAP)
    return world


@lru_cache(maxsize=8)
def shared_world(map_name: str) -> World:
    """`build_world(map_name)`, built once per process and shared: deep-copy it before spawning
    anything into it."""
    return build_world(map_name)
