"""Render speed of the embedded world: frames per second for the benchmark's five cameras and
for the four the policy and the geometry filter need (Front, Down, Left, Right), each camera
rendering Scene + DepthPerspective from one ray cast, on one core.

A frame is one image of every camera in the set. Poses follow a deterministic flight over each
map: along the map at 15-40 m altitude with a slowly turning heading, so the views mix streets,
roofs, trees and open ground.

    .venv/bin/python scripts/bench_sim_render.py [--frames 40] [--maps CityBlocks LowTown ForestPark]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from aerialvla.kernel.geometry import quat_from_euler
from aerialvla.sim.cameras import load_camera_table
from aerialvla.sim.maps import DEFAULT_MAPS, build_world
from aerialvla.sim.render import DEPTH_PERSPECTIVE, SCENE, render

CAMERA_SETS = {
    "five (benchmark)": ("FrontCamera", "RearCamera", "LeftCamera", "RightCamera", "DownCamera"),
    "four (Front, Down, Left, Right)": ("FrontCamera", "DownCamera", "LeftCamera", "RightCamera"),
}


def flight(n: int, half_extent: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """n poses on a diagonal sweep across the map with altitude and heading variation."""
    poses = []
    for i in range(n):
        s = i / max(n - 1, 1)
        x = (s * 1.6 - 0.8) * half_extent
        y = 0.6 * half_extent * math.sin(3.0 * s)
        z = -(15.0 + 25.0 * (0.5 + 0.5 * math.sin(7.0 * s)))
        yaw = 2.0 * math.pi * s
        poses.append((np.array([x, y, z]), quat_from_euler(0.0, 0.0, yaw)))
    return poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--maps", nargs="+", default=list(DEFAULT_MAPS))
    args = parser.parse_args()
    cameras = load_camera_table()
    types = (SCENE, DEPTH_PERSPECTIVE)
    print(f"{args.frames} frames per map, 256x256, Scene + DepthPerspective per camera, one process")
    for map_name in args.maps:
        t0 = time.perf_counter()
        world = build_world(map_name)
        build_s = time.perf_counter() - t0
        print(f"{map_name} ({world.style}): built in {build_s:.2f} s, "
              f"{len(world.packed.names)} primitives, {len(world.objects)} objects")
        poses = flight(args.frames, world.half_extent)
        render(world, *poses[0], cameras["FrontCamera"], types)  # warm the per-camera ray cache
        for label, names in CAMERA_SETS.items():
            t0 = time.perf_counter()
            for position, orientation in poses:
                for name in names:
                    render(world, position, orientation, cameras[name], types)
            elapsed = time.perf_counter() - t0
            per_view_ms = 1000.0 * elapsed / (len(poses) * len(names))
            print(f"  {label:32s} {len(poses) / elapsed:6.1f} frames/s  ({per_view_ms:.1f} ms per view)")


if __name__ == "__main__":
    main()
