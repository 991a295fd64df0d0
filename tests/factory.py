"""Small TravelUAV-layout datasets for tests, written through the format module itself.

A trajectory flies north at constant speed and altitude with constant yaw (so its yaw rate is
zero); where the target sits and how far the side views see decide what the filter does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aerialvla.formats.run_manifest import header
from aerialvla.formats.traveluav.layout import CAMERAS, IMAGE_EVERY, LOG_PERIOD_S
from aerialvla.formats.traveluav.recording import TrajectoryWriter, make_log_record
from aerialvla.kernel.geometry import quat_from_euler

SIZE = 64  # small views keep tests fast; the ingest is configured to expect this size


def view(seed: int, size: int = SIZE) -> np.ndarray:
    """A textured RGB image (gradient plus seeded noise), different per seed."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size]
    base = np.stack([x * 255 // size, y * 255 // size, np.full_like(x, (seed * 37) % 255)], axis=-1)
    return np.clip(base + rng.integers(-20, 20, base.shape), 0, 255).astype(np.uint8)


def write_trajectory(
    root: Path,
    map_name: str = "MapA",
    uuid: str = "traj-0000",
    *,
    n_frames: int = 6,
    speed: float = 2.0,
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
    altitude: float = 20.0,
    target: Sequence[float] = (100.0, 50.0, 0.0),
    left_depth_m: float | Callable[[int], float] = 60.0,
    right_depth_m: float | Callable[[int], float] = 60.0,
    descriptions: Sequence[str] = ("a red pickup truck parked next to a tree", "the red truck"),
    imu: bool = True,
    size: int = SIZE,
) -> Path:
    w = TrajectoryWriter(root, map_name, uuid)
    ticks = (n_frames - 1) * IMAGE_EVERY + 1
    for tick in range(ticks):
        t = tick * LOG_PERIOD_S
        psi = yaw + yaw_rate * t
        pos = (speed * t * math.cos(yaw), speed * t * math.sin(yaw), -altitude)
        rec = make_log_record(tick, pos, quat_from_euler(0.0, 0.0, psi),
                                 imu_angular_velocity=(0.0, 0.0, yaw_rate) if imu else None)
        w.write_log(tick, rec)
        if tick % IMAGE_EVERY == 0:
            for i, cam in enumerate(CAMERAS):
                w.write_rgb(cam, tick, view(tick * 10 + i, size))
            for cam, d in (("leftcamera", left_depth_m), ("rightcamera", right_depth_m)):
                metres = d(tick) if callable(d) else d
                w.write_depth(cam, tick, np.full((size, size), metres))
            for cam in ("frontcamera", "rearcamera", "downcamera"):
                w.write_depth(cam, tick, np.full((size, size), 30.0))
    w.write_mark("target_truck", target)
    w.write_descriptions(descriptions)
    return w.dir


def test_config(**overrides: object) -> dict:
    """Config overrides matching the factory's small views."""
    cfg: dict = {"ingest": {"image_size": [SIZE, SIZE]}, "mosaic": {"size": 56}, "shards": {"frames_per_shard": 8}}
    for k, v in overrides.items():
        cfg[k] = {**cfg.get(k, {}), **v} if isinstance(v, dict) else v
    return cfg


def run_header(src: Path, cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The manifest header the CLI writes, for a source given by its folder name."""
    return header(name=cfg["name"], source=src.name, license=cfg["dataset"]["license"], splits=None, spawn_areas=None,
                  config=cfg)
