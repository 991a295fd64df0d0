"""Collision-free path planning for the expert: A* on a 2D occupancy grid at the cruise altitude.

The vehicle climbs vertically at the start, cruises at one altitude and descends vertically onto
the goal, so one 2D grid per plan is enough: a cell is blocked at cruise level when an obstacle
whose top reaches the flight level (less the clearance) covers it, inflated by the clearance; the
climb and descent columns must be free of every obstacle footprint whatever its height. Footprints
come from `World.obstacles_2d()` (boxes and vertical cylinders, top as NED z).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from aerialvla.kernel.geometry import vec_norm
from aerialvla.sim.world import World

# How far around the start-goal bounding box the first A* window reaches; the full map is the fallback.
_WINDOW_MARGIN_M = 80.0


class NoPathError(RuntimeError):
    """No collision-free path exists between the requested points at the requested altitude."""


@dataclass(frozen=True)
class Grid:
    """Boolean occupancy on cell centres x0 + (i + 0.5) * res, y0 + (j + 0.5) * res (i along x, j along y)."""

    x0: float
    y0: float
    res: float
    blocked: NDArray[np.bool_]  # (nx, ny)

    def cell_of(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        return np.floor((np.asarray(xy, dtype=np.float64) - (self.x0, self.y0)) / self.res).astype(np.int64)

    def centre_of(self, ij: NDArray[np.int64]) -> NDArray[np.float64]:
        return (np.asarray(ij, dtype=np.float64) + 0.5) * self.res + (self.x0, self.y0)

    def free_at(self, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Free flags of points (N, 2); points outside the grid are not free."""
        ij = self.cell_of(np.atleast_2d(xy))
        nx, ny = self.blocked.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        out = np.zeros(len(ij), dtype=bool)
        out[inside] = ~self.blocked[ij[inside, 0], ij[inside, 1]]
        return out

    def segment_free(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        n = max(2, int(math.ceil(vec_norm(np.subtract(b, a)) / (0.25 * self.res))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self.free_at(np.asarray(a) * (1 - t) + np.asarray(b) * t).all())


def occupancy_grid(
    world: World,
    bounds: tuple[float, float, float, float],
    *,
    altitude: float | None,
    clearance: float,
    grid_res: float,
) -> Grid:
    """Occupancy of `bounds` (xmin, ymin, xmax, ymax) for flight `altitude` metres above ground.

    `altitude=None` blocks every footprint regardless of height (the climb and descent columns).
    Inflation adds half a cell diagonal to the clearance, so any point of a free cell, not only
    its centre, keeps the clearance.
    """
    xmin, ymin, xmax, ymax = bounds
    nx = max(1, int(math.ceil((xmax - xmin) / grid_res)))
    ny = max(1, int(math.ceil((ymax - ymin) / grid_res)))
    blocked = np.zeros((nx, ny), dtype=bool)
    grid = Grid(xmin, ymin, grid_res, blocked)
    inflate = clearance + grid_res * math.sqrt(0.5)
    for ob in world.obstacles_2d():
        kind, top_z = ob[0], ob[-1]
        if altitude is not None and -top_z <= altitude - clearance:
            continue  # entirely below the flight level with vertical clearance to spare
        if kind == "box":
            _, bx0, by0, bx1, by1, _ = ob
            lo, hi = (bx0 - inflate, by0 - inflate), (bx1 + inflate, by1 + inflate)
        elif kind == "cyl":
            _, cx, cy, r, _ = ob
            reach = r + inflate
            lo, hi = (cx - reach, cy - reach), (cx + reach, cy + reach)
        else:
            raise ValueError(f"unknown obstacle kind {kind!r} from World.obstacles_2d()")
        i0, j0 = np.maximum(grid.cell_of(np.array(lo)), 0)
        i1, j1 = np.minimum(grid.cell_of(np.array(hi)) + 1, (nx, ny))
        if i0 >= i1 or j0 >= j1:
            continue
        px = xmin + (np.arange(i0, i1) + 0.5) * grid_res
        py = ymin + (np.arange(j0, j1) + 0.5) * grid_res
        if kind == "box":
            dx = np.maximum(np.maximum(bx0 - px, px - bx1), 0.0)[:, None]
            dy = np.maximum(np.maximum(by0 - py, py - by1), 0.0)[None, :]
            hit = dx * dx + dy * dy < inflate * inflate
        else:
            hit = (px[:, None] - cx) ** 2 + (py[None, :] - cy) ** 2 < reach * reach
        blocked[i0:i1, j0:j1] |= hit
    return grid


_NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


def astar(grid: Grid, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """8-connected A* with the octile heuristic; diagonal steps may not cut a blocked corner."""
    blocked = grid.blocked
    nx, ny = blocked.shape
    if blocked[start] or blocked[goal]:
        return None
    sqrt2 = math.sqrt(2.0)
    gx, gy = goal

    def h(i: int, j: int) -> float:
        dx, dy = abs(i - gx), abs(j - gy)
        return (dx + dy) + (sqrt2 - 2.0) * min(dx, dy)

    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*start), 0.0, start)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, gc, node = heapq.heappop(heap)
        if node in closed:
            continue
        if node == goal:
            path = [node]
            while node in parent:
                node = parent[node]
                path.append(node)
            return path[::-1]
        closed.add(node)
        i, j = node
        for di, dj in _NEIGHBOURS:
            ni, nj = i + di, j + dj
            if not (0 <= ni < nx and 0 <= nj < ny) or blocked[ni, nj]:
                continue
            if di and dj and (blocked[i + di, j] or blocked[i, j + dj]):
                continue
            ng = gc + (sqrt2 if di and dj else 1.0)
            nb = (ni, nj)
            if ng < g.get(nb, math.inf):
                g[nb] = ng
                parent[nb] = node
                heapq.heappush(heap, (ng + h(ni, nj), ng, nb))
    return None


def shortcut(grid: Grid, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Greedy line-of-sight string pulling, then drop every vertex its neighbours can see past."""
    keep = [0]
    i = 0
    while i < len(points) - 1:
        j = i + 1
        while j + 1 < len(points) and grid.segment_free(points[keep[-1]], points[j + 1]):
            j += 1
        keep.append(j)
        i = j
    pts = [points[k] for k in keep]
    changed = True
    while changed and len(pts) > 2:
        changed = False
        k = 1
        while k < len(pts) - 1:
            if grid.segment_free(pts[k - 1], pts[k + 1]):
                del pts[k]
                changed = True
            else:
                k += 1
    return np.array(pts)


def column_free(world: World, xy: NDArray[np.float64], *, clearance: float, grid_res: float) -> bool:
    """True when a vertical climb or descent at `xy` keeps `clearance` (plus half a cell diagonal)
    from every footprint, whatever its height."""
    return _point_free(world, xy, None, clearance, grid_res)


def endpoint_free(world: World, xy: NDArray[np.float64], *, altitude: float, clearance: float,
                  column_clearance: float, grid_res: float) -> bool:
    """What `plan_path` asks of a start or goal: a free climb/descent column (`column_clearance`)
    and, whatever the grid's alignment, a free cell at cruise level (`clearance`)."""
    return (_point_free(world, xy, None, column_clearance, grid_res)
            and _point_free(world, xy, altitude, clearance + grid_res * math.sqrt(0.5), grid_res))


def _point_free(world: World, xy: NDArray[np.float64], altitude: float | None, clearance: float,
                grid_res: float) -> bool:
    """The occupancy of a one-cell grid centred on `xy`."""
    x, y, h = float(xy[0]), float(xy[1]), 0.5 * grid_res
    grid = occupancy_grid(world, (x - h, y - h, x + h, y + h), altitude=altitude, clearance=clearance,
                          grid_res=grid_res)
    return not bool(grid.blocked[0, 0])


def plan_path(
    world: World,
    start: NDArray[np.float64],
    goal: NDArray[np.float64],
    *,
    altitude: float,
    clearance: float,
    grid_res: float,
    column_clearance: float | None = None,
    start_column: bool = True,
) -> NDArray[np.float64]:
    """Collision-free polyline (K, 3) NED: start, above start at `altitude` m, cruise corners, above goal, goal.

    `column_clearance` (default `clearance`) applies to the vertical climb and descent, which are
    flown slowly, so a landing spot may sit closer to the target than a cruise leg to a wall.
    `start_column=False` re-plans from a vehicle already at cruise level: the climb column at the
    start is not checked (it may stand above a low roof it has flown over), only its cruise cell.
    Raises NoPathError when the climb or descent column is obstructed or no cruise path exists
    inside the map. Cruise vertices after shortcutting are the only turns: the legs between them
    are straight, which the expert flies with constant yaw.
    """
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    col = clearance if column_clearance is None else column_clearance
    for name, p in (("start", start), ("goal", goal)) if start_column else (("goal", goal),):
        if not column_free(world, p[:2], clearance=col, grid_res=grid_res):
            raise NoPathError(f"{name} column at {p[:2].round(1).tolist()} is obstructed")
    h = world.half_extent
    lo = np.minimum(start[:2], goal[:2]) - _WINDOW_MARGIN_M
    hi = np.maximum(start[:2], goal[:2]) + _WINDOW_MARGIN_M
    windows = [(max(lo[0], -h), max(lo[1], -h), min(hi[0], h), min(hi[1], h)), (-h, -h, h, h)]
    for bounds in windows:
        grid = occupancy_grid(world, bounds, altitude=altitude, clearance=clearance, grid_res=grid_res)
        s, g = grid.cell_of(start[:2]), grid.cell_of(goal[:2])
        if not grid.free_at(np.stack([start[:2], goal[:2]])).all():
            raise NoPathError("start or goal lies in an obstacle's clearance at cruise altitude")
        cells = astar(grid, (int(s[0]), int(s[1])), (int(g[0]), int(g[1])))
        if cells is not None:
            break
    else:
        raise NoPathError(f"no path at altitude {altitude:.1f} m with clearance {clearance:.1f} m")
    xy = grid.centre_of(np.array(cells))
    xy[0], xy[-1] = start[:2], goal[:2]  # exact endpoints; both lie in their (free) cells
    xy = shortcut(grid, xy)
    cruise = np.column_stack([xy, np.full(len(xy), -altitude)])
    return np.vstack([start, cruise, goal])
