"""The static embedded world: primitives, scene objects, ground texture, ray casting, collision.

Everything is in the AirSim NED world frame, metres: x north, y east, z down, ground plane z = 0
(a point at 30 m altitude has z = -30). Primitives are axis-aligned boxes, vertical cylinders and
spheres. Roads, lots and grass are colours of the ground plane, not geometry.

Segmentation ids: the ground is 0; static primitives carry the id their builder gave them
(1..99); every scene object gets the lowest free id in 100..254 when spawned, written into all its
primitives; ray_cast reports -1 for sky.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel.geometry import quat_from_euler

Color = tuple[int, int, int]
Vec3 = tuple[float, float, float]

GROUND_SEG_ID = 0
SKY_SEG_ID = -1
OBJECT_SEG_IDS = range(100, 255)
GROUND_NAME = "ground"

KIND_BOX, KIND_CYLINDER, KIND_SPHERE = 0, 1, 2
PATTERN_PLAIN, PATTERN_WINDOWS = "plain", "windows"

# A ray is never parallel to an axis in float arithmetic: zero direction components are replaced by
# this (signed) tiny value so the slab test needs no special case and produces no NaN.
_TINY = 1e-30
_SKY_ZENITH = np.array([70.0, 120.0, 200.0])
_SKY_HORIZON = np.array([200.0, 218.0, 235.0])


@dataclass(frozen=True)
class Box:
    """Axis-aligned box, lo < hi componentwise (its top face is at lo[2], negative above ground)."""

    lo: Vec3
    hi: Vec3
    color: Color
    name: str
    seg_id: int
    pattern: str = PATTERN_PLAIN  # "windows": facade texture (floors and window columns) on the sides


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder between z_top (the smaller, higher z) and z_bottom."""

    x: float
    y: float
    radius: float
    z_top: float
    z_bottom: float
    color: Color
    name: str
    seg_id: int


@dataclass(frozen=True)
class Sphere:
    center: Vec3
    radius: float
    color: Color
    name: str
    seg_id: int


Primitive = Box | Cylinder | Sphere


