"""A small curated run for the export and loading tests, made the way a user makes one (`curate` through the
CLI, so the manifest carries its header).

Three trajectories, 64 px views, 56 px mosaics, 8 frames per shard:
  MapA/ahead (train)      6 image frames, ticks 0..25, 2 m/s north, target ahead-right: all kept
  MapA/gappy (train)      6 image frames, 3 m/s north, target to the right; the right view is clear (60 m)
                          at ticks 10 and 15 (dropped, lateral_clear) and blocked (10 m) elsewhere (kept as
                          evasions): kept ticks 0, 5, 20, 25
  MapB/seen  (test_seen)  5 image frames, ticks 0..20, 4 m/s at yaw 0.5 rad, target ahead-left: all kept
Train shards: shard-00000 = ahead (6) + gappy ticks 0, 5; shard-00001 = gappy ticks 20, 25.
"""

from __future__ import annotations

import json
from pathlib import Path

from factory import test_config, write_trajectory
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.formats.traveluav.recording import write_split_files

TRAJECTORIES = ("MapA/ahead", "MapA/gappy", "MapB/seen")  # export order: train first, then by traj_id
KEPT_TICKS = {"MapA/ahead": [0, 5, 10, 15, 20, 25], "MapA/gappy": [0, 5, 20, 25], "MapB/seen": [0, 5, 10, 15, 20]}


def write_source(src: Path) -> None:
    write_trajectory(src, "MapA", "ahead", n_frames=6, speed=2.0)
    write_trajectory(src, "MapA", "gappy", n_frames=6, speed=3.0, target=(0.0, 100.0, 0.0),
                     right_depth_m=lambda tick: 60.0 if tick in (10, 15) else 10.0)
    write_trajectory(src, "MapB", "seen", n_frames=5, speed=4.0, yaw=0.5, target=(80.0, -30.0, 0.0))
    write_split_files(src, {"train": [("MapA/ahead", 6), ("MapA/gappy", 6)], "test_seen": [("MapB/seen", 5)]})


def curate(base: Path) -> Path:
    """Write the source under base/src and curate it into base/run; returns the run folder."""
    src, run, cfg = base / "src", base / "run", base / "cfg.json"
    write_source(src)
    cfg.write_text(json.dumps(test_config()))
    result = CliRunner().invoke(app, ["curate", "--source", str(src), "--out", str(run), "--config", str(cfg),
                                      "--card-dir", str(base / "cards"), "--workers", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    return run
