"""Helpers for the closed-loop tests: the tiny episode profile, a one-building world, hand-built
episode sources and a scripted policy."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from aerialvla.eval.episodes import EpisodeSource
from aerialvla.kernel.geometry import quat_from_euler, yaw_of
from aerialvla.policy import Observation, Policy, SceneObjectSpec
from aerialvla.sim import simulate as sim
from aerialvla.sim.pilot import PilotProfile
from aerialvla.sim.world import Box, World

# Tiny episodes (starts 20-25 m from the target, 10 m cruise) keep the flights short.
TINY = sim.EpisodeProfile(
    start_distance=(20.0, 25.0),
    pilot=PilotProfile(speed=(6.0, 8.0), altitude=(10.0, 11.0), climb_rate=(3.0, 3.0), descent_rate=(3.0, 3.0),
                       reaction_delay=(0.5, 1.0), hover=(0.3, 0.3), ceiling=11.0),
)
SEED = 41
# LowTown 2 and 5 are test_seen and test_unseen_object, ForestPark 0 is test_unseen_map.
COUNTS = {"LowTown": 6, "ForestPark": 1}
TEST_SPLITS = ["test_seen", "test_unseen_object", "test_unseen_map"]
TARGET = (60.0, 0.0, 0.0)


def one_building_world() -> World:
    """Open ground and one 30 m building (x 20..30, y -10..10)."""
    return World(name="tiny", seed=0, style="city", half_extent=200.0,
                 static=[Box((20.0, -10.0, -30.0), (30.0, 10.0, 0.0), (200, 0, 0), "building_a", 1)])


def source(start: Sequence[float] = (0.0, 0.0, -10.0), yaw: float = 0.0, *, target: Sequence[float] = TARGET,
           gt_end: Sequence[float] = (58.0, 4.0, 0.0)) -> EpisodeSource:
    """An episode of the one-building world: a red car target, a straight ground truth to gt_end."""
    q = tuple(quat_from_euler(0.0, 0.0, yaw).tolist())
    return EpisodeSource(
        map_name="tiny", uuid="u1", source_dir=Path("."), split="test_seen",
        start_position=tuple(start), start_orientation=q,  # type: ignore[arg-type]
        scene=(SceneObjectSpec("target_car_red_10", "red_car", tuple(target), (0.0, 0.0, 0.0, 1.0), (1.0, 1.0, 1.0),
                               True),),  # type: ignore[arg-type]
        scene_origin="scene_objects.json", descriptions=("a red car on the road",), description_index=0,
        gt_ticks=(0, 1), gt_positions=(tuple(start), tuple(gt_end)), gt_orientations=(q, q),  # type: ignore[arg-type]
        image_ticks=(0,),
    )


class Script(Policy):
    """Answers the given texts in turn (the last one forever); keeps what it saw."""

    privileged = False

    def __init__(self, texts: Sequence[str], name: str = "script") -> None:
        self.texts, self.name = list(texts), name
        self.seen: list[Observation] = []

    def act(self, observation: Observation) -> str:
        self.seen.append(observation)
        return self.texts[min(observation.step, len(self.texts) - 1)]


def yaw_deg(q: Sequence[float]) -> float:
    return math.degrees(yaw_of(q))


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file of every policy's results/ and sources/ (ori_info.json's
    absolute path made relative to `root`, so two evaluation folders compare)."""
    out = {}
    for p in sorted(root.glob("*/results/**/*")) + sorted(root.glob("*/sources/**/*")):
        if p.is_file():
            data = p.read_bytes()
            if p.name == "ori_info.json":
                data = data.replace(str(root.resolve()).encode(), b"ROOT")
            out[str(p.relative_to(root))] = hashlib.sha256(data).hexdigest()
    return out


def script_metrics(results: Path, path_type: str) -> dict[str, float]:
    """NE / SR / OSR / SPL as TravelUAV's utils/metric.py computes them (evaluation.md part A),
    written here from the definitions: every entry of the folder, success/oracle by substring,
    logs ordered by the first run of digits, the ground truth through ori_info.json."""
    def gt(entry: str) -> np.ndarray:
        ori = json.loads((results / entry / "ori_info.json").read_text())["ori_traj_dir"]
        merged = json.loads((Path(ori) / "merged_data.json").read_text())["trajectory_raw_detailed"]
        return np.array([p["position"] for p in merged], dtype=float)

    def flown(entry: str) -> np.ndarray:
        logs = sorted(os.listdir(results / entry / "log"), key=lambda n: int(re.search(r"\d+", n).group()))
        return np.array([json.loads((results / entry / "log" / n).read_text())["sensors"]["state"]["position"]
                         for n in logs], dtype=float)

    def length(p: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    entries = os.listdir(results)
    if path_type == "full":
        entries = [e for e in entries if "record" not in e and "dino" not in e]
    else:
        entries = [e for e in entries if (length(gt(e)) <= 250) == (path_type == "easy")]
    success = [e for e in entries if "success" in e]
    oracle = [e for e in entries if "success" in e or "oracle" in e]
    ne = [float(np.linalg.norm(gt(e)[-1] - flown(e)[-1])) for e in entries]
    spl = []
    for e in entries:
        if e not in success:
            spl.append(0.0)
            continue
        ref = length(gt(e)) - 20
        spl.append(max(ref / max(ref, length(flown(e))), 0.0))
    n = len(entries)
    return {"sr": len(success) / (n + 1e-8) * 100, "osr": len(oracle) / (n + 1e-8) * 100,
            "ne": float(np.mean(ne)) if n else float("nan"), "spl": float(np.mean(spl)) * 100 if n else float("nan")}
