"""The run context: what every task gets, and how it is seen from a machine mounting the run elsewhere."""

from __future__ import annotations

from pathlib import Path

from pipeline.stage import RunContext


def test_rebasing_moves_only_the_paths_under_the_old_root() -> None:
    ctx = RunContext(Path("/mnt/a/runs/x"), Path("/mnt/a/src"), {}, {"splits_dir": "/mnt/a/splits", "spawn_areas": None,
                                                                     "other": "/elsewhere/f.json"})
    moved = ctx.rebased(Path("/mnt/a"), Path("/data"))
    assert (moved.out_dir, moved.source_root) == (Path("/data/runs/x"), Path("/data/src"))
    assert moved.inputs == {"splits_dir": "/data/splits", "spawn_areas": None, "other": "/elsewhere/f.json"}
    assert ctx.rebased(Path("/mnt/ab"), Path("/data")) == ctx  # a sibling folder sharing a prefix is not under it
