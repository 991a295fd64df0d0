import math

import numpy as np
import pytest

from aerialvla.kernel.geometry import quat_from_euler, quat_to_matrix
from aerialvla.sim.cameras import CameraSpec, load_camera_table
from aerialvla.sim.maps import DEFAULT_MAPS, build_world
from aerialvla.sim.render import (
    DEPTH_PERSPECTIVE,
    DEPTH_PLANAR,
    SCENE,
    SEG_PALETTE,
    SEGMENTATION,
    SKY_DEPTH_M,
    SKY_SEG_COLOR,
    _camera_rays,
    camera_pose,
    render,
)
from aerialvla.sim.world import Box, World

CAMS = load_camera_table()
LEVEL = quat_from_euler(0.0, 0.0, 0.0)
ALL_TYPES = (SCENE, DEPTH_PLANAR, DEPTH_PERSPECTIVE, SEGMENTATION)


def world_of(*static) -> World:
    return World(name="unit", seed=0, style="test", half_extent=100.0, static=list(static))


def test_wall_at_ten_metres_depth_is_exact():
    # FrontCamera sits 1 m ahead of the body: camera at x = 0, wall face at x = 10.
    wall = Box((10.0, -500.0, -500.0), (11.0, 500.0, 0.0), (180, 40, 40), "wall", 7)
    out = render(world_of(wall), np.array([-1.0, 0.0, -50.0]), LEVEL, CAMS["FrontCamera"], ALL_TYPES)
    planar, persp = out[DEPTH_PLANAR], out[DEPTH_PERSPECTIVE]
    assert planar.shape == (256, 256) and planar.dtype == np.float32
    np.testing.assert_allclose(planar, 10.0, atol=0.01)
    corner = 10.0 * math.sqrt(1.0 + 2.0 * (127.5 / 128.0) ** 2)
    for r, c in ((0, 0), (0, 255), (255, 0), (255, 255)):
        assert abs(float(persp[r, c]) - corner) < 0.01
    norm = _camera_rays(256, 256, 90.0)[3]
    np.testing.assert_allclose(persp, planar * norm, rtol=1e-6)
    assert (out[SEGMENTATION] == SEG_PALETTE[7]).all()


def test_ground_depth_from_altitude_down_camera():
    out = render(world_of(), np.array([5.0, -7.0, -37.5]), LEVEL, CAMS["DownCamera"],
                 (DEPTH_PLANAR, DEPTH_PERSPECTIVE, SEGMENTATION))
    np.testing.assert_allclose(out[DEPTH_PLANAR], 37.5, atol=0.01)
    centre = out[DEPTH_PERSPECTIVE][127:129, 127:129]
    np.testing.assert_allclose(centre, 37.5 * math.sqrt(1 + 2 * (0.5 / 128) ** 2), atol=0.01)
    assert (out[SEGMENTATION] == 0).all()  # ground is seg id 0, black


def test_sky_depth_and_colour():
    out = render(world_of(), np.array([0.0, 0.0, -10.0]), LEVEL, CAMS["FrontCamera"], ALL_TYPES)
    assert out[DEPTH_PERSPECTIVE][0, 0] == np.float32(SKY_DEPTH_M)
    assert out[DEPTH_PLANAR][0, 0] == np.float32(SKY_DEPTH_M)
    assert tuple(out[SEGMENTATION][0, 0]) == SKY_SEG_COLOR
    assert (out[SEGMENTATION][:128] == SKY_SEG_COLOR).all()  # level camera: upper half is sky
    assert (out[SEGMENTATION][128:] == 0).all()
    top, horizon = out[SCENE][0, 128].astype(int), out[SCENE][127, 128].astype(int)
    assert top[2] > top[0] and horizon.sum() > top.sum()  # blue zenith, pale horizon


def _seg_mask(out, seg_id):
    return (out[SEGMENTATION] == SEG_PALETTE[seg_id]).all(axis=-1)


