import hashlib
import math

import numpy as np
import pytest

from aerialvla.sim.catalogue import (
    CATALOGUE,
    CATEGORIES,
    COLOURS,
    GROUPS,
    distractors_of,
    make_object,
    place_targets,
)
from aerialvla.sim.maps import DEFAULT_MAPS, MAP_STYLES, build_world, seed_of, style_of
from aerialvla.sim.world import Box, Cylinder, SceneObject, Sphere, World

RED, GREEN, BLUE = (200, 0, 0), (0, 200, 0), (0, 0, 200)


def small_world(objects=()) -> World:
    return World(
        name="unit", seed=0, style="test", half_extent=50.0,
        static=[
            Box((10.0, -5.0, -20.0), (12.0, 5.0, 0.0), RED, "wall", 1),
            Cylinder(0.0, 10.0, 1.0, -4.0, 0.0, GREEN, "pole", 2),
            Sphere((-10.0, 0.0, -5.0), 2.0, BLUE, "ball", 3),
        ],
        objects=objects,
    )


def cast(world, origin, direction):
    t, seg, normal, color = world.ray_cast(np.array([origin], float), np.array([direction], float))
    return float(t[0]), int(seg[0]), normal[0], tuple(int(c) for c in color[0])


# ---------------------------------------------------------------- ray casting
def test_ray_cast_ground_and_sky():
    w = small_world()
    t, seg, normal, _ = cast(w, (3.0, -30.0, -25.0), (0.0, 0.0, 1.0))
    assert t == 25.0 and seg == 0
    np.testing.assert_array_equal(normal, [0.0, 0.0, -1.0])
    t, seg, normal, _ = cast(w, (3.0, -30.0, -25.0), (0.0, 0.0, -1.0))
    assert t == math.inf and seg == -1
    np.testing.assert_array_equal(normal, [0.0, 0.0, 0.0])


def test_ray_cast_box_cylinder_sphere_exact():
    w = small_world()
    t, seg, normal, color = cast(w, (0.0, 0.0, -5.0), (1.0, 0.0, 0.0))
    assert (t, seg, color) == (10.0, 1, RED)
    np.testing.assert_array_equal(normal, [-1.0, 0.0, 0.0])
    t, seg, normal, color = cast(w, (0.0, 0.0, -2.0), (0.0, 1.0, 0.0))  # side of the pole
    assert (t, seg, color) == (9.0, 2, GREEN)
    np.testing.assert_allclose(normal, [0.0, -1.0, 0.0], atol=1e-6)
    t, seg, normal, _ = cast(w, (0.0, 10.0, -10.0), (0.0, 0.0, 1.0))  # top cap of the pole
    assert (t, seg) == (6.0, 2)
    np.testing.assert_array_equal(normal, [0.0, 0.0, -1.0])
    t, seg, normal, color = cast(w, (0.0, 0.0, -5.0), (-1.0, 0.0, 0.0))
    assert (t, seg, color) == (8.0, 3, BLUE)
    np.testing.assert_allclose(normal, [1.0, 0.0, 0.0], atol=1e-6)
    d = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)  # 45 degrees down onto the wall's top face
    t, seg, normal, _ = cast(w, (0.0, 0.0, -31.0), d)
    assert t == pytest.approx(11.0 * math.sqrt(2.0), abs=1e-9) and seg == 1
    np.testing.assert_array_equal(normal, [0.0, 0.0, -1.0])


def test_ray_from_inside_a_primitive_passes_through_it():
    w = small_world()
    t, seg, _, _ = cast(w, (11.0, 0.0, -5.0), (0.0, 0.0, 1.0))
    assert (t, seg) == (5.0, 0)  # the ground below, not the wall it starts in


# ---------------------------------------------------------------- collision and clearance
def test_collides_and_clearance():
    w = small_world()
    assert w.collides(np.array([9.6, 0.0, -5.0]), 0.5) == "wall"
    assert w.collides(np.array([9.4, 0.0, -5.0]), 0.5) is None
    assert w.collides(np.array([0.0, -30.0, -0.3]), 0.5) == "ground"
    assert w.collides(np.array([0.0, 10.0, -4.4]), 0.5) == "pole"
    np.testing.assert_allclose(
        w.clearance(np.array([[7.0, 0.0, -5.0], [11.0, 0.0, -5.0], [-10.0, 0.0, -12.0],
                              [0.0, 13.0, -2.0], [0.0, 10.0, -7.0]])),
        [3.0, 0.0, 5.0, 2.0, 3.0], atol=1e-12)


def test_obstacles_2d():
    assert small_world().obstacles_2d() == [
        ("box", 10.0, -5.0, 12.0, 5.0, -20.0),
        ("cyl", 0.0, 10.0, 1.0, -4.0),
        ("cyl", -10.0, 0.0, 2.0, -7.0),
    ]


