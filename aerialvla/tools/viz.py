"""A Rerun recording of the geometry filter's decisions, for a human to audit them.

For every geofilter candidate (dropped `lateral_clear` or kept as an evasion) the recording holds
the mosaic, the side depth image that decided (with the inspected region), the drone, the bearing
and the decision with its measured values; around it, per trajectory, every frame's mosaic, the
flown path, every frame coloured by its fate, and the target. One entity subtree per trajectory
(world/<map>/<uuid>/...), the "frame" timeline carrying the log tick, static data logged once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import rerun as rr
import rerun.blueprint as rrb

from aerialvla.formats.run_manifest import RunManifest, read_run_table, run_file
from aerialvla.formats.traveluav.layout import depth_dir
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.formats.traveluav.reader import is_inside
from aerialvla.kernel.depth import decode_depth_m
from aerialvla.kernel.errors import LayoutError
from aerialvla.kernel.geofilter import FilterParams, region_slice
from aerialvla.kernel.geometry import body_to_world, quat_from_euler
from pipeline.atomic import write_atomic
from pipeline.hashing import task_id
from pipeline.parts import part_path, read_parts
from pipeline.run_pipeline import LEDGER_FILE

APP_ID = "aerialvla-data"
FATE_COLOURS = {
    "kept": (40, 170, 40),
    "dropped": (220, 40, 40),
    "evasion": (255, 140, 0),
    "quarantined": (140, 140, 140),
}
TARGET_COLOUR = (200, 0, 200)
BEARING_COLOUR = (30, 120, 255)
_INGEST_COLUMNS = ["traj_id", "map", "uuid", "frame", "px", "py", "pz", "yaw", "target_x", "target_y", "target_z",
                   "description", "split", "difficulty"]
_LEDGER_COLUMNS = ["traj_id", "frame", "status", "stage", "reason", "detail", "bearing_deg", "hint", "yaw_rate",
                   "candidate", "side", "min_lateral_depth_m", "evasion", "explanation"]


def fate_of(row: Mapping[str, Any]) -> str:
    """Colour key of a ledger row: an evasion is a kept frame the filter looked at and let through."""
    if row["status"] == "kept" and row.get("evasion"):
        return "evasion"
    return str(row["status"])


def reason_text(row: Mapping[str, Any]) -> str:
    """The filter's own explanation of its decision (the ledger's `explanation`, e.g. 'DROP
    lateral_clear: |bearing| 74.2 > 60 deg, |step yaw rate| 0.0100 <= 0.1282 rad/s, min right depth
    35.30 m > 20 m'), and the frame's final fate when a later stage decided it."""
    text = str(row["explanation"])
    if row["status"] != "kept" and row["stage"] != "geofilter":
        text += f"; then {row['status']} at {row['stage']} ({row['reason']})"
    return text


def entity_root(map_name: str, uuid: str) -> str:
    return f"world/{rr.escape_entity_path_part(map_name)}/{rr.escape_entity_path_part(uuid)}"


def write_recording(run_dir: Path, out_path: Path, *, source_root: Path | None = None,
                    max_frames: int | None = None) -> Path:
    """Write the .rrd of the run's geofilter candidates (first `max_frames` in (traj_id, frame) order,
    their trajectories in full) to out_path atomically; returns out_path."""
    run_dir, out_path = Path(run_dir), Path(out_path)
    manifest = RunManifest.load(run_dir)
    # the manifest records the source as given (relative to where curate ran) or by name
    source = Path(source_root if source_root is not None else manifest.dataset.source)
    if not source.is_dir():
        raise LayoutError(f"the run's source {source} is not a folder here; give it with --source")
    settings = FilterParams.from_config(manifest.config["geofilter"])
    ledger = read_run_table(run_dir, LEDGER_FILE, columns=_LEDGER_COLUMNS)
    candidates = ledger.filter(pl.col("candidate").fill_null(False)).sort("traj_id", "frame")
    if max_frames is not None:
        candidates = candidates.head(max_frames)
    traj_ids = candidates.get_column("traj_id").unique(maintain_order=True).to_list()
    # another folder (or an empty one) would give a recording without a single depth image
    if traj_ids and not any((source / m / u).is_dir() for m, u in map(_split_id, traj_ids)):
        raise LayoutError(f"the source {source} holds none of the run's trajectories (e.g. {traj_ids[0]}); "
                          "give the run's source with --source")
    ingest = _read_parts(run_dir, "ingest", traj_ids, _INGEST_COLUMNS)
    per_traj = {} if ingest.is_empty() else {
        key[0]: df for key, df in ingest.join(ledger, on=["traj_id", "frame"], how="left").sort("traj_id", "frame")
        .partition_by("traj_id", as_dict=True).items()
    }
    missing = [t for t in traj_ids if t not in per_traj]
    if missing:
        raise LayoutError(f"{run_dir}: the ingest parts lack {len(missing)} trajectories of the ledger, e.g. {missing[0]}")
    mosaics = _read_mosaics(run_dir, manifest, traj_ids)
    shown = {(r["traj_id"], r["frame"]) for r in candidates.select("traj_id", "frame").iter_rows(named=True)}
    roots = [entity_root(*_split_id(t)) for t in traj_ids]

    def writer(tmp: Path) -> None:
        rec = rr.RecordingStream(APP_ID)
        rec.set_log_time_enabled(False)  # the frame tick is the only clock worth scrubbing
        rec.set_log_tick_enabled(False)
        rec.save(tmp, default_blueprint=_blueprint(traj_ids, roots))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        if not traj_ids:
            rec.log("world/summary", rr.TextDocument("The geometry filter found no candidate frames in this run."),
                    static=True)
        for traj_id, root in zip(traj_ids, roots):
            _log_trajectory(rec, root, per_traj[traj_id], mosaics.get(traj_id, {}), shown, source, settings)
        rec.flush()
        rec.disconnect()  # closes the file sink: the footer is written before the rename

    write_atomic(out_path, writer)
    return out_path


def _split_id(traj_id: str) -> tuple[str, str]:
    map_name, _, uuid = traj_id.partition("/")
    return map_name, uuid


def _read_parts(run_dir: Path, stage: str, traj_ids: Sequence[str], columns: Sequence[str]) -> pl.DataFrame:
    """The given trajectories' parts of one stage (those present), as one table."""
    ids = [task_id(t) for t in traj_ids if part_path(run_dir, stage, task_id(t)).is_file()]
    return read_parts(run_dir, stage, ids, columns) if ids else pl.DataFrame()


