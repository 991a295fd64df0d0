"""Vectorised pinhole ray-casting renderer: Scene, DepthPlanar, DepthPerspective, Segmentation.

Camera frame: x forward (optical axis), y right (image +u), z down (image +v). The ray of pixel
(u, v) is x + ((u+0.5) - W/2)/f * y + ((v+0.5) - H/2)/f * z with f = (W/2)/tan(fov/2). The camera
pose is the vehicle pose composed with the camera's mount (position, roll/pitch/yaw).

All requested image types of one camera come from a single ray cast. Speed comes from culling:
every primitive's bounding box is clipped to the near plane (1 cm) and projected to a pixel
rectangle, primitives are visited nearest first, and a primitive whose rectangle already holds
only nearer hits is skipped; each primitive is intersected only with the rays of its rectangle.
Primitives with small rectangles (trees, object parts) are intersected together in one batch.
Measured (scripts/bench_sim_render.py): about 5-8 ms per 256x256 view with Scene + depth on one
core, i.e. 30-45 frames/s for Front, Down, Left and Right together.

Scene: Lambert shading with a fixed sun plus ambient, sky gradient, light distance haze.
Depth: metres, float32; sky pixels read SKY_DEPTH_M (65504, the largest half float, the value
AirSim's float depth saturates at); TravelUAV clips depth at 100 m anyway.
Segmentation: RGB from SEG_PALETTE[seg_id]: 0 ground -> black, sky -> white (SKY_SEG_COLOR),
static primitives 1..99 and scene objects 100..254 (see world.py) -> fixed random colours.
"""

from __future__ import annotations

import math
from functools import lru_cache
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel.geometry import quat_multiply, quat_to_matrix, rotate_rows, vec_norm
from aerialvla.sim.cameras import CameraSpec
from aerialvla.sim.world import (
    HIT_KERNELS,
    SKY_SEG_ID,
    World,
    ground_hit,
    safe_inverse,
)

SCENE, DEPTH_PLANAR, DEPTH_PERSPECTIVE, SEGMENTATION = 0, 1, 2, 5
SUPPORTED_IMAGE_TYPES = (SCENE, DEPTH_PLANAR, DEPTH_PERSPECTIVE, SEGMENTATION)
SKY_DEPTH_M = 65504.0
NEAR_M = 0.01
# Primitives covering at most this many pixels are intersected together in one batch: for them
# numpy's per-call overhead, not the pixel count, would dominate a per-primitive loop.
SMALL_RECT_PX = 1024

SUN_DIRECTION = np.array([0.4, 0.25, -0.88]) / vec_norm([0.4, 0.25, -0.88])  # towards the sun
AMBIENT, DIFFUSE = 0.4, 0.6
HAZE_M = 1500.0  # distance at which the haze reaches 1 - 1/e
_HAZE_COLOR = np.array([200.0, 218.0, 235.0])


def _palette() -> NDArray[np.uint8]:
    """256 fixed colours, index = seg id; distinct (checked by the tests)."""
    pal = np.random.default_rng(20240605).integers(24, 232, size=(256, 3)).astype(np.uint8)
    pal[0] = (0, 0, 0)
    return pal


SEG_PALETTE = _palette()
SKY_SEG_COLOR = (255, 255, 255)

# Box corners as (lo|hi) selectors and the box's 12 edges as corner pairs.
_CORNER_SEL = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=bool)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                   if bin(a ^ b).count("1") == 1])


@lru_cache(maxsize=16)
def _camera_rays(width: int, height: int, fov_deg: float) -> tuple[NDArray, ...]:
    """Unit ray directions in the camera frame, (H, W) float32 each, and sqrt(1 + u^2 + v^2)."""
    f = CameraSpec("rays", width, height, fov_deg).focal_px
    u = ((np.arange(width) + 0.5) - width / 2.0) / f
    v = ((np.arange(height) + 0.5) - height / 2.0) / f
    uu, vv = np.meshgrid(u, v)
    norm = np.sqrt(1.0 + uu * uu + vv * vv)
    out = tuple(a.astype(np.float32) for a in (1.0 / norm, uu / norm, vv / norm, norm))
    for a in out:
        a.setflags(write=False)
    return out