@dataclass(frozen=True)
class SceneObject:
    """A possible target (or distractor) made of primitives given in world coordinates."""

    name: str
    category: str
    colour: str
    position: Vec3  # ground-contact centre, NED (z = 0 for ground objects)
    yaw: float  # radians
    primitives: tuple[Primitive, ...]
    descriptions: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Ground:
    """Colour and class rasters of the ground plane: cell (i, j) covers
    x in [x0 + i*res, x0 + (i+1)*res), y in [y0 + j*res, ...) (rows run north, columns east)."""

    origin: tuple[float, float]
    resolution: float
    colors: NDArray[np.uint8]  # (rows, cols, 3) RGB
    classes: NDArray[np.uint8]  # (rows, cols) index into class_names
    class_names: tuple[str, ...]
    outside_color: Color
    outside_class: str

    def __post_init__(self) -> None:
        # Channel rasters padded with a border of the outside colour: clipping a cell index into
        # the padded range sends every point off the map to the border, so lookups need no mask.
        rows, cols = self.classes.shape
        padded = np.empty((3, rows + 2, cols + 2), dtype=np.uint8)
        padded[:] = np.asarray(self.outside_color, dtype=np.uint8)[:, None, None]
        if rows and cols:
            padded[:, 1:-1, 1:-1] = np.moveaxis(self.colors, 2, 0)
        object.__setattr__(self, "_padded", padded.reshape(3, -1))

    @staticmethod
    def uniform(color: Color, class_name: str = "ground") -> Ground:
        return Ground((0.0, 0.0), 1.0, np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.uint8),
                      (class_name,), color, class_name)

    def channels_at(self, x: NDArray, y: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Ground colour (r, g, b) uint8 arrays under world points (x, y)."""
        rows, cols = self.classes.shape
        i = np.clip((x - self.origin[0]) * (1.0 / self.resolution) + 1.0, 0, rows + 1).astype(np.intp)
        j = np.clip((y - self.origin[1]) * (1.0 / self.resolution) + 1.0, 0, cols + 1).astype(np.intp)
        flat = i * (cols + 2) + j
        return tuple(np.take(self._padded[c], flat) for c in range(3))

    def class_at(self, x: float, y: float) -> str:
        rows, cols = self.classes.shape
        i = math.floor((x - self.origin[0]) / self.resolution)
        j = math.floor((y - self.origin[1]) / self.resolution)
        if not (0 <= i < rows and 0 <= j < cols):
            return self.outside_class
        return self.class_names[int(self.classes[i, j])]


def _columns(a: NDArray) -> tuple[NDArray[np.float32], ...]:
    return tuple(np.ascontiguousarray(a[:, j], dtype=np.float32) for j in range(a.shape[1]))


@dataclass(frozen=True, eq=False)
class _Packed:
    """All primitives (static first, then objects) as arrays, for vectorised queries."""

    kind: NDArray[np.int8]  # (P,)
    params: NDArray[np.float64]  # (P, 6): box lo, hi | cyl x, y, r, z_top, z_bottom | sphere c, r
    lo: NDArray[np.float64]  # (P, 3) bounding box
    hi: NDArray[np.float64]
    color: NDArray[np.uint8]  # (P, 3)
    seg: NDArray[np.int32]  # (P,)
    windows: NDArray[np.bool_]  # (P,) facade texture
    names: tuple[str, ...]  # (P,) static primitive name or owning object's name
    param_rows: tuple[tuple[float, ...], ...] = field(repr=False)  # params as Python floats (fast scalars)
    # float32 columns for the per-pixel surface pass: params, colour, box centre and 1/half size.
    params_t: tuple[NDArray[np.float32], ...] = field(repr=False)
    color_t: tuple[NDArray[np.float32], ...] = field(repr=False)
    centre_t: tuple[NDArray[np.float32], ...] = field(repr=False)
    inv_half_t: tuple[NDArray[np.float32], ...] = field(repr=False)

    @staticmethod
    def build(prims: Sequence[Primitive]) -> _Packed:
        n = len(prims)
        kind = np.zeros(n, np.int8)
        params = np.zeros((n, 6))
        lo = np.zeros((n, 3))
        hi = np.zeros((n, 3))
        for k, p in enumerate(prims):
            if isinstance(p, Box):
                kind[k] = KIND_BOX
                params[k] = (*p.lo, *p.hi)
                lo[k], hi[k] = p.lo, p.hi
            elif isinstance(p, Cylinder):
                kind[k] = KIND_CYLINDER
                params[k] = (p.x, p.y, p.radius, p.z_top, p.z_bottom, 0.0)
                lo[k] = (p.x - p.radius, p.y - p.radius, p.z_top)
                hi[k] = (p.x + p.radius, p.y + p.radius, p.z_bottom)
            elif isinstance(p, Sphere):
                kind[k] = KIND_SPHERE
                params[k] = (*p.center, p.radius, 0.0, 0.0)
                lo[k] = np.asarray(p.center) - p.radius
                hi[k] = np.asarray(p.center) + p.radius
            else:
                raise TypeError(f"not a primitive: {p!r}")
        if n and np.any(hi <= lo):
            bad = int(np.nonzero(np.any(hi <= lo, axis=1))[0][0])
            raise ValueError(f"degenerate primitive {prims[bad]!r}")
        color = np.array([p.color for p in prims], dtype=np.uint8).reshape(n, 3)
        return _Packed(
            kind=kind, params=params, lo=lo, hi=hi, color=color,
            seg=np.array([p.seg_id for p in prims], dtype=np.int32),
            windows=np.array([getattr(p, "pattern", PATTERN_PLAIN) == PATTERN_WINDOWS for p in prims],
                             dtype=bool),
            names=tuple(p.name for p in prims),
            param_rows=tuple(tuple(float(v) for v in row) for row in params),
            params_t=_columns(params),
            color_t=_columns(color),
            centre_t=_columns((lo + hi) / 2.0),
            inv_half_t=_columns(2.0 / np.maximum(hi - lo, 1e-12)),
        )


def safe_inverse(d: NDArray) -> NDArray:
    """1/d with zeros replaced by a tiny value of the same sign (see _TINY)."""
    return 1.0 / np.where(d == 0, _TINY, d)


# Ray-primitive kernels. The origin components may be scalars (all rays from one point: the
# renderer) or arrays broadcasting with the directions (ray_cast). They return the distance of the
# first hit in front of the origin, np.inf where the ray misses. A ray starting inside a primitive
# does not hit it (no back faces). p is the primitive's params row (Python floats), or a list of
# per-ray parameter arrays when many primitives are tested in one batch.

def hit_box(p, ox, oy, oz, dx, dy, dz, ix, iy, iz, dxy2):
    t1 = (p[0] - ox) * ix
    t2 = (p[3] - ox) * ix
    tn = np.minimum(t1, t2)
    tf = np.maximum(t1, t2)
    t1 = (p[1] - oy) * iy
    t2 = (p[4] - oy) * iy
    tn = np.maximum(tn, np.minimum(t1, t2))
    tf = np.minimum(tf, np.maximum(t1, t2))
    t1 = (p[2] - oz) * iz
    t2 = (p[5] - oz) * iz
    tn = np.maximum(tn, np.minimum(t1, t2))
    tf = np.minimum(tf, np.maximum(t1, t2))
    return np.where((tn <= tf) & (tn > 0), tn, np.inf)


def hit_sphere(p, ox, oy, oz, dx, dy, dz, ix, iy, iz, dxy2):
    ocx, ocy, ocz = ox - p[0], oy - p[1], oz - p[2]
    b = dx * ocx + dy * ocy + dz * ocz
    # Squared distance of the centre from the ray line, from the perpendicular offset itself (not
    # |oc|^2 - b^2, which cancels catastrophically in float32 for far spheres).
    ex, ey, ez = ocx - b * dx, ocy - b * dy, ocz - b * dz
    disc = p[3] * p[3] - (ex * ex + ey * ey + ez * ez)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    outside = ocx * ocx + ocy * ocy + ocz * ocz > p[3] * p[3]
    return np.where((disc >= 0) & (t > 0) & outside, t, np.inf)


def hit_cylinder(p, ox, oy, oz, dx, dy, dz, ix, iy, iz, dxy2):
    x, y, r, z_top, z_bottom = p[0], p[1], p[2], p[3], p[4]
    ocx, ocy = ox - x, oy - y
    c = ocx * ocx + ocy * ocy - r * r
    b = dx * ocx + dy * ocy
    # Discriminant from the perpendicular distance (cross product), stable in float32.
    cross = dx * ocy - dy * ocx
    disc = dxy2 * (r * r) - cross * cross
    ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / dxy2
    zs = oz + ts * dz
    side = (disc >= 0) & (ts > 0) & (c > 0) & (zs >= z_top) & (zs <= z_bottom)
    # The cap facing the origin; from inside the z slab a cap is never the first hit.
    zc = np.where(oz < z_top, z_top, z_bottom)
    tc = (zc - oz) * iz
    hx = ocx + tc * dx
    hy = ocy + tc * dy
    cap = (tc > 0) & (hx * hx + hy * hy <= r * r) & ((oz < z_top) | (oz > z_bottom))
    return np.where(side, ts, np.where(cap, tc, np.inf))


HIT_KERNELS = {KIND_BOX: hit_box, KIND_CYLINDER: hit_cylinder, KIND_SPHERE: hit_sphere}


def sky_color(dz: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Sky colour (r, g, b) for world ray directions with down-component dz: pale horizon to
    zenith blue."""
    w = np.sqrt(np.clip(-dz, 0, 1))
    return tuple(float(h) + float(z - h) * w for h, z in zip(_SKY_HORIZON, _SKY_ZENITH))


class World:
    """A map: static primitives, scene objects (targets, distractors) and a textured ground plane."""

    def __init__(
        self,
        *,
        name: str,
        seed: int,
        style: str,
        half_extent: float,
        static: Sequence[Primitive],
        objects: Sequence[SceneObject] = (),
        ground: Ground | None = None,
    ) -> None:
        self.name = name
        self.seed = int(seed)
        self.style = style
        self.half_extent = float(half_extent)
        self.static: list[Primitive] = list(static)
        self.objects: list[SceneObject] = []
        self.ground = ground if ground is not None else Ground.uniform((128, 128, 128), "lot")
        self._static_names = tuple(dict.fromkeys(p.name for p in self.static))
        self._packed = _Packed.build(self.static)
        for obj in objects:
            self.spawn_object(obj)

    # ---------------------------------------------------------------- objects
    def spawn_object(self, obj: SceneObject) -> None:
        """Add `obj`; its primitives take the object's name and the lowest free object seg id."""
        if any(o.name == obj.name for o in self.objects) or obj.name in self._static_names:
            raise ValueError(f"an object named {obj.name!r} already exists")
        used = {o.primitives[0].seg_id for o in self.objects if o.primitives}
        free = [s for s in OBJECT_SEG_IDS if s not in used]
        if not free:
            raise ValueError(f"no free segmentation id for {obj.name!r}: {len(self.objects)} objects")
        prims = tuple(replace(p, seg_id=free[0], name=obj.name) for p in obj.primitives)
        self.objects.append(replace(obj, primitives=prims))
        self._repack()

    def destroy_object(self, name: str) -> bool:
        kept = [o for o in self.objects if o.name != name]
        if len(kept) == len(self.objects):
            return False
        self.objects = kept
        self._repack()
        return True

    def get_object(self, name: str) -> SceneObject | None:
        return next((o for o in self.objects if o.name == name), None)

    def object_pose(self, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(position, orientation xyzw) of a scene object, or of a static item (its bounding-box
        centre, identity orientation); None for an unknown name."""
        obj = self.get_object(name)
        if obj is not None:
            return np.array(obj.position, dtype=np.float64), quat_from_euler(0.0, 0.0, obj.yaw)
        packed = self._packed
        mask = np.array([n == name for n in packed.names], dtype=bool)
        if not mask.any():
            return None
        centre = (packed.lo[mask].min(axis=0) + packed.hi[mask].max(axis=0)) / 2.0
        return centre, np.array([0.0, 0.0, 0.0, 1.0])

    def list_objects(self, regex: str = ".*") -> list[str]:
        """Names of static items and scene objects that fully match `regex` (as AirSim's list)."""
        pattern = re.compile(regex)
        names = self._static_names + tuple(o.name for o in self.objects)
        return [n for n in names if pattern.fullmatch(n)]

    def _repack(self) -> None:
        # Build the new arrays first and swap them in with one assignment, so a concurrent reader
        # (the RPC server renders from its own thread) always sees a consistent set.
        prims = self.static + [p for o in self.objects for p in o.primitives]
        self._packed = _Packed.build(prims)

    @property
    def packed(self) -> _Packed:
        return self._packed

    # ---------------------------------------------------------------- queries
    def ray_cast(self, origins: NDArray, dirs: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """First hit of each ray: (t (N,), seg_id (N,) int32, normal (N, 3), color (N, 3) uint8).

        t is the distance in metres along the direction, np.inf for sky; seg_id 0 is the ground,
        -1 the sky; normal is the outward unit surface normal (zero for sky); color is the unlit
        surface colour with its texture (the sky colour for sky rays).
        General rays (any origins): a broad phase tests every ray against every bounding box, then
        the exact kernels run on the candidate pairs (about 0.1 ms for one ray, 2 s for 65k
        random ones); render.py has its own, much faster pinhole path for images.
        """
        o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        o, d = (np.ascontiguousarray(a) for a in np.broadcast_arrays(o, d))
        d = d / np.linalg.norm(d, axis=1, keepdims=True)  # t in metres whatever the length given
        ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        inv = safe_inverse(d)
        dxy2 = np.maximum(dx * dx + dy * dy, _TINY)
        t = ground_hit(oz, dz, inv[:, 2])
        idx = np.full(t.shape, -1, dtype=np.intp)
        packed = self._packed
        n_prims = len(packed.names)
        chunk = max(1, 1_000_000 // max(n_prims, 1))
        for s in range(0, t.size if n_prims else 0, chunk):
            # Broad phase: every ray of the chunk against every bounding box at once; then the
            # exact test only for the (primitive, rays) pairs whose box is hit nearer than so far.
            r = slice(s, s + chunk)
            near = far = None
            for a in range(3):  # (P, n) slabs, one axis at a time to keep temporaries small
                ia = inv[r, a][None, :]
                t1 = (packed.lo[:, a, None] - o[r, a][None, :]) * ia
                t2 = (packed.hi[:, a, None] - o[r, a][None, :]) * ia
                lo_t, hi_t = np.minimum(t1, t2), np.maximum(t1, t2)
                near = lo_t if near is None else np.maximum(near, lo_t)
                far = hi_t if far is None else np.minimum(far, hi_t)
            cand = (near <= far) & (far > 0) & (near < t[None, r])
            for k in np.nonzero(cand.any(axis=1))[0].tolist():
                rays = s + np.nonzero(cand[k])[0]
                tk = HIT_KERNELS[int(packed.kind[k])](
                    packed.param_rows[k], ox[rays], oy[rays], oz[rays], dx[rays], dy[rays], dz[rays],
                    inv[rays, 0], inv[rays, 1], inv[rays, 2], dxy2[rays])
                closer = tk < t[rays]
                t[rays[closer]] = tk[closer]
                idx[rays[closer]] = k
        normal, color, seg = self.surface((ox, oy, oz), (dx, dy, dz), t, idx, packed)
        return (t, seg, np.stack(normal, axis=1).astype(np.float64),
                np.clip(np.stack(color, axis=1) + 0.5, 0, 255).astype(np.uint8))

    def surface(self, o: Sequence, d: Sequence, t: NDArray, idx: NDArray, packed: _Packed
                ) -> tuple[tuple[NDArray, NDArray, NDArray], tuple[NDArray, NDArray, NDArray], NDArray]:
        """Surface at the hits t along rays: o = (ox, oy, oz), d = (dx, dy, dz), components as
        scalars or (N,) arrays; idx = primitive index, -1 for ground (finite t) or sky (inf t).
        Returns the outward unit normal (nx, ny, nz) (zero for sky), the unlit colour (r, g, b)
        in 0..255 (sky colour for sky rays), float32 (N,) arrays, and the seg id (N,) int32."""
        # float32 is ample for normals and colours (1e-7 relative on the hit point) and halves
        # the memory traffic; 1-D boolean masks over coherent image-sized arrays select fastest.
        f32 = np.float32
        n = t.shape[0]
        dx, dy, dz = (np.broadcast_to(np.asarray(c, dtype=f32), (n,)) for c in d)
        hit = np.isfinite(t)
        tt = np.where(hit, t, 0).astype(f32, copy=False)
        # Scalar origins as Python floats: a numpy float64 scalar would promote float32 rays.
        ox, oy, oz = (float(c) if np.ndim(c) == 0 else np.asarray(c, dtype=f32) for c in o)
        px, py, pz = ox + tt * dx, oy + tt * dy, oz + tt * dz
        normal = tuple(np.zeros(n, f32) for _ in range(3))
        color = tuple(np.empty(n, f32) for _ in range(3))
        seg = np.full(n, SKY_SEG_ID, dtype=np.int32)

        sky = ~hit
        if sky.any():
            for c, sc in zip(color, sky_color(dz[sky])):
                c[sky] = sc
        on = idx >= 0
        ground = hit & ~on
        if ground.any():
            normal[2][ground] = -1.0
            seg[ground] = GROUND_SEG_ID
            for c, gc in zip(color, self.ground.channels_at(px[ground], py[ground])):
                c[ground] = gc
        if on.any():
            k = idx[on]
            q = (px[on], py[on], pz[on])
            nrm = _prim_normals(packed, k, q)
            col = [c[k] for c in packed.color_t]
            windows = packed.windows[k]
            if windows.any():
                _facade(q, nrm, windows, col)
            for out, v in zip(normal, nrm):
                out[on] = v
            for out, v in zip(color, col):
                out[on] = v
            seg[on] = packed.seg[k]
        return normal, color, seg

    def collides(self, position: NDArray, radius: float) -> str | None:
        """Name of the nearest thing a sphere of `radius` at `position` touches ("ground" too), else None."""
        pos = np.asarray(position, dtype=np.float64).reshape(1, 3)
        ground_d = max(-float(pos[0, 2]), 0.0)
        best_name, best_d = (GROUND_NAME, ground_d) if ground_d <= radius else (None, math.inf)
        packed = self._packed
        if len(packed.names):
            d = self._distances(pos, packed)[0]
            k = int(np.argmin(d))
            if d[k] <= radius and d[k] < best_d:
                best_name = packed.names[k]
        return best_name

    def clearance(self, points: NDArray) -> NDArray[np.float64]:
        """Distance from each point (N, 3) to the nearest static primitive or object (0 inside one);
        the ground does not count. np.inf for an empty world."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        packed = self._packed
        if not len(packed.names):
            return np.full(pts.shape[0], np.inf)
        out = np.empty(pts.shape[0])
        chunk = max(1, 2_000_000 // len(packed.names))
        for s in range(0, pts.shape[0], chunk):
            out[s:s + chunk] = self._distances(pts[s:s + chunk], packed).min(axis=1)
        return out

    @staticmethod
    def _distances(pts: NDArray, packed: _Packed) -> NDArray[np.float64]:
        """(N, P) Euclidean distance from points to primitives (0 inside)."""
        kind, par = packed.kind, packed.params
        px, py, pz = pts[:, 0:1], pts[:, 1:2], pts[:, 2:3]
        out = np.empty((pts.shape[0], kind.size))
        box = kind == KIND_BOX
        if box.any():
            lo, hi = packed.lo[box], packed.hi[box]
            gx = np.maximum(np.maximum(lo[:, 0] - px, px - hi[:, 0]), 0.0)
            gy = np.maximum(np.maximum(lo[:, 1] - py, py - hi[:, 1]), 0.0)
            gz = np.maximum(np.maximum(lo[:, 2] - pz, pz - hi[:, 2]), 0.0)
            out[:, box] = np.sqrt(gx * gx + gy * gy + gz * gz)
        cyl = kind == KIND_CYLINDER
        if cyl.any():
            c = par[cyl]
            radial = np.maximum(np.hypot(px - c[:, 0], py - c[:, 1]) - c[:, 2], 0.0)
            vertical = np.maximum(np.maximum(c[:, 3] - pz, pz - c[:, 4]), 0.0)
            out[:, cyl] = np.hypot(radial, vertical)
        sph = kind == KIND_SPHERE
        if sph.any():
            c = par[sph]
            dist = np.sqrt((px - c[:, 0]) ** 2 + (py - c[:, 1]) ** 2 + (pz - c[:, 2]) ** 2)
            out[:, sph] = np.maximum(dist - c[:, 3], 0.0)
        return out

    def obstacles_2d(self) -> list[tuple]:
        """Footprints and tops (NED z) of every primitive, for planners:
        ("box", xmin, ymin, xmax, ymax, top_z) or ("cyl", x, y, r, top_z); a sphere is its
        enclosing vertical cylinder ("cyl", cx, cy, r, cz - r)."""
        packed = self._packed
        out: list[tuple] = []
        for k, row in enumerate(packed.param_rows):
            kind = int(packed.kind[k])
            if kind == KIND_BOX:
                out.append(("box", row[0], row[1], row[3], row[4], row[2]))
            elif kind == KIND_CYLINDER:
                out.append(("cyl", row[0], row[1], row[2], row[3]))
            else:
                out.append(("cyl", row[0], row[1], row[3], row[2] - row[3]))
        return out

    def ground_class(self, x: float, y: float) -> str:
        """Ground class name under (x, y): e.g. "road", "sidewalk", "lot", "grass", "water"."""
        return self.ground.class_at(x, y)


def ground_hit(oz, dz, iz):
    """Distance along rays to the ground plane z = 0 from above (np.inf if never reached)."""
    return np.where((dz > 0) & (oz < 0), -oz * iz, np.inf)


def _prim_normals(packed: _Packed, k: NDArray, q: tuple[NDArray, NDArray, NDArray]):
    """Outward unit normals at points q = (qx, qy, qz) on primitives k."""
    qx, qy, qz = q
    nx, ny, nz = np.zeros_like(qx), np.zeros_like(qx), np.zeros_like(qx)
    kind = packed.kind[k]
    m = kind == KIND_BOX
    if m.any():
        # The face is the one the point lies on: the largest coordinate relative to the half size.
        kb = k[m]
        rel = [(v[m] - packed.centre_t[a][kb]) * packed.inv_half_t[a][kb] for a, v in enumerate(q)]
        ax, ay, az = (np.abs(r) for r in rel)
        on_x = (ax >= ay) & (ax >= az)
        on_y = ~on_x & (ay >= az)
        on_z = ~on_x & ~on_y
        for out, r, face in zip((nx, ny, nz), rel, (on_x, on_y, on_z)):
            out[m] = np.sign(r) * face
    m = kind == KIND_CYLINDER
    if m.any():
        p = [packed.params_t[j][k[m]] for j in range(5)]
        rx, ry, z = qx[m] - p[0], qy[m] - p[1], qz[m]
        rd = np.sqrt(rx * rx + ry * ry)
        to_top, to_bottom = np.abs(z - p[3]), np.abs(z - p[4])
        side = (np.abs(rd - p[2]) <= np.minimum(to_top, to_bottom))
        inv = side / np.maximum(rd, np.float32(1e-12))
        nx[m] = rx * inv
        ny[m] = ry * inv
        nz[m] = ~side * ((to_bottom < to_top) * np.float32(2) - np.float32(1))
    m = kind == KIND_SPHERE
    if m.any():
        p = [packed.params_t[j][k[m]] for j in range(4)]
        inv = 1.0 / p[3]
        nx[m] = (qx[m] - p[0]) * inv
        ny[m] = (qy[m] - p[1]) * inv
        nz[m] = (qz[m] - p[2]) * inv
    return nx, ny, nz


def _facade(q, nrm, windows, col) -> None:
    """Texture building boxes in place: on the sides 3.5 m floors with windows every 3 m along the
    wall (dark glass); roofs a little darker."""
    (px, py, pz), (nx, _, nz) = q, nrm
    side = windows & (np.abs(nz) < 0.5)
    if side.any():
        sx, sy, sz = px[side], py[side], pz[side]
        along = np.where(np.abs(nx[side]) > 0.5, sy, sx)
        fz = sz * np.float32(-1 / 3.5)
        fz -= np.floor(fz)
        fh = along * np.float32(1 / 3.0)
        fh -= np.floor(fh)
        glass = (fz > 0.3) & (fz < 0.8) & (fh > 0.2) & (fh < 0.8) & (sz < -1.0)
        for c, g in zip(col, (55.0, 70.0, 90.0)):
            cs = c[side]
            cs[glass] = cs[glass] * np.float32(0.3) + np.float32(0.7 * g)
            c[side] = cs
    roof = windows & (nz < -0.5)
    for c in col:
        c[roof] *= np.float32(0.8)
