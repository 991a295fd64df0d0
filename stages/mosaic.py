"""mosaic: front over down into one square JPEG (the image every later piece sees)."""

from __future__ import annotations

from typing import Any

import polars as pl

from aerialvla.errors import LayoutError
from aerialvla.mosaic import mosaic_jpeg
from aerialvla.traveluav import decode_png
from pipeline.stage import KEPT, QUARANTINED, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, kept, part


class MosaicStage(TrajectoryStage):
    name = "mosaic"
    upstream = ("ingest",)

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        cfg = ctx.config["mosaic"]
        frames = kept(ctx, "ingest", task.id, ["front_png", "down_png"])
        traj_dir = ctx.source_root / task.payload["rel"]
        rows: list[dict[str, Any]] = []
        for r in frames.iter_rows(named=True):
            row: dict[str, Any] = {"traj_id": r["traj_id"], "frame": r["frame"]}
            views = []
            for name in (r["front_png"], r["down_png"]):
                try:
                    # cv2 decodes to BGR and encodes from BGR: no channel swap is needed on this path.
                    views.append(decode_png((traj_dir / name).read_bytes()))
                except (LayoutError, OSError) as e:
                    rows.append(row | {"status": QUARANTINED, "reason": "decode_failed", "detail": f"{name}: {e}"})
                    break
            if len(views) < 2:
                continue
            jpeg = mosaic_jpeg(views[0], views[1], size=cfg["size"], mode=cfg["mode"], quality=cfg["quality"])
            rows.append(row | {"mosaic": jpeg, "status": KEPT})
        return TaskResult(part(rows, {"mosaic": pl.Binary}))
