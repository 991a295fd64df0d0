"""Per-trajectory rules the curation and the closed loop share: the target (snapped to the
spawn-area table as the benchmark's evaluation does), the seeded description, the ground-truth
path length and the easy/hard rule, and the instantaneous yaw-rate estimate."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from aerialvla.kernel.geometry import wrap_angle

EASY_MAX_PATH_M = 250.0  # the benchmark's rule: full ground-truth path length <= 250 m is easy


@dataclass(frozen=True)
class SpawnArea:
    """One 18-field entry of `map_spawnarea_info.json` (box min xyz, box max xyz, euler, object
    xyz [9:12], quaternion w x y z [12:16], asset name [16], scale [17])."""

    key: tuple[float, float, float]  # where the benchmark measures the distance from mark.json's target
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # (x, y, z, w)
    asset: str
    scale: float


def choose_description(descriptions: Sequence[str], seed: int, traj_id: str) -> int:
    """Seeded, recorded choice: the same seed and trajectory always pick the same description
    (the official tool's choice has no working seed)."""
    digest = hashlib.sha256(f"{seed}:{traj_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") % len(descriptions)


def nearest_index(point: Sequence[float], candidates: Sequence[Sequence[float]]) -> int:
    """Index of the candidate nearest `point` (3D; the first of equals)."""
    pts = np.asarray(candidates, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        raise ValueError("no candidate points")
    return int(np.argmin(np.linalg.norm(pts - np.asarray(point, dtype=np.float64), axis=1)))


def spawn_entry(target: Sequence[float], areas: Sequence[SpawnArea]) -> SpawnArea:
    """The benchmark's snap (src/vlnce_src/env_uav.py): the spawn-area entry whose key (its box's
    min corner + (1, 1, 0.5)) is nearest mark.json's target; its object is what gets spawned."""
    return areas[nearest_index(target, [a.key for a in areas])]


def snap_target(target: Sequence[float], areas: Sequence[SpawnArea]) -> tuple[float, float, float]:
    """The target success is measured against: the snapped spawn-area object's position, as the
    benchmark's evaluation spawns it, or mark.json's own position when the map has no table."""
    if not areas:
        return tuple(float(v) for v in target)  # type: ignore[return-value]
    return spawn_entry(target, areas).position


def path_length(positions: ArrayLike) -> float:
    """Sum of 3D steps between consecutive positions (N, 3): the benchmark's L (over every log
    tick of a demonstration) and P (over every log sample of a flown episode)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def difficulty(gt_path_length_m: float, easy_max_m: float = EASY_MAX_PATH_M) -> str:
    """'easy' when the full ground-truth length is <= easy_max_m (not L - 20), else 'hard'."""
    return "easy" if gt_path_length_m <= easy_max_m else "hard"


def instantaneous_yaw_rates(ticks: Sequence[int], yaws: Sequence[float], imu_rates: Sequence[float | None],
                            log_period_s: float) -> list[tuple[float, str]]:
    """(rate rad/s, source) at each log sample, in order: the IMU's angular velocity z where the
    sample has a finite one ("imu"), else the central difference of the neighbouring samples'
    yaws over their tick gap ("orientation"; one-sided at the ends), 0 for a lone sample ("none").
    This is the filter's optional `imu` rate; the default decides on the label's own turn
    (`aerialvla.kernel.actions.step_yaw_rate`)."""
    out: list[tuple[float, str]] = []
    n = len(ticks)
    for i, w in enumerate(imu_rates):
        if w is not None and math.isfinite(w):
            out.append((float(w), "imu"))
            continue
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        if a == b:
            out.append((0.0, "none"))
        else:
            out.append((float(wrap_angle(yaws[b] - yaws[a])) / ((ticks[b] - ticks[a]) * log_period_s), "orientation"))
    return out
