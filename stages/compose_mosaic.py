"""mosaic: front over down into one square JPEG (the image every later piece sees)."""

from __future__ import annotations

import os
from typing import Any

import polars as pl

from aerialvla.formats.traveluav.png import decode_png
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.mosaic import mosaic_jpeg
from pipeline.stage import KEPT, QUARANTINED, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, part


class MosaicStage(TrajectoryStage):
    name = "mosaic"
    upstream = ("ingest",)

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        cfg = ctx.config["mosaic"]
        size, mode, quality = cfg["size"], cfg["mode"], cfg["quality"]
        c = ctx.read_columns("ingest", task.id, ["frame", "status", "front_png", "down_png"])
        traj_dir = os.path.join(ctx.source_root, task.payload["rel"])
        rows: list[dict[str, Any]] = []
        for frame, status, front, down in zip(c["frame"], c["status"], c["front_png"], c["down_png"]):
            if status != KEPT:
                continue
            row: dict[str, Any] = {"traj_id": task.key, "frame": frame}
            views = []
            for name in (front, down):
                try:
                    with open(os.path.join(traj_dir, name), "rb") as f:
                        # RGB as stored: the mosaic only resizes, the JPEG encoder is told the order
                        views.append(decode_png(f.read(), channels="rgb"))
                except (LayoutError, OSError) as e:
                    why = e.strerror if isinstance(e, OSError) else e  # an OSError's text holds the absolute path
                    rows.append(row | {"status": QUARANTINED, "reason": "decode_failed", "detail": f"{name}: {why}"})
                    break
            if len(views) < 2:
                continue
            jpeg = mosaic_jpeg(views[0], views[1], size=size, mode=mode, quality=quality, channels="rgb")
            rows.append(row | {"mosaic": jpeg, "status": KEPT})
        return TaskResult(part(rows, {"mosaic": pl.Binary}))
