"""Target objects: 16 categories in four groups, each in several colours, built from primitives at
roughly real size, with natural descriptions; placement of targets and their distractors.

Primitives are axis-aligned, so an object's yaw is snapped to a multiple of 90 degrees (the
stored yaw is the snapped one). Descriptions name the colour and category and, when placed by
`place_targets`, the nearby context ("parked next to a tall building", "on the grass").

Distractors, placed near each target in the same scene: one of the same category in another
colour, and one of the same colour in another category, so that neither the colour nor the
category alone identifies the target.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel import fdlibm
from aerialvla.kernel.geometry import wrap_angle
from aerialvla.sim.world import OBJECT_SEG_IDS, Box, Cylinder, Primitive, SceneObject, Sphere, World

Color = tuple[int, int, int]

COLOURS: dict[str, Color] = {
    "red": (190, 35, 35),
    "blue": (35, 75, 190),
    "green": (40, 140, 55),
    "yellow": (230, 195, 35),
    "white": (232, 232, 228),
    "black": (28, 28, 30),
    "grey": (128, 128, 132),
    "orange": (235, 120, 25),
    "brown": (115, 72, 40),
    "purple": (120, 45, 150),
}
_TYRE = (22, 22, 24)
_GLASS = (55, 70, 90)
_METAL = (160, 160, 165)

# Local model frame: x forward (length), y right, z down, origin at the ground-contact centre.
Part = tuple  # ("box", lo, hi, rgb) | ("cyl", x, y, r, z_top, z_bottom, rgb) | ("sph", centre, r, rgb)


def _box(x0, x1, y0, y1, z0, z1, rgb) -> Part:
    return ("box", (x0, y0, z0), (x1, y1, z1), rgb)


def _wheels(xs: Sequence[float], half_width: float, size: float, width: float = 0.25) -> list[Part]:
    return [_box(x - size / 2, x + size / 2, s * half_width - width / 2, s * half_width + width / 2,
                 -size, 0.0, _TYRE) for x in xs for s in (-1, 1)]


def _legs(xs: Sequence[float], half_width: float, thick: float, height: float, rgb) -> list[Part]:
    return [_box(x - thick / 2, x + thick / 2, s * half_width - thick / 2, s * half_width + thick / 2,
                 -height, 0.0, rgb) for x in xs for s in (-1, 1)]


def _car(c: Color) -> list[Part]:
    return [_box(-2.25, 2.25, -0.9, 0.9, -1.0, -0.3, c),
            _box(-1.2, 1.0, -0.8, 0.8, -1.5, -1.0, c),
            _box(-1.15, 0.95, -0.82, 0.82, -1.42, -1.02, _GLASS),
            *_wheels((-1.4, 1.4), 0.775, 0.65)]


def _pickup(c: Color) -> list[Part]:
    return [_box(-2.75, 2.75, -1.0, 1.0, -1.1, -0.45, c),
            _box(0.0, 1.8, -0.95, 0.95, -1.9, -1.1, c),
            _box(0.05, 1.85, -0.97, 0.97, -1.8, -1.25, _GLASS),
            _box(-2.75, -0.1, 0.85, 1.0, -1.5, -1.1, c),
            _box(-2.75, -0.1, -1.0, -0.85, -1.5, -1.1, c),
            _box(-2.75, -2.6, -1.0, 1.0, -1.5, -1.1, c),
            *_wheels((-1.75, 1.75), 0.88, 0.75, 0.3)]


def _van(c: Color) -> list[Part]:
    return [_box(-2.5, 2.5, -1.0, 1.0, -2.2, -0.4, c),
            _box(1.8, 2.52, -0.95, 0.95, -1.9, -1.3, _GLASS),
            _box(0.5, 2.0, -1.02, 1.02, -1.9, -1.4, _GLASS),
            *_wheels((-1.7, 1.7), 0.88, 0.7, 0.3)]


def _bus(c: Color) -> list[Part]:
    return [_box(-5.5, 5.5, -1.25, 1.25, -3.2, -0.4, c),
            _box(-5.3, 5.3, -1.27, 1.27, -2.7, -1.7, _GLASS),
            _box(5.3, 5.52, -1.1, 1.1, -2.8, -1.4, _GLASS),
            *_wheels((-3.8, 3.8), 1.1, 1.0, 0.35)]


def _motorcycle(c: Color) -> list[Part]:
    return [_box(-0.8, 0.8, -0.15, 0.15, -0.9, -0.4, c),
            _box(-0.6, 0.4, -0.18, 0.18, -1.0, -0.9, _TYRE),
            _box(0.55, 0.65, -0.4, 0.4, -1.1, -1.0, _METAL),
            _box(-1.08, -0.42, -0.06, 0.06, -0.66, 0.0, _TYRE),
            _box(0.42, 1.08, -0.06, 0.06, -0.66, 0.0, _TYRE)]


def _tent(c: Color) -> list[Part]:
    return [("sph", (0.0, 0.0, 0.0), 1.5, c), _box(1.2, 1.6, -0.4, 0.4, -0.9, 0.0, _TYRE)]


def _shed(c: Color) -> list[Part]:
    return [_box(-1.5, 1.5, -1.25, 1.25, -2.2, 0.0, c),
            _box(-1.7, 1.7, -1.45, 1.45, -2.5, -2.2, (70, 60, 55)),
            _box(1.5, 1.56, -0.45, 0.45, -1.9, 0.0, (225, 225, 220))]


def _kiosk(c: Color) -> list[Part]:
    return [_box(-1.25, 1.25, -1.25, 1.25, -2.4, 0.0, c),
            _box(-1.6, 1.6, -1.6, 1.6, -2.7, -2.4, (235, 235, 230)),
            _box(1.25, 1.3, -0.9, 0.9, -1.8, -1.1, _GLASS)]


def _container(c: Color) -> list[Part]:
    return [_box(-3.05, 3.05, -1.22, 1.22, -2.59, 0.0, c),
            _box(-3.08, -3.05, -1.1, 1.1, -2.45, -0.1, _METAL)]


def _dog(c: Color) -> list[Part]:
    return [_box(-0.4, 0.35, -0.15, 0.15, -0.65, -0.35, c),
            *_legs((-0.32, 0.27), 0.1, 0.08, 0.35, c),
            _box(0.3, 0.55, -0.11, 0.11, -0.8, -0.55, c),
            _box(0.55, 0.62, -0.05, 0.05, -0.68, -0.6, _TYRE),
            _box(-0.55, -0.4, -0.03, 0.03, -0.75, -0.6, c)]


def _cow(c: Color) -> list[Part]:
    return [_box(-1.0, 0.9, -0.4, 0.4, -1.45, -0.7, c),
            *_legs((-0.8, 0.7), 0.28, 0.15, 0.7, c),
            _box(0.9, 1.4, -0.22, 0.22, -1.55, -1.05, c),
            _box(1.4, 1.45, -0.15, 0.15, -1.3, -1.1, (190, 140, 130))]


def _horse(c: Color) -> list[Part]:
    return [_box(-0.95, 0.8, -0.3, 0.3, -1.6, -0.95, c),
            *_legs((-0.8, 0.65), 0.2, 0.12, 0.95, c),
            _box(0.6, 1.0, -0.15, 0.15, -2.0, -1.3, c),
            _box(0.85, 1.4, -0.13, 0.13, -2.15, -1.85, c),
            _box(-1.1, -0.95, -0.05, 0.05, -1.55, -0.9, _TYRE)]


def _umbrella(c: Color) -> list[Part]:
    return [("cyl", 0.0, 0.0, 0.03, -2.3, 0.0, (230, 230, 230)),
            ("cyl", 0.0, 0.0, 1.2, -2.45, -2.2, c),
            ("cyl", 0.0, 0.0, 0.25, -0.1, 0.0, _TYRE)]


def _dumpster(c: Color) -> list[Part]:
    return [_box(-1.0, 1.0, -0.7, 0.7, -1.3, -0.15, c),
            _box(-1.05, 1.05, -0.75, 0.75, -1.4, -1.3, _TYRE),
            *_wheels((-0.8, 0.8), 0.6, 0.15, 0.1)]


def _barrel(c: Color) -> list[Part]:
    return [("cyl", 0.0, 0.0, 0.3, -0.9, 0.0, c),
            ("cyl", 0.0, 0.0, 0.31, -0.33, -0.27, _TYRE),
            ("cyl", 0.0, 0.0, 0.31, -0.66, -0.6, _TYRE)]


def _bench(c: Color) -> list[Part]:
    return [_box(-0.9, 0.9, -0.25, 0.25, -0.48, -0.42, c),
            _box(-0.9, 0.9, -0.3, -0.25, -0.9, -0.48, c),
            *_legs((-0.8, 0.8), 0.2, 0.06, 0.42, _TYRE)]


@dataclass(frozen=True)
class Category:
    group: str  # "vehicle" | "structure" | "animal" | "object"
    nouns: tuple[str, ...]  # the first is the canonical name
    colours: tuple[str, ...]
    features: tuple[str, ...]  # distinguishing details, "with a long cargo bed"
    verb: str  # how it sits in the scene: "parked", "standing", ...
    styles: frozenset[str]  # map styles where it is placed
    grounds: frozenset[str]  # ground classes it may stand on
    radius: float  # footprint radius for spacing, metres
    build: Callable[[Color], list[Part]]


_ALL = frozenset({"city", "town", "park"})
_VEHICLE_GROUND = frozenset({"road", "lot", "dirt"})
_OPEN_GROUND = frozenset({"sidewalk", "plaza", "lot", "grass", "dirt"})
_ANIMAL_GROUND = frozenset({"grass", "dirt", "plaza", "lot"})

CATALOGUE: dict[str, Category] = {
    "car": Category("vehicle", ("car", "sedan"),
                    ("red", "blue", "white", "black", "grey", "yellow", "green"),
                    ("with four doors", "with dark tinted windows", "with a low roof"),
                    "parked", _ALL, _VEHICLE_GROUND, 2.4, _car),
    "pickup_truck": Category("vehicle", ("pickup truck", "pickup"),
                             ("red", "blue", "white", "black", "grey", "orange"),
                             ("with an open cargo bed", "with a long cargo bed", "with a two-seat cab"),
                             "parked", _ALL, _VEHICLE_GROUND, 2.9, _pickup),
    "van": Category("vehicle", ("van", "delivery van"),
                    ("white", "blue", "red", "grey", "yellow", "black"),
                    ("with a tall boxy body", "with sliding side windows", "with a flat front"),
                    "parked", _ALL, _VEHICLE_GROUND, 2.7, _van),
    "bus": Category("vehicle", ("bus", "city bus"),
                    ("yellow", "red", "blue", "white", "green"),
                    ("with a long row of windows", "with six wheels", "that is very long"),
                    "parked", frozenset({"city", "town"}), frozenset({"road", "lot"}), 5.7, _bus),
    "motorcycle": Category("vehicle", ("motorcycle", "motorbike"),
                           ("red", "black", "blue", "yellow", "white", "orange"),
                           ("with a black seat", "with wide handlebars", "on two wheels"),
                           "parked", _ALL, _VEHICLE_GROUND | {"sidewalk"}, 1.2, _motorcycle),
    "tent": Category("structure", ("tent", "dome tent"),
                     ("red", "blue", "green", "yellow", "orange", "purple"),
                     ("with a round dome", "with a dark entrance", "for camping"),
                     "set up", frozenset({"town", "park"}), frozenset({"grass", "dirt", "lot"}), 1.7, _tent),
    "shed": Category("structure", ("shed", "garden shed"),
                     ("red", "white", "green", "brown", "blue", "grey"),
                     ("with a dark flat roof", "with a white door", "made of painted boards"),
                     "standing", frozenset({"town", "park"}), frozenset({"grass", "dirt", "lot"}), 2.3, _shed),
    "kiosk": Category("structure", ("kiosk", "booth"),
                      ("red", "blue", "yellow", "green", "white", "orange", "purple"),
                      ("with a white canopy", "with a serving window", "shaped like a small cube"),
                      "standing", _ALL, _OPEN_GROUND, 2.3, _kiosk),
    "shipping_container": Category("structure", ("shipping container", "container"),
                                   ("red", "blue", "green", "orange", "yellow", "grey"),
                                   ("with metal doors at one end", "with a long box shape",
                                    "made of corrugated steel"),
                                   "standing", _ALL, frozenset({"lot", "dirt", "plaza"}), 3.3, _container),
    "dog": Category("animal", ("dog", "puppy"),
                    ("brown", "black", "white", "grey"),
                    ("with a short tail", "with its head up", "standing on four legs"),
                    "standing", _ALL, _ANIMAL_GROUND | {"sidewalk"}, 0.7, _dog),
    "cow": Category("animal", ("cow", "dairy cow"),
                    ("black", "brown", "white"),
                    ("grazing quietly", "with a pink nose", "with a heavy body"),
                    "standing", frozenset({"town", "park"}), _ANIMAL_GROUND, 1.5, _cow),
    "horse": Category("animal", ("horse", "mare"),
                      ("brown", "black", "white", "grey"),
                      ("with a long neck", "with a dark tail", "with long legs"),
                      "standing", frozenset({"town", "park"}), _ANIMAL_GROUND, 1.5, _horse),
    "umbrella": Category("object", ("umbrella", "parasol"),
                         ("red", "blue", "yellow", "green", "white", "orange", "purple"),
                         ("with a wide round canopy", "on a thin white pole", "opened up"),
                         "standing", _ALL, _OPEN_GROUND, 1.3, _umbrella),
    "dumpster": Category("object", ("dumpster", "waste container"),
                         ("green", "blue", "grey", "red", "yellow"),
                         ("with a black lid", "on small wheels", "full of rubbish"),
                         "standing", frozenset({"city", "town"}), frozenset({"sidewalk", "lot", "road", "plaza"}),
                         1.3, _dumpster),
    "barrel": Category("object", ("barrel", "drum"),
                       ("red", "blue", "yellow", "orange", "green", "black"),
                       ("with two dark rings", "standing upright", "made of metal"),
                       "standing", _ALL, _OPEN_GROUND, 0.5, _barrel),
    "bench": Category("object", ("bench", "park bench"),
                      ("brown", "green", "white", "red", "black"),
                      ("with a backrest", "with black legs", "long enough for three people"),
                      "", _ALL, _OPEN_GROUND, 1.0, _bench),
}
CATEGORIES: dict[str, str] = {name: cat.group for name, cat in CATALOGUE.items()}
GROUPS = ("vehicle", "structure", "animal", "object")

# Context phrases, by the kind of static item nearby (its name prefix) and by the ground class.
_NEAR_PHRASES = {
    "building": ("next to a tall building", "at the foot of a tall building"),
    "tower": ("next to a tall building", "at the foot of a tower"),
    "house": ("in front of a house", "next to a small house"),
    "shop": ("beside a shop", "in front of a low shop building"),
    "tree": ("next to a tree", "near a tree"),
    "pine": ("next to a pine tree", "near a tall pine"),
    "pavilion": ("near the pavilion", "beside a park pavilion"),
    "hut": ("near a small hut", "beside a park building"),
}
_GROUND_PHRASES = {
    "road": ("on the road", "in the street"),
    "marking": ("on the road", "in the middle of the street"),
    "sidewalk": ("on the sidewalk", "on the pavement"),
    "lot": ("in an open lot", "on a paved lot"),
    "plaza": ("in the plaza", "on a paved square"),
    "grass": ("on the grass", "in an open field"),
    "dirt": ("on a dirt path", "on bare ground"),
}
_NEAR_M = 12.0  # a static item within this footprint distance names the context


def _yaw_quarters(yaw: float) -> int:
    return int(round(float(yaw) / (math.pi / 2))) % 4


def _place_part(part: Part, quarters: int, position: NDArray, name: str) -> Primitive:
    """Local part -> world primitive, rotated by quarters * 90 degrees (positive = clockwise seen
    from above, NED yaw) and translated."""
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarters]

    def xy(x: float, y: float) -> tuple[float, float]:
        return position[0] + c * x - s * y, position[1] + s * x + c * y

    seg = OBJECT_SEG_IDS.start  # World.spawn_object assigns the object's own id
    if part[0] == "box":
        _, lo, hi, rgb = part
        (ax, ay), (bx, by) = xy(lo[0], lo[1]), xy(hi[0], hi[1])
        return Box((min(ax, bx), min(ay, by), position[2] + lo[2]),
                   (max(ax, bx), max(ay, by), position[2] + hi[2]), rgb, name, seg)
    if part[0] == "cyl":
        _, x, y, r, z_top, z_bottom, rgb = part
        wx, wy = xy(x, y)
        return Cylinder(wx, wy, r, position[2] + z_top, position[2] + z_bottom, rgb, name, seg)
    _, centre, r, rgb = part
    wx, wy = xy(centre[0], centre[1])
    return Sphere((wx, wy, position[2] + centre[2]), r, rgb, name, seg)


def _a(word: str) -> str:
    return f"an {word}" if word[0] in "aeiou" else f"a {word}"


def describe(category: str, colour: str, context: Sequence[str], rng: np.random.Generator
             ) -> tuple[str, ...]:
    """Four distinct natural descriptions; the first two mention `context` phrases when given."""
    cat = CATALOGUE[category]
    noun, alt = cat.nouns[0], cat.nouns[1]
    feature = cat.features[int(rng.integers(len(cat.features)))]
    verb = f"{cat.verb} " if cat.verb else ""
    if context:
        first = context[0]
        second = context[1] if len(context) > 1 else context[0]
        return (f"{_a(colour)} {noun} {verb}{first}",
                f"the {colour} {alt} {second}",
                f"{_a(colour)} {noun} {feature}",
                f"{_a(colour)} {alt}")
    return (f"{_a(colour)} {noun}",
            f"{_a(colour)} {noun} {feature}",
            f"the {colour} {alt}",
            f"{_a(alt)} painted {colour}" if cat.group != "animal" else f"{_a(alt)} with {colour} fur")


def make_object(category: str, colour: str, position: Sequence[float], yaw: float, name: str,
                rng: np.random.Generator, *, context: Sequence[str] = ()) -> SceneObject:
    """A catalogue object at `position` (ground-contact centre, NED), yaw snapped to 90 degrees."""
    cat = CATALOGUE.get(category)
    if cat is None:
        raise ValueError(f"unknown category {category!r}; known: {sorted(CATALOGUE)}")
    if colour not in cat.colours:
        raise ValueError(f"{category} comes in {cat.colours}, not {colour!r}")
    quarters = _yaw_quarters(yaw)
    pos = np.asarray(position, dtype=np.float64)
    prims = tuple(_place_part(p, quarters, pos, name) for p in cat.build(COLOURS[colour]))
    return SceneObject(
        name=name, category=category, colour=colour,
        position=(float(pos[0]), float(pos[1]), float(pos[2])),
        yaw=float(wrap_angle(quarters * math.pi / 2)),
        primitives=prims,
        descriptions=describe(category, colour, context, rng),
    )


class _Footprints:
    """2D footprints of everything in the world (plus objects placed so far), for spacing and
    for naming the context of a spot."""

    def __init__(self, world: World) -> None:
        obstacles = world.obstacles_2d()  # in the order of world.packed.names
        names = world.packed.names
        static = set(p.name for p in world.static)
        self.boxes = np.array([o[1:5] for o in obstacles if o[0] == "box"]).reshape(-1, 4)
        self.box_names = [n for n, o in zip(names, obstacles) if o[0] == "box"]
        self.box_static = np.array([n in static for n in self.box_names], dtype=bool)
        self.circles = np.array([o[1:4] for o in obstacles if o[0] == "cyl"]).reshape(-1, 3)
        self.circle_names = [n for n, o in zip(names, obstacles) if o[0] == "cyl"]
        self.circle_static = np.array([n in static for n in self.circle_names], dtype=bool)

    def add(self, obj: SceneObject, radius: float) -> None:
        self.circles = np.vstack([self.circles, [obj.position[0], obj.position[1], radius]])
        self.circle_names.append(obj.name)
        self.circle_static = np.append(self.circle_static, False)

    def remove(self, name: str) -> None:
        keep = [k for k, n in enumerate(self.circle_names) if n != name]
        self.circles = self.circles[keep]
        self.circle_names = [self.circle_names[k] for k in keep]
        self.circle_static = self.circle_static[keep]

    def nearest(self, x: float, y: float, static_only: bool = False) -> tuple[float, str | None]:
        """Distance from (x, y) to the nearest footprint edge (0 inside) and that item's name;
        `static_only` leaves the scene objects out."""
        best, name = math.inf, None
        b = self.boxes
        if len(b):
            gx = np.maximum(np.maximum(b[:, 0] - x, x - b[:, 2]), 0.0)
            gy = np.maximum(np.maximum(b[:, 1] - y, y - b[:, 3]), 0.0)
            d = np.where(self.box_static | (not static_only), np.hypot(gx, gy), np.inf)
            k = int(np.argmin(d))
            best, name = float(d[k]), self.box_names[k]
        c = self.circles
        if len(c):
            d = np.maximum(np.hypot(c[:, 0] - x, c[:, 1] - y) - c[:, 2], 0.0)
            d = np.where(self.circle_static | (not static_only), d, np.inf)
            k = int(np.argmin(d))
            if d[k] < best:
                best, name = float(d[k]), self.circle_names[k]
        return (best, name) if math.isfinite(best) else (math.inf, None)


_CLEAR_M = 2.5  # free margin around a placed object, so a drone can descend to it
_TRIES = 400


def _find_spot(world: World, fp: _Footprints, cat: Category, rng: np.random.Generator,
               centre: tuple[float, float] | None, ring: tuple[float, float]
               ) -> tuple[float, float] | None:
    """A free ground spot for `cat`: anywhere on the map, or `ring` metres from `centre`."""
    edge = world.half_extent - 15.0
    for _ in range(_TRIES):
        if centre is None:
            x, y = rng.uniform(-edge, edge, size=2)
        else:
            r, a = rng.uniform(*ring), rng.uniform(-math.pi, math.pi)
            x, y = centre[0] + r * fdlibm.cos(a), centre[1] + r * fdlibm.sin(a)
            if abs(x) > edge or abs(y) > edge:
                continue
        ground = world.ground_class(float(x), float(y))
        if ground == "marking":
            ground = "road"
        if ground not in cat.grounds:
            continue
        if fp.nearest(float(x), float(y))[0] < cat.radius + _CLEAR_M:
            continue
        return float(x), float(y)
    return None


def _context(world: World, fp: _Footprints, x: float, y: float) -> tuple[str, ...]:
    """Context phrases for a spot: the nearby static item (if within _NEAR_M) then the ground."""
    phrases: list[str] = []
    dist, name = fp.nearest(x, y, static_only=True)
    if name is not None and dist <= _NEAR_M:
        kind = name.split("_")[0]
        if kind in _NEAR_PHRASES:
            phrases.append(_NEAR_PHRASES[kind][0])
    ground = world.ground_class(x, y)
    if ground in _GROUND_PHRASES:
        phrases.extend(_GROUND_PHRASES[ground])
    return tuple(phrases)


def _spawn(world: World, fp: _Footprints, category: str, colour: str, spot: tuple[float, float],
           name: str, rng: np.random.Generator) -> SceneObject:
    yaw = float(rng.integers(4)) * math.pi / 2
    obj = make_object(category, colour, (spot[0], spot[1], 0.0), yaw, name, rng,
                      context=_context(world, fp, *spot))
    world.spawn_object(obj)
    fp.add(obj, CATALOGUE[category].radius)
    return obj


def _allowed(cat: Category, style: str) -> bool:
    """Whether `cat` belongs in maps of `style` (every category in a test world)."""
    return style in cat.styles or style not in _ALL


def place_targets(world: World, rng: np.random.Generator, n: int, *,
                  categories: Sequence[str] | None = None) -> list[SceneObject]:
    """Spawn `n` targets into `world`, each with two distractors 6-25 m away: the same category in
    another colour ("distractor_<i>_colour_..."), and the same colour in another category
    ("distractor_<i>_category_..."). Targets are "target_<category>_<colour>_<i>" with i counting
    on from the targets already there; `categories` restricts the targets' categories (held-out
    objects), distractors may use any. Returns the targets. Raises if the map has no room."""
    fp = _Footprints(world)
    pool = [c for c in (categories or list(CATALOGUE)) if _allowed(CATALOGUE[c], world.style)]
    if not pool:
        raise ValueError(f"no category of {categories} is placed in {world.style!r} maps")
    start = sum(1 for o in world.objects if o.name.startswith("target_"))
    targets: list[SceneObject] = []
    for i in range(start, start + n):
        for _ in range(_TRIES // 10):
            placed = _place_group(world, fp, pool, i, rng)
            if placed is not None:
                targets.append(placed)
                break
        else:
            raise ValueError(f"no room for target {i} and its distractors in {world.name}")
    return targets


def _place_group(world: World, fp: _Footprints, pool: Sequence[str], i: int,
                 rng: np.random.Generator) -> SceneObject | None:
    """One target and its two distractors, or None (nothing left spawned) when they do not fit."""
    category = pool[int(rng.integers(len(pool)))]
    cat = CATALOGUE[category]
    spot = _find_spot(world, fp, cat, rng, None, (0.0, 0.0))
    if spot is None:
        return None
    colour = cat.colours[int(rng.integers(len(cat.colours)))]
    target = _spawn(world, fp, category, colour, spot, f"target_{category}_{colour}_{i:02d}", rng)
    same_category = [(category, c) for c in cat.colours if c != colour]
    same_colour = [(c, colour) for c, k in CATALOGUE.items()
                   if c != category and colour in k.colours and _allowed(k, world.style)]
    spawned = [target]
    for kind, options in (("colour", same_category), ("category", same_colour)):
        for j in rng.permutation(len(options)):
            d_cat, d_colour = options[int(j)]
            d_spot = _find_spot(world, fp, CATALOGUE[d_cat], rng, spot, (6.0, 25.0))
            if d_spot is not None:
                spawned.append(_spawn(world, fp, d_cat, d_colour, d_spot,
                                      f"distractor_{i:02d}_{kind}_{d_cat}_{d_colour}", rng))
                break
        else:
            for obj in spawned:
                world.destroy_object(obj.name)
                fp.remove(obj.name)
            return None
    return target


def asset_name(category: str, colour: str) -> str:
    """The spawnable asset of a catalogue object: "<colour>_<category>" ("red_pickup_truck")."""
    return f"{colour}_{category}"


def parse_asset(asset: str) -> tuple[str, str]:
    """Asset name -> (colour, category): "<colour>_<category>", or "<category>" (its first colour).
    ValueError for anything else."""
    if asset in CATALOGUE:
        return CATALOGUE[asset].colours[0], asset
    colour, _, category = asset.partition("_")
    if colour in COLOURS and category in CATALOGUE:
        return colour, category
    raise ValueError(f"unknown asset {asset!r}: use '<colour>_<category>' or '<category>'; "
                     f"categories {sorted(CATALOGUE)}, colours {sorted(COLOURS)}")


def object_from_asset(name: str, asset: str, position: Sequence[float], yaw: float) -> SceneObject:
    """The object `simSpawnObject(name, asset, pose)` puts in the embedded world (descriptions
    seeded by the name, so the same call always builds the same object)."""
    colour, category = parse_asset(asset)
    return make_object(category, colour, position, yaw, name, np.random.default_rng(zlib.crc32(name.encode())))


def distractors_of(world: World, target: SceneObject) -> list[SceneObject]:
    """The distractors `place_targets` placed for `target`."""
    index = target.name.rsplit("_", 1)[-1]
    return [o for o in world.objects if o.name.startswith(f"distractor_{index}_")]
