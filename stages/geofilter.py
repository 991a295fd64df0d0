"""geofilter: drop lateral-hint + straight-flight frames whose side is clear; tag evasions."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from aerialvla import traveluav as tu
from aerialvla.errors import LayoutError
from aerialvla.geofilter import LATERAL_CLEAR, FilterParams, decide
from pipeline.stage import DROPPED, KEPT, QUARANTINED, RunContext, Task, TaskResult
from stages.common import TrajectoryStage, kept, part

SCHEMA = {"candidate": pl.Boolean, "side": pl.String, "min_lateral_depth_m": pl.Float64, "evasion": pl.Boolean}


def params(cfg: Mapping[str, Any]) -> FilterParams:
    return FilterParams(float(cfg["bearing_threshold_deg"]), float(cfg["yaw_rate_eps_rad_s"]),
                        float(cfg["depth_threshold_m"]), tuple(cfg["region"]))  # type: ignore[arg-type]


class DepthUnusable(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def read_side_depth(traj_dir: Path, root: Path, side: str, tick: int) -> np.ndarray:
    """uint8 counts of `<side>camera_depth/<tick>.png`; DepthUnusable says why not."""
    folder = traj_dir / tu.depth_dir(f"{side}camera")
    files = tu.list_ticks(folder, ".png").get(tick, [])
    if not files:
        missing = f"{folder.name}/ folder" if not folder.is_dir() else f"{folder.name}/{tick:06d}.png"
        raise DepthUnusable("missing_depth", f"{missing} is missing")
    if len(files) > 1:
        raise DepthUnusable("duplicate_frame", f"{folder.name}/ has {len(files)} files for tick {tick}")
    path = files[0]
    if tu.leaves_root(root, path):
        raise DepthUnusable("path_escapes_root", f"{folder.name}/{path.name} resolves outside the source root")
    try:
        header = tu.read_png_header(path)
        if header.channels != 1 or header.bit_depth != 8:
            raise DepthUnusable("depth_channels", f"{folder.name}/{path.name} has {header.channels} channel(s) at "
                                                  f"{header.bit_depth} bit, expected 1 at 8")
        return tu.decode_png(path.read_bytes(), grayscale=True)
    except (LayoutError, OSError) as e:
        raise DepthUnusable("decode_failed", f"{folder.name}/{path.name}: {e}") from None


class GeofilterStage(TrajectoryStage):
    name = "geofilter"
    upstream = ("ingest", "hints")
    audit_columns = ("candidate", "side", "min_lateral_depth_m", "evasion")

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        p = params(ctx.config["geofilter"])
        traj_dir = ctx.source_root / task.payload["rel"]
        frames = kept(ctx, "hints", task.id, ["bearing_deg"]).join(
            ctx.read_part("ingest", task.id, ["traj_id", "frame", "yaw_rate"]), on=["traj_id", "frame"], how="left")
        rows: list[dict[str, Any]] = []
        for r in frames.iter_rows(named=True):
            row: dict[str, Any] = {"traj_id": r["traj_id"], "frame": r["frame"]}
            try:
                d = decide(r["bearing_deg"], r["yaw_rate"],
                           lambda side, tick=r["frame"]: read_side_depth(traj_dir, ctx.source_root, side, tick), p)
            except DepthUnusable as e:
                rows.append(row | {"candidate": True, "status": QUARANTINED, "reason": e.reason, "detail": e.detail})
                continue
            row |= {"candidate": d.candidate, "side": d.side, "min_lateral_depth_m": d.min_lateral_depth_m, "evasion": d.evasion}
            if d.drop:
                row |= {"status": DROPPED, "reason": LATERAL_CLEAR,
                        "detail": f"|bearing| {abs(r['bearing_deg']):.1f} > {p.bearing_threshold_deg:g} deg, |yaw rate| "
                                  f"{abs(r['yaw_rate']):.4f} <= {p.yaw_rate_eps_rad_s:.4f} rad/s, min {d.side} depth "
                                  f"{d.min_lateral_depth_m:.2f} m > {p.depth_threshold_m:g} m"}
            else:
                row["status"] = KEPT
            rows.append(row)
        return TaskResult(part(rows, SCHEMA))

    def finalize(self, ctx: RunContext, tasks: list[Task], summaries: list[dict[str, Any]]) -> dict[str, Any]:
        cand = drop = evasion = 0
        for t in tasks:
            df = ctx.read_part(self.name, t.id, ["candidate", "status", "evasion"])
            cand += int(df.get_column("candidate").fill_null(False).sum())
            drop += int((df.get_column("status") == DROPPED).sum())
            evasion += int(df.get_column("evasion").fill_null(False).sum())
        g = ctx.config["geofilter"]
        frames_in = json.loads((ctx.stage_dir("ingest") / "manifest.json").read_text())["counts"]["in"]
        return {"geofilter": {"candidates": cand, "dropped": drop, "evasions": evasion,
                              "drop_percent_of_input": 100.0 * drop / frames_in if frames_in else 0.0,
                              "yaw_rate_eps_rad_s": g["yaw_rate_eps_rad_s"], "yaw_rate_eps_source": g["yaw_rate_eps_source"],
                              "depth_threshold_m": g["depth_threshold_m"], "bearing_threshold_deg": g["bearing_threshold_deg"],
                              "region": list(g["region"])}}
