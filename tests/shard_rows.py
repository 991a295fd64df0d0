"""Synthetic Parquet-shard rows (run_contract.md schema) shared by the format tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla.formats.shard_schema import METADATA_KEY, SHARD_SCHEMA

SHARD_METADATA = {"preset": "paper", "config_hash": "c0ffee", "schema_version": 1}

# (traj_id, split, difficulty, hints per frame, evasion flags per frame); the last two frames of each are LAND.
TRAJECTORIES = (
    ("ModularPark/0a1b", "train", "easy",
     ["straight ahead", "straight ahead", "forward-right", "to your right", "", "straight ahead"],
     [False, False, False, True, False, False]),
    ("NewYorkCity/9f8e", "test_seen", "hard",
     ["forward-left", "forward-left", "straight ahead", "straight ahead"],
     [False, False, False, False]),
)


def jpeg(seed: int, quality: int = 90) -> bytes:
    """A 224x224 JPEG: a smooth gradient plus seeded noise (about 15 KB at quality 90)."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0, 200, 224, dtype=np.float64)
    image = np.stack([ramp[None, :].repeat(224, 0), ramp[:, None].repeat(224, 1), np.full((224, 224), 90.0)], axis=-1)
    image += rng.normal(0.0, 12.0, image.shape)
    ok, data = cv2.imencode(".jpg", np.clip(image, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return data.tobytes()


def _hint_phrase(hint: str) -> str:
    return f"{hint} " if hint else ""


def make_rows() -> list[dict[str, Any]]:
    rows = []
    seed = 0
    for traj_id, split, difficulty, hints, evasions in TRAJECTORIES:
        map_name, uuid = traj_id.split("/")
        n = len(hints)
        for i, (hint, evasion) in enumerate(zip(hints, evasions)):
            land = i >= n - 2
            bins = (0, 49, 49) if land else (10 * i + 5, 49 + i, 45 + 2 * i)
            action_text = "00 49 49 LAND" if land else " ".join(f"{b:02d}" for b in bins)
            description = "a red car parked next to the fountain"
            rows.append({
                "traj_id": traj_id, "map": map_name, "uuid": uuid, "frame": 5 * i, "frame_index": i,
                "timestamp_s": 5 * i * 0.1, "image": jpeg(seed),
                "prompt": f"<image>\nFly {_hint_phrase(hint)}and find the target. {description}\nAction: ",
                "hint": hint, "description": description, "bearing_deg": 12.5 * i - 20.0,
                "action_dx": 0.0 if land else 0.25 * (i + 1), "action_dz": 0.0 if land else -0.1 * i,
                "action_dpsi": 0.0 if land else 0.05 * i, "bin_dx": bins[0], "bin_dz": bins[1], "bin_dpsi": bins[2],
                "action_text": action_text, "land": land, "evasion": evasion, "split": split,
                "difficulty": difficulty, "position": [1.0 * i, -2.0 * i, -30.0 + 0.5 * i],
                "orientation": [0.0, 0.0, 0.1 * i, float(np.sqrt(1.0 - 0.01 * i * i))], "yaw": 0.2 * i,
                "target": [50.0, 20.0, -5.0],
            })
            seed += 1
    return rows


def write_parquet(path: Path, rows: list[dict[str, Any]], *, row_group_size: int = 4) -> None:
    table = pa.Table.from_pylist(rows, schema=SHARD_SCHEMA)
    table = table.replace_schema_metadata({METADATA_KEY: json.dumps(SHARD_METADATA, sort_keys=True).encode()})
    pq.write_table(table, path, row_group_size=row_group_size)


def synthetic_manifest(*, mosaic_size: int = 224, shards: list[dict[str, Any]] | None = None) -> "RunManifest":
    """A typed run manifest for hand-made shards: every field `RunManifest.from_json` requires, with
    only what the readers under test use set to something meaningful."""
    from aerialvla.formats.run_manifest import RUN_MANIFEST_VERSION, RunManifest

    return RunManifest.from_json({
        "manifest_version": RUN_MANIFEST_VERSION, "toolkit": {"name": "aerialvla-data", "version": "0"},
        "code_fingerprint": "0" * 16,
        "dataset": {"name": "synthetic", "source": "synthetic", "license": "unknown", "splits": None, "spawn_areas": None},
        "preset": "paper", "config": {"mosaic": {"size": mosaic_size}, "ingest": {"log_period_s": 0.1}},
        "config_hash": "c0ffee", "stage_order": [], "stages": {},
        "totals": {"in": 0, "kept": 0, "dropped": 0, "quarantined": 0, "trajectories": 0},
        "trajectories": {"found": 0, "kept": 0, "quarantined": 0}, "hints": {}, "bins": {}, "clips": {}, "land_count": 0,
        "geofilter": {"candidates": 0, "dropped": 0, "evasions": 0, "drop_percent_of_input": 0.0, "yaw_rate_source": "step",
                      "yaw_rate_eps_rad_s": 0.1282, "yaw_rate_eps_source": "config", "depth_threshold_m": 20.0,
                      "bearing_threshold_deg": 60.0, "region": [0.0, 1.0, 0.0, 1.0]},
        "shards": [{"path": f"shards/{s['format']}/{s['split']}/shard-{i:05d}.{s['format']}", "rows": 0, "bytes": 0,
                    "sha256": "", **s} for i, s in enumerate(shards or [])],
        "splits": {}
    })