def _read_mosaics(run_dir: Path, manifest: RunManifest, traj_ids: Sequence[str]) -> dict[str, dict[int, bytes]]:
    """JPEG per (traj_id, frame): the mosaic stage's parts (every frame that got one), or, when those
    are gone, the Parquet shards (kept frames only)."""
    df = _read_parts(run_dir, "mosaic", traj_ids, ["traj_id", "frame", "mosaic"])
    shards = [run_file(run_dir, s.path) for s in manifest.shard_records("parquet")]
    if df.is_empty() and shards and traj_ids:
        df = (pl.scan_parquet(shards).select("traj_id", "frame", pl.col("image").alias("mosaic"))
              .filter(pl.col("traj_id").is_in(list(traj_ids))).collect())
    out: dict[str, dict[int, bytes]] = {}
    for t, f, jpeg in df.iter_rows():
        if jpeg is not None:
            out.setdefault(t, {})[int(f)] = jpeg
    return out


def _blueprint(traj_ids: Sequence[str], roots: Sequence[str]) -> rrb.Blueprint:
    tabs = [
        rrb.Horizontal(
            rrb.Spatial3DView(origin=root, name="trajectory",
                              contents=["+ $origin/**", "- $origin/mosaic", "- $origin/depth/**"]),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{root}/mosaic", name="mosaic (front over down)"),
                rrb.Spatial2DView(origin=f"{root}/depth", name="lateral depth (m)"),
                rrb.TextLogView(origin=f"{root}/reason", name="decision"),
                rrb.TextDocumentView(origin=f"{root}/summary", name="trajectory"),
            ),
            column_shares=[3, 2],
            name=traj_id,
        )
        for traj_id, root in zip(traj_ids, roots)
    ]
    if not tabs:
        return rrb.Blueprint(rrb.TextDocumentView(origin="world/summary"))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)