# ---------------------------------------------------------------- objects
def test_spawn_destroy_pose_and_list():
    rng = np.random.default_rng(0)
    car = make_object("car", "red", (0.0, -20.0, 0.0), math.pi / 2, "target_car_red_00", rng)
    dog = make_object("dog", "brown", (5.0, -20.0, 0.0), 0.0, "distractor_00_category_dog", rng)
    w = small_world([car, dog])
    assert [o.primitives[0].seg_id for o in w.objects] == [100, 101]
    assert all(p.name == "target_car_red_00" and p.seg_id == 100 for p in w.objects[0].primitives)
    assert w.collides(np.array([0.0, -20.0, -1.0]), 0.3) == "target_car_red_00"
    pos, q = w.object_pose("target_car_red_00")
    np.testing.assert_array_equal(pos, [0.0, -20.0, 0.0])
    np.testing.assert_allclose(q, [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-12)
    pos, q = w.object_pose("wall")
    np.testing.assert_array_equal(pos, [11.0, 0.0, -10.0])
    assert w.object_pose("nothing") is None
    assert w.list_objects() == ["wall", "pole", "ball", "target_car_red_00", "distractor_00_category_dog"]
    assert w.list_objects("target_.*") == ["target_car_red_00"]
    assert w.list_objects("car") == []  # a full match, as AirSim's
    with pytest.raises(ValueError, match="already exists"):
        w.spawn_object(car)
    assert w.destroy_object("target_car_red_00") is True
    assert w.destroy_object("target_car_red_00") is False
    assert w.collides(np.array([0.0, -20.0, -1.0]), 0.3) is None
    w.spawn_object(make_object("van", "white", (0.0, 20.0, 0.0), 0.0, "van", rng))
    assert w.get_object("van").primitives[0].seg_id == 100  # the freed id is reused


# ---------------------------------------------------------------- catalogue
def test_catalogue_breadth():
    assert len(CATEGORIES) >= 12
    assert set(CATEGORIES.values()) == set(GROUPS)
    for group in GROUPS:
        assert sum(g == group for g in CATEGORIES.values()) >= 3
    rng = np.random.default_rng(1)
    for name, cat in CATALOGUE.items():
        assert len(cat.colours) >= 3 and set(cat.colours) <= set(COLOURS)
        for colour in cat.colours:
            for context in ((), ("next to a tree", "on the grass")):
                obj = make_object(name, colour, (0.0, 0.0, 0.0), 0.0, "o", rng, context=context)
                assert len(set(obj.descriptions)) >= 3
                assert all(colour in d and (cat.nouns[0] in d or cat.nouns[1] in d)
                           for d in obj.descriptions)
                if context:
                    assert obj.descriptions[0].endswith("next to a tree")
                    assert "on the grass" in obj.descriptions[1]


def test_every_colour_has_a_same_colour_distractor_in_every_style():
    for style in ("city", "town", "park"):
        for name, cat in CATALOGUE.items():
            if style not in cat.styles:
                continue
            for colour in cat.colours:
                assert any(o != name and colour in k.colours and style in k.styles
                           for o, k in CATALOGUE.items()), (style, name, colour)


def _extent(obj: SceneObject) -> np.ndarray:
    w = World(name="o", seed=0, style="test", half_extent=10.0, static=[], objects=[obj])
    return w.packed.hi.max(axis=0) - w.packed.lo.min(axis=0)


def test_objects_are_real_size_and_yaw_snaps_to_quarter_turns():
    rng = np.random.default_rng(0)
    car = make_object("car", "blue", (3.0, 4.0, 0.0), 0.3, "car", rng)
    assert car.yaw == 0.0
    np.testing.assert_allclose(_extent(car), [4.5, 1.8, 1.5], atol=1e-12)
    turned = make_object("car", "blue", (3.0, 4.0, 0.0), math.pi / 2 - 0.2, "car", rng)
    assert turned.yaw == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(_extent(turned), [1.8, 4.5, 1.5], atol=1e-12)
    bus = make_object("bus", "yellow", (0.0, 0.0, 0.0), 0.0, "bus", rng)
    np.testing.assert_allclose(_extent(bus), [11.02, 2.55, 3.2], atol=1e-12)
    with pytest.raises(ValueError, match="comes in"):
        make_object("cow", "purple", (0.0, 0.0, 0.0), 0.0, "cow", rng)


# ---------------------------------------------------------------- maps
def test_seed_and_style_of_map_names():
    digest = hashlib.sha256(b"CityBlocks").digest()
    assert seed_of("CityBlocks") == int.from_bytes(digest[:8], "big") >> 1
    assert [style_of(m) for m in DEFAULT_MAPS] == ["city", "town", "park"]
    assert set(MAP_STYLES) == {"city", "town", "park"}
    assert style_of("NewYorkCity") == "city"
    assert style_of("Carla_Town03") == "town"
    assert style_of("ModularPark") == "park"
    assert style_of("ParkTown") == "town"  # the last style word wins
    with pytest.raises(ValueError, match="no style"):
        style_of("TropicalIsland")


@pytest.fixture(scope="module")
def worlds():
    return {m: build_world(m) for m in DEFAULT_MAPS}


def test_same_name_builds_the_same_world(worlds):
    again = build_world("LowTown")
    first = worlds["LowTown"]
    assert again.seed == first.seed == seed_of("LowTown")
    assert again.static == first.static
    assert again.objects == first.objects
    np.testing.assert_array_equal(again.ground.colors, first.ground.colors)
    other = build_world("LowTown", seed=7)
    assert other.seed == 7 and other.static != first.static


def _tops(world: World, kinds: tuple[str, ...]) -> dict[str, float]:
    """Height (m above ground) of each named static item of the given kinds."""
    out: dict[str, float] = {}
    for p in world.static:
        if p.name.split("_")[0] in kinds and isinstance(p, Box):
            out[p.name] = max(out.get(p.name, 0.0), -p.lo[2])
    return out


def test_city_is_tall_and_dense(worlds):
    w = worlds["CityBlocks"]
    towers = _tops(w, ("tower",))
    buildings = _tops(w, ("building",))
    assert len(buildings) >= 60
    # Each footprint's top: a tower's on its podium, else the building's own.
    podiums = {n for n in buildings if buildings[n] < 30.0}
    assert len(podiums) == len(towers)
    assert all(30.0 <= h <= 120.0 for n, h in buildings.items() if n not in podiums)
    assert all(70.0 < h <= 120.0 for h in towers.values())
    tops = [h for n, h in buildings.items() if n not in podiums] + list(towers.values())
    assert sum(h >= 60.0 for h in tops) >= 10


def test_city_streets_have_facades_near_and_open_crossings(worlds):
    """The geometry filter needs both: side obstacles within 20 m and lateral-clear frames."""
    w = worlds["CityBlocks"]
    rng = np.random.default_rng(3)
    pts = []
    while len(pts) < 400:
        x, y = rng.uniform(-180.0, 180.0, 2)
        if w.ground_class(x, y) in ("road", "marking"):
            pts.append((x, y, -rng.uniform(20.0, 40.0)))
    near = w.clearance(np.array(pts)) < 20.0
    assert 0.5 < near.mean() < 0.97


def test_town_is_low_and_park_is_trees(worlds):
    town = worlds["LowTown"]
    houses, shops = _tops(town, ("house",)), _tops(town, ("shop",))
    assert len(houses) >= 40 and len(shops) >= 3
    assert all(4.0 <= h <= 9.0 for h in houses.values())
    assert all(6.0 <= h <= 16.0 for h in shops.values())
    park = worlds["ForestPark"]
    trees = {}
    for p in park.static:
        if p.name.split("_")[0] in ("tree", "pine"):
            top = p.center[2] - p.radius if isinstance(p, Sphere) else p.z_top
            trees[p.name] = min(trees.get(p.name, 0.0), top)
    assert len(trees) >= 150
    assert all(8.0 <= -top <= 25.0 + 1e-9 for top in trees.values())
    for name in ("grass", "dirt", "water", "lot"):
        assert name in {park.ground_class(x, y) for x in range(-195, 196, 5) for y in range(-195, 196, 5)}


def test_every_map_has_targets_with_distractors(worlds):
    for w in worlds.values():
        targets = [o for o in w.objects if o.name.startswith("target_")]
        assert len(targets) == 10 and len(w.objects) == 30
        seg_ids = [o.primitives[0].seg_id for o in w.objects]
        assert len(set(seg_ids)) == 30 and min(seg_ids) >= 100 and max(seg_ids) <= 254
        for t in targets:
            assert CATALOGUE[t.category].styles >= {w.style}
            assert w.ground_class(t.position[0], t.position[1]) in CATALOGUE[t.category].grounds | {"marking"}
            ds = distractors_of(w, t)
            assert len(ds) == 2
            same_cat, same_col = ds
            assert same_cat.category == t.category and same_cat.colour != t.colour
            assert same_col.colour == t.colour and same_col.category != t.category
            for d in ds:
                dist = math.dist(d.position[:2], t.position[:2])
                assert 6.0 <= dist <= 25.0


def test_place_targets_restricted_categories():
    w = World(name="flat", seed=0, style="test", half_extent=100.0, static=[])
    targets = place_targets(w, np.random.default_rng(5), 3, categories=["barrel", "bench"])
    assert [t.category in ("barrel", "bench") for t in targets] == [True] * 3
    assert [t.name[-2:] for t in targets] == ["00", "01", "02"]
    more = place_targets(w, np.random.default_rng(6), 1, categories=["dog"])
    assert more[0].name.startswith("target_dog_") and more[0].name.endswith("_03")
    assert len(w.objects) == 12
