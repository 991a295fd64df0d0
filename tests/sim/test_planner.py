import math

import numpy as np
import pytest

from aerialvla.sim.planner import Grid, NoPathError, astar, column_free, occupancy_grid, plan_path, shortcut
from aerialvla.sim.world import Box, Cylinder, World

GREY = (120, 120, 120)


def world_of(*static, half_extent=150.0) -> World:
    return World(name="T", seed=0, style="city", half_extent=half_extent, static=list(static))


def leg_clearances(world, path, step=0.25):
    out = []
    for a, b in zip(path[1:-2], path[2:-1]):
        n = int(math.ceil(np.linalg.norm(b - a) / step)) + 1
        t = np.linspace(0, 1, n)[:, None]
        out.append(world.clearance(a * (1 - t) + b * t).min())
    return np.array(out)


def test_open_world_is_one_straight_leg():
    w = world_of(Box((50, 50, -5), (60, 60, 0), GREY, "low", 1))  # far below the flight level
    path = plan_path(w, np.array([-40.0, 0, 0]), np.array([40.0, 10, 0]), altitude=20, clearance=4, grid_res=2)
    np.testing.assert_array_equal(path, [[-40, 0, 0], [-40, 0, -20], [40, 10, -20], [40, 10, 0]])


def test_wall_is_flown_around_with_clearance():
    wall = Box((-5, -60, -50), (5, 60, 0), GREY, "wall", 1)
    w = world_of(wall)
    start, goal = np.array([-40.0, 0, 0]), np.array([40.0, 0, 0])
    path = plan_path(w, start, goal, altitude=20, clearance=4, grid_res=2)
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    np.testing.assert_array_equal(path[1], [-40, 0, -20])
    np.testing.assert_array_equal(path[-2], [40, 0, -20])
    assert (path[1:-1, 2] == -20).all()
    assert leg_clearances(w, path).min() >= 4.0
    # Around one end of the wall: over y = +-60 plus clearance, two corners, close to the shortest.
    ys = path[2:-2, 1]
    assert len(ys) == 2 and (np.all(ys >= 64) or np.all(ys <= -64))
    shortest = 2 * math.hypot(45, 64)
    length = np.linalg.norm(np.diff(path[1:-1, :2], axis=0), axis=1).sum()
    assert shortest + 10 > length >= shortest


def test_a_low_wall_under_the_flight_level_does_not_count_but_a_tall_one_does():
    w = world_of(Box((-5, -60, -14), (5, 60, 0), GREY, "wall", 1))
    a, b = np.array([-40.0, 0, 0]), np.array([40.0, 0, 0])
    assert len(plan_path(w, a, b, altitude=20, clearance=4, grid_res=2)) == 4  # top 14 m <= 20 - 4
    assert len(plan_path(w, a, b, altitude=17, clearance=4, grid_res=2)) > 4  # top within 4 m of 17


def test_no_path_and_obstructed_columns_raise():
    ring = [Box((-30, -30, -60), (30, -20, 0), GREY, "s", 1), Box((-30, 20, -60), (30, 30, 0), GREY, "n", 2),
            Box((-30, -30, -60), (-20, 30, 0), GREY, "w", 3), Box((20, -30, -60), (30, 30, 0), GREY, "e", 4)]
    w = world_of(*ring)
    with pytest.raises(NoPathError, match="no path"):
        plan_path(w, np.array([0.0, 0, 0]), np.array([80.0, 0, 0]), altitude=20, clearance=4, grid_res=2)
    tree = Cylinder(80, 0, 3, -12, 0, GREY, "tree", 5)
    w = world_of(tree)
    with pytest.raises(NoPathError, match="goal column"):
        plan_path(w, np.array([0.0, 0, 0]), np.array([81.0, 0, 0]), altitude=20, clearance=4, grid_res=2)
    # column_clearance lets a slow descent land closer to an obstacle than a cruise leg may pass
    assert column_free(w, np.array([87.0, 0.0]), clearance=2, grid_res=2)
    assert not column_free(w, np.array([87.0, 0.0]), clearance=4, grid_res=2)


def test_occupancy_inflates_by_clearance_plus_half_a_cell_diagonal():
    w = world_of(Cylinder(0, 0, 2, -30, 0, GREY, "pole", 1))
    g = occupancy_grid(w, (-10, -10, 10, 10), altitude=20, clearance=3, grid_res=1)
    reach = 2 + 3 + math.sqrt(0.5)
    centres = g.centre_of(np.argwhere(np.ones_like(g.blocked)))
    expected = np.hypot(centres[:, 0], centres[:, 1]) < reach
    np.testing.assert_array_equal(g.blocked.reshape(-1), expected)


def test_astar_finds_the_octile_shortest_path_and_shortcut_straightens_it():
    blocked = np.zeros((10, 10), dtype=bool)
    blocked[5, 0:8] = True  # wall with a gap at j = 8, 9
    g = Grid(0.0, 0.0, 1.0, blocked)
    cells = astar(g, (0, 0), (9, 0))
    steps = np.diff(np.array(cells), axis=0)
    cost = sum(math.sqrt(2) if abs(di) and abs(dj) else 1.0 for di, dj in steps)
    assert cells[0] == (0, 0) and cells[-1] == (9, 0)
    # (0,0) -> (4,8) octile 4+4*sqrt2, through the gap (4,8)->(5,8)->(6,8) straight (no cutting
    # the wall's corner), (6,8) -> (9,0) octile 5+3*sqrt2.
    assert cost == pytest.approx(11 + 7 * math.sqrt(2), abs=1e-9)
    assert all(not blocked[c] for c in cells)
    pts = shortcut(g, g.centre_of(np.array(cells)))
    assert len(pts) == 4  # start, the two ends of the gap passage, goal
    assert all(g.segment_free(a, b) for a, b in zip(pts[:-1], pts[1:]))
    blocked[5, :] = True  # the gap closed
    assert astar(g, (0, 0), (9, 0)) is None