def _log_trajectory(rec: rr.RecordingStream, root: str, frames: pl.DataFrame, mosaics: Mapping[int, bytes],
                    shown: set[tuple[str, int]], source: Path, s: FilterParams) -> None:
    rows = frames.to_dicts()
    first = rows[0]
    posed = [r for r in rows if r["px"] is not None and r["py"] is not None and r["pz"] is not None]
    xyz = np.array([[r["px"], r["py"], r["pz"]] for r in posed], dtype=np.float64).reshape(-1, 3)
    rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    rec.log(f"{root}/path", rr.LineStrips3D([xyz], colors=[(200, 200, 200)], radii=[0.15]), static=True)
    rec.log(f"{root}/frames", rr.Points3D(xyz, colors=[FATE_COLOURS[fate_of(r)] for r in posed], radii=[0.5],
                                          labels=[str(r["frame"]) for r in posed]), static=True)
    target = _target(first)
    if target is not None:
        rec.log(f"{root}/target", rr.Points3D([target], colors=[TARGET_COLOUR], radii=[2.0], labels=["target"]),
                static=True)
    rec.log(f"{root}/summary", rr.TextDocument(_summary(rows, s), media_type=rr.MediaType.MARKDOWN), static=True)

    for r in rows:
        rec.set_time("frame", sequence=int(r["frame"]))
        pos = None if r["px"] is None else np.array([r["px"], r["py"], r["pz"]], dtype=np.float64)
        if pos is not None:
            rec.log(f"{root}/drone", rr.Points3D([pos], colors=[FATE_COLOURS[fate_of(r)]], radii=[1.0]))
            if r["bearing_deg"] is not None and r["yaw"] is not None:
                rec.log(f"{root}/bearing", rr.Arrows3D(origins=[pos], vectors=[_bearing_vector(r, pos, target)],
                                                       colors=[BEARING_COLOUR], labels=[f"{r['bearing_deg']:.1f} deg"]))
        if r["frame"] in mosaics:
            rec.log(f"{root}/mosaic", rr.EncodedImage(contents=mosaics[r["frame"]], media_type="image/jpeg"))
        else:
            rec.log(f"{root}/mosaic", rr.Clear(recursive=True))
        if (r["traj_id"], r["frame"]) in shown:
            _log_decision(rec, root, r, source, s)
        else:  # a depth image stays visible until cleared: never show one frame's depth on another
            rec.log(f"{root}/depth", rr.Clear(recursive=True))


def _target(row: Mapping[str, Any]) -> np.ndarray | None:
    if row["target_x"] is None:
        return None
    return np.array([row["target_x"], row["target_y"], row["target_z"]], dtype=np.float64)


def _bearing_vector(r: Mapping[str, Any], pos: np.ndarray, target: np.ndarray | None) -> np.ndarray:
    """Horizontal arrow along the bearing, as long as the horizontal distance to the target (10 m without one)."""
    theta = math.radians(r["bearing_deg"])
    length = 10.0 if target is None else float(np.hypot(*(target - pos)[:2]))
    heading = quat_from_euler(0.0, 0.0, float(r["yaw"]))
    return body_to_world(heading, [math.cos(theta) * length, math.sin(theta) * length, 0.0])


def _log_decision(rec: rr.RecordingStream, root: str, r: Mapping[str, Any], source: Path, s: FilterParams) -> None:
    text = reason_text(r)
    depth = None
    if r["side"] is not None:  # None: the filter never got a depth map (it quarantined the frame)
        path = source / r["map"] / r["uuid"] / depth_dir(f"{r['side']}camera") / f"{int(r['frame']):06d}.png"
        try:
            if not is_inside(source, path):
                raise LayoutError(f"{path} leaves the source root")
            depth = decode_depth_m(decode_png(path.read_bytes(), grayscale=True)).astype(np.float32)
        except (OSError, LayoutError) as e:
            text += f" [depth image unavailable: {e}]"
    if depth is None:
        rec.log(f"{root}/depth", rr.Clear(recursive=True))
    else:
        rec.log(f"{root}/depth", rr.DepthImage(depth, meter=1.0))
        rows, cols = region_slice(depth.shape, s.region)  # the very pixels the filter took the minimum over
        h, w = depth.shape[:2]
        if (rows.start, rows.stop, cols.start, cols.stop) != (0, h, 0, w):
            rec.log(f"{root}/depth/region", rr.Boxes2D(mins=[[cols.start, rows.start]],
                                                       sizes=[[cols.stop - cols.start, rows.stop - rows.start]],
                                                       colors=[(255, 255, 0)], labels=["inspected region"]))
    level = rr.TextLogLevel.WARN if r["status"] != "kept" else rr.TextLogLevel.INFO
    rec.log(f"{root}/reason", rr.TextLog(text, level=level))


def _summary(rows: Sequence[Mapping[str, Any]], s: FilterParams) -> str:
    first = rows[0]
    fates: dict[str, int] = {}
    for r in rows:
        fates[fate_of(r)] = fates.get(fate_of(r), 0) + 1
    lines = [
        f"### {first['traj_id']}",
        f"split `{first['split']}`, difficulty `{first['difficulty']}`, {len(rows)} frames: "
        + ", ".join(f"{k} {v}" for k, v in sorted(fates.items())),
        f"Target: {first['description']}",
        f"Filter: |bearing| > {s.bearing_threshold_deg:g} deg, |{s.rate_name}| <= {s.yaw_rate_eps_rad_s:.4f} rad/s "
        f"(terminal frames never), min lateral depth over region {list(s.region)} > {s.depth_threshold_m:g} m "
        "drops the frame.",
    ]
    return "\n\n".join(lines)