def test_down_camera_image_top_is_body_forward():
    ahead = Box((8.0, -2.0, -1.0), (12.0, 2.0, 0.0), (0, 0, 200), "ahead", 5)
    behind = Box((-12.0, -2.0, -1.0), (-8.0, 2.0, 0.0), (0, 200, 0), "behind", 6)
    yaw = math.radians(30.0)
    rot = quat_to_matrix(quat_from_euler(0.0, 0.0, yaw))
    # Same scene turned by 30 degrees, vehicle turned with it: the image must not change.
    turned = [Box(tuple(np.minimum(rot @ b.lo, rot @ b.hi)), tuple(np.maximum(rot @ b.lo, rot @ b.hi)),
                  b.color, b.name, b.seg_id) for b in (ahead, behind)]
    for scene, q in (((ahead, behind), LEVEL), (tuple(turned), quat_from_euler(0.0, 0.0, yaw))):
        out = render(world_of(*scene), np.array([0.0, 0.0, -20.0]), q, CAMS["DownCamera"], (SEGMENTATION,))
        rows_a = np.nonzero(_seg_mask(out, 5).any(axis=1))[0]
        rows_b = np.nonzero(_seg_mask(out, 6).any(axis=1))[0]
        assert rows_a.size and rows_b.size
        assert rows_a.max() < 128 <= rows_b.min()


def test_side_cameras_see_their_side_and_front_has_right_on_the_right():
    left_box = Box((-3.0, -25.0, -20.0), (3.0, -20.0, 0.0), (200, 200, 0), "left", 11)
    right_box = Box((10.0, 4.0, -12.0), (12.0, 8.0, 0.0), (0, 200, 200), "right", 12)
    w = world_of(left_box, right_box)
    pos = np.array([0.0, 0.0, -10.0])
    left = render(w, pos, LEVEL, CAMS["LeftCamera"], (SEGMENTATION, DEPTH_PLANAR))
    right = render(w, pos, LEVEL, CAMS["RightCamera"], (SEGMENTATION,))
    assert _seg_mask(left, 11).sum() > 1000 and not _seg_mask(left, 12).any()
    assert not _seg_mask(right, 11).any()
    # LeftCamera sits at y = -1: the box face at y = -20 is 19 m away along its axis.
    np.testing.assert_allclose(left[DEPTH_PLANAR][128, 128], 19.0, atol=0.01)
    front = render(w, pos, LEVEL, CAMS["FrontCamera"], (SEGMENTATION,))
    cols = np.nonzero(_seg_mask(front, 12).any(axis=0))[0]
    assert cols.size and cols.min() > 128
    # Yawing the vehicle 90 degrees right turns FrontCamera to where RightCamera looked.
    turned = render(w, pos, quat_from_euler(0.0, 0.0, math.pi / 2), CAMS["FrontCamera"], (SEGMENTATION,))
    assert not _seg_mask(turned, 11).any()


def test_any_resolution_and_fov():
    cam = CameraSpec("Wide", width=96, height=40, fov_deg=60.0)
    out = render(world_of(), np.array([0.0, 0.0, -10.0]), LEVEL, cam, ALL_TYPES)
    assert out[SCENE].shape == (40, 96, 3) and out[SCENE].dtype == np.uint8
    assert out[DEPTH_PLANAR].shape == (40, 96)
    assert out[SEGMENTATION].shape == (40, 96, 3)
    assert list(out) == list(ALL_TYPES)
    with pytest.raises(ValueError, match="unsupported"):
        render(world_of(), np.zeros(3), LEVEL, cam, (3,))


def test_shading_lit_roof_brighter_than_shadowed_wall():
    grey = (150, 150, 150)
    block = Box((10.0, -5.0, -10.0), (20.0, 5.0, 0.0), grey, "block", 1)
    out = render(world_of(block), np.array([-1.0, 0.0, -20.0]), quat_from_euler(0.0, -0.6, 0.0),
                 CAMS["FrontCamera"], (SCENE, SEGMENTATION))
    seg = _seg_mask(out, 1)
    rows = np.nonzero(seg.any(axis=1))[0]
    roof = out[SCENE][rows.min() + 2, 128].astype(int)
    wall = out[SCENE][rows.max() - 2, 128].astype(int)  # the west face, turned away from the sun
    assert roof.sum() > wall.sum() + 60