def camera_pose(position: NDArray, orientation_xyzw: NDArray, camera: CameraSpec
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World position and (x, y, z, w) orientation of `camera` on a vehicle at this pose."""
    r_wb = quat_to_matrix(orientation_xyzw)
    pos = np.asarray(position, dtype=np.float64) + rotate_rows(camera.position, r_wb.T)
    return pos, quat_multiply(orientation_xyzw, camera.orientation_body())


def _rect_bounds(packed, origin: NDArray, r_wc: NDArray, camera: CameraSpec
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """Per primitive: pixel rectangle (r0, r1, c0, c1) of its clipped, projected bounding box,
    a visibility flag, and the distance from the camera to the bounding box."""
    lo, hi = packed.lo, packed.hi
    corners = np.where(_CORNER_SEL[None], hi[:, None, :], lo[:, None, :])  # (P, 8, 3)
    cam = rotate_rows(corners - origin, r_wc)  # camera frame: x depth, y right, z down
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (P, 12, 3)
    ax, bx = a[..., 0], b[..., 0]
    crossing = (ax - NEAR_M) * (bx - NEAR_M) < 0
    s = np.where(crossing, (NEAR_M - ax) / np.where(crossing, bx - ax, 1.0), 0.0)
    clipped = a + s[..., None] * (b - a)
    pts = np.concatenate([cam, clipped], axis=1)  # (P, 20, 3)
    valid = np.concatenate([cam[..., 0] >= NEAR_M, crossing], axis=1)
    depth = np.where(valid, pts[..., 0], 1.0)
    f = camera.focal_px
    u = f * pts[..., 1] / depth + camera.width / 2.0 - 0.5
    v = f * pts[..., 2] / depth + camera.height / 2.0 - 0.5
    big = 1e9
    umin = np.where(valid, u, big).min(axis=1)
    umax = np.where(valid, u, -big).max(axis=1)
    vmin = np.where(valid, v, big).min(axis=1)
    vmax = np.where(valid, v, -big).max(axis=1)
    # One pixel of margin absorbs the float32 rounding of the ray directions.
    c0 = np.clip(np.floor(umin) - 1, 0, camera.width).astype(np.int64)
    c1 = np.clip(np.ceil(umax) + 2, 0, camera.width).astype(np.int64)
    r0 = np.clip(np.floor(vmin) - 1, 0, camera.height).astype(np.int64)
    r1 = np.clip(np.ceil(vmax) + 2, 0, camera.height).astype(np.int64)
    visible = valid.any(axis=1) & (c1 > c0) & (r1 > r0)
    gap = np.maximum(np.maximum(lo - origin, origin - hi), 0.0)
    dist = np.sqrt((gap * gap).sum(axis=1))
    return np.stack([r0, r1, c0, c1], axis=1), visible, dist


def _cast_small(packed, ks: NDArray, rects: NDArray, origin: tuple[float, float, float],
                rays: tuple[NDArray, ...], t: NDArray, idx: NDArray) -> None:
    """Intersect many primitives with small pixel rectangles in one vectorised batch: one entry
    per (primitive, pixel of its rectangle), per-entry parameters, a per-pixel minimum."""
    width = t.shape[1]
    r0, r1, c0, c1 = (rects[ks, j] for j in range(4))
    w = c1 - c0
    sizes = (r1 - r0) * w
    prim = np.repeat(ks, sizes)
    local = np.arange(prim.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    w_e = np.repeat(w, sizes)
    pix = (np.repeat(r0, sizes) + local // w_e) * width + np.repeat(c0, sizes) + local % w_e
    flat = [a.reshape(-1) for a in rays]
    t_flat, idx_flat = t.reshape(-1), idx.reshape(-1)
    hits_pix, hits_t, hits_k = [], [], []
    kind_e = packed.kind[prim]
    for kind, kernel in HIT_KERNELS.items():
        sel = kind_e == kind
        if not sel.any():
            continue
        e, pk = pix[sel], prim[sel]
        params = [col[pk] for col in packed.params_t]
        tk = kernel(params, *origin, *(a[e] for a in flat))
        hit = tk < t_flat[e]
        hits_pix.append(e[hit])
        hits_t.append(tk[hit])
        hits_k.append(pk[hit])
    if not hits_pix:
        return
    e, tk, pk = np.concatenate(hits_pix), np.concatenate(hits_t), np.concatenate(hits_k)
    np.minimum.at(t_flat, e, tk)
    win = tk == t_flat[e]
    idx_flat[e[win]] = pk[win]


def cast_camera(world: World, origin: NDArray, r_wc: NDArray, camera: CameraSpec):
    """Ray-cast one pinhole camera: t (H, W) float32 distances (inf = sky), primitive index (H, W)
    (-1 = ground or sky), world ray directions (3, H, W) float32, the packed primitives used."""
    cx, cy, cz, _ = _camera_rays(camera.width, camera.height, camera.fov_deg)
    r = r_wc.astype(np.float32)
    dx = r[0, 0] * cx + r[0, 1] * cy + r[0, 2] * cz
    dy = r[1, 0] * cx + r[1, 1] * cy + r[1, 2] * cz
    dz = r[2, 0] * cx + r[2, 1] * cy + r[2, 2] * cz
    ix, iy, iz = safe_inverse(dx), safe_inverse(dy), safe_inverse(dz)
    dxy2 = np.maximum(dx * dx + dy * dy, np.float32(1e-30))
    ox, oy, oz = (float(v) for v in origin)
    t = ground_hit(oz, dz, iz).astype(np.float32)
    idx = np.full(t.shape, -1, dtype=np.intp)  # intp: fancy indexing with int32 is 3x slower
    packed = world.packed
    if len(packed.names):
        rects, visible, dist = _rect_bounds(packed, np.asarray(origin, dtype=np.float64), r_wc, camera)
        area = (rects[:, 1] - rects[:, 0]) * (rects[:, 3] - rects[:, 2])
        small = visible & (area <= SMALL_RECT_PX)
        order = np.nonzero(visible & ~small)[0]
        order = order[np.argsort(dist[order], kind="stable")]
        kinds = packed.kind
        rows = packed.param_rows
        for k, (r0, r1, c0, c1), near in zip(order.tolist(), rects[order].tolist(),
                                             dist[order].tolist()):
            t_sub = t[r0:r1, c0:c1]
            if t_sub.max() <= near:
                continue  # everything in the rectangle is already nearer than this primitive
            sl = (slice(r0, r1), slice(c0, c1))
            tk = HIT_KERNELS[int(kinds[k])](rows[k], ox, oy, oz, dx[sl], dy[sl], dz[sl],
                                            ix[sl], iy[sl], iz[sl], dxy2[sl])
            closer = tk < t_sub
            np.copyto(t_sub, tk, where=closer)
            np.copyto(idx[sl], k, where=closer)
        if small.any():
            _cast_small(packed, np.nonzero(small)[0], rects, (ox, oy, oz),
                        (dx, dy, dz, ix, iy, iz, dxy2), t, idx)
    return t, idx, np.stack([dx, dy, dz]), packed


def render(world: World, position: NDArray, orientation_xyzw: NDArray, camera: CameraSpec,
           image_types: Sequence[int]) -> dict[int, NDArray]:
    """Images of `camera` on a vehicle at (position, orientation), keyed by AirSim ImageType:
    0 Scene uint8 HxWx3 RGB, 1 DepthPlanar float32 HxW m, 2 DepthPerspective float32 HxW m,
    5 Segmentation uint8 HxWx3 RGB."""
    types = list(dict.fromkeys(int(i) for i in image_types))
    unsupported = [i for i in types if i not in SUPPORTED_IMAGE_TYPES]
    if unsupported:
        raise ValueError(f"unsupported image types {unsupported}; supported {SUPPORTED_IMAGE_TYPES}")
    origin, q = camera_pose(position, orientation_xyzw, camera)
    t, idx, d, packed = cast_camera(world, origin, quat_to_matrix(q), camera)
    h, w = t.shape
    out: dict[int, NDArray] = {}
    sky = ~np.isfinite(t)
    if DEPTH_PERSPECTIVE in types:
        out[DEPTH_PERSPECTIVE] = np.where(sky, np.float32(SKY_DEPTH_M), t)
    if DEPTH_PLANAR in types:
        norm = _camera_rays(camera.width, camera.height, camera.fov_deg)[3]
        out[DEPTH_PLANAR] = np.where(sky, np.float32(SKY_DEPTH_M), t / norm)
    if SCENE in types or SEGMENTATION in types:
        tf = t.reshape(-1)
        normal, albedo, seg = world.surface(origin, tuple(d.reshape(3, -1)), tf, idx.reshape(-1),
                                            packed)
        if SCENE in types:
            out[SCENE] = _shade(albedo, normal, tf, sky.reshape(-1)).reshape(h, w, 3)
        if SEGMENTATION in types:
            out[SEGMENTATION] = _seg_rgb(seg).reshape(h, w, 3)
    return {i: out[i] for i in types}


def _seg_rgb(seg: NDArray[np.int32]) -> NDArray[np.uint8]:
    rgb = SEG_PALETTE[np.maximum(seg, 0)]
    rgb[seg == SKY_SEG_ID] = SKY_SEG_COLOR
    return rgb


# exp(-r) on [0, ln 2): Taylor coefficients (-1)^n / n!, degree 7 (truncation error < 1.3e-6).
_EXP_NEG_COEFFS = tuple(np.float32((-1) ** n / math.factorial(n)) for n in range(7, -1, -1))
_LN2 = np.float32(0.6931471805599453)  # ln 2 as a literal: no libm call
_INV_LN2 = np.float32(1.4426950408889634)


def _exp_neg(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """exp(-x) for x >= 0, float32, from IEEE-exact operations only (+, *, floor, ldexp): np.exp
    runs an AVX-512, AVX2 or baseline kernel chosen by the CPU, whose results differ in the last
    bit, and that flips shaded pixels; these give the same bits on every machine. In place where
    possible: every image-sized temporary costs page faults."""
    r = np.minimum(x, np.float32(80.0))  # exp(-80) ~ 2e-35 is still a normal float32; far is far
    k = np.multiply(r, _INV_LN2)
    np.floor(k, out=k)
    p = np.multiply(k, _LN2)
    r -= p  # x = k ln 2 + r
    np.multiply(r, _EXP_NEG_COEFFS[0], out=p)  # Horner
    p += _EXP_NEG_COEFFS[1]
    for c in _EXP_NEG_COEFFS[2:]:
        p *= r
        p += c
    e = k.astype(np.int32)
    np.negative(e, out=e)
    return np.ldexp(p, e, out=p)


def _shade(albedo, normal, t: NDArray, sky: NDArray) -> NDArray[np.uint8]:
    """Lambert (fixed sun + ambient) and distance haze; the sky keeps its own colour."""
    lx, ly, lz = (float(v) for v in SUN_DIRECTION)
    lambert = normal[0] * lx + normal[1] * ly + normal[2] * lz
    light = AMBIENT + DIFFUSE * np.maximum(lambert, 0.0)
    keep = _exp_neg(np.where(sky, np.float32(0), t) * np.float32(1.0 / HAZE_M))
    light = np.where(sky, np.float32(1), light * keep)
    fog = np.where(sky, np.float32(0), 1.0 - keep)
    return np.stack([albedo[c] * light + (fog * float(_HAZE_COLOR[c]) + 0.5) for c in range(3)],
                    axis=-1).clip(0, 255).astype(np.uint8)