@pytest.fixture(scope="module")
def maps():
    return {m: build_world(m) for m in DEFAULT_MAPS}


def _poses(world, n, rng):
    for _ in range(n):
        pos = np.array([*rng.uniform(-150.0, 150.0, 2), -rng.uniform(3.0, 45.0)])
        yield pos, quat_from_euler(*rng.uniform(-0.3, 0.3, 2), rng.uniform(-math.pi, math.pi))


def test_culled_render_equals_brute_force_ray_cast(maps):
    """Every pixel of the culled renderer agrees with World.ray_cast over all primitives."""
    rng = np.random.default_rng(11)
    names = ("FrontCamera", "DownCamera", "LeftCamera", "RightCamera", "RearCamera")
    for world in maps.values():
        for k, (pos, q) in enumerate(_poses(world, 5, rng)):
            cam = CAMS[names[k % 5]]
            out = render(world, pos, q, cam, (DEPTH_PERSPECTIVE, SEGMENTATION))
            origin, qc = camera_pose(pos, q, cam)
            cx, cy, cz, _ = _camera_rays(cam.width, cam.height, cam.fov_deg)
            dirs = np.stack([cx, cy, cz], -1).reshape(-1, 3).astype(np.float64) @ quat_to_matrix(qc).T
            pick = rng.choice(dirs.shape[0], 1500, replace=False)
            t, seg, _, _ = world.ray_cast(np.broadcast_to(origin, (pick.size, 3)), dirs[pick])
            depth = out[DEPTH_PERSPECTIVE].reshape(-1)[pick]
            near = t < 300.0  # beyond, float32 grazing rays round differently: irrelevant at 100 m clip
            np.testing.assert_allclose(depth[near], t[near], rtol=2e-4, atol=1e-3)
            assert ((depth >= 300.0) == ~near).all()
            seg_rgb = np.where((seg == -1)[:, None], np.array(SKY_SEG_COLOR, np.uint8),
                               SEG_PALETTE[np.maximum(seg, 0)])
            np.testing.assert_array_equal(out[SEGMENTATION].reshape(-1, 3)[pick][near], seg_rgb[near])


def test_renders_are_deterministic_across_builds(maps):
    rng = np.random.default_rng(2)
    for name, world in maps.items():
        again = build_world(name)
        for pos, q in _poses(world, 2, rng):
            for cam in ("FrontCamera", "DownCamera"):
                a = render(world, pos, q, CAMS[cam], ALL_TYPES)
                b = render(again, pos, q, CAMS[cam], ALL_TYPES)
                for i in ALL_TYPES:
                    np.testing.assert_array_equal(a[i], b[i])


def test_city_street_side_views_near_and_clear(maps):
    """Flying a street at 30 m, the side cameras see facades nearer than 20 m at some places and
    open space (crossings, plazas) at others: the two cases the geometry filter tells apart."""
    world = maps["CityBlocks"]
    road = [(x, y) for x in np.arange(-150.0, 151.0, 7.0) for y in np.arange(-150.0, 151.0, 7.0)
            if world.ground_class(x, y) == "road"]
    rng = np.random.default_rng(4)
    mins = []
    for j in rng.choice(len(road), 24, replace=False):
        pos = np.array([*road[j], -30.0])
        side = render(world, pos, LEVEL, CAMS["RightCamera"], (DEPTH_PERSPECTIVE,))[DEPTH_PERSPECTIVE]
        mins.append(float(side.min()))
    near = np.array(mins) < 20.0
    assert 0 < near.sum() < len(mins)


def test_segmentation_palette_is_distinct():
    colours = {tuple(c) for c in SEG_PALETTE.tolist()}
    assert len(colours) == 256 and SKY_SEG_COLOR not in colours
    assert tuple(SEG_PALETTE[0]) == (0, 0, 0)
