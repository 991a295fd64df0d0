"""`aerialvla-data inspect FILE`: what a shard holds (format summary + label content), one frame drawn, or JSON."""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla.formats.mcap_io import LABELS_TOPIC, iter_mcap_labels, read_mcap_frame, read_mcap_summary
from aerialvla.formats.mcap_labels import LABEL_COLUMNS, labels_from_row
from aerialvla.formats.shard_schema import METADATA_KEY
from aerialvla.kernel.errors import FrameIndexError, ShardFormatError
from pipeline.atomic import write_bytes_atomic

CONTENT_COLUMNS = ("traj_id", "hint", "bin_dx", "bin_dz", "bin_dpsi", "land", "evasion", "split", "difficulty")
N_BINS = 99
BUCKET_WIDTH = 10  # 99 bins -> 10 ranges: 0-9, 10-19, ..., 90-98
SEAM_ROW = 112  # mosaic: front view above, down view below
EXPORT_SCALE = 3
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_FONT_SCALE = 0.5
_LINE_H = 18
_MARGIN = 6


# ---------------------------------------------------------------- content (shared by both formats)

def _bin_summary(values: np.ndarray) -> dict[str, Any]:
    inside = values[(values >= 0) & (values < N_BINS)]
    counts = np.bincount(inside, minlength=N_BINS)
    buckets = {
        f"{lo}-{min(lo + BUCKET_WIDTH, N_BINS) - 1}": int(counts[lo:lo + BUCKET_WIDTH].sum())
        for lo in range(0, N_BINS, BUCKET_WIDTH)
    }
    mode = int(np.argmax(counts)) if inside.size else None  # ties -> the smallest bin
    return {
        "buckets": buckets,
        "min": int(values.min()) if values.size else None,
        "max": int(values.max()) if values.size else None,
        "mode": mode,
        "mode_count": int(counts[mode]) if mode is not None else 0,
        "out_of_range": int(values.size - inside.size),
    }


def content_summary(df: pl.DataFrame) -> dict[str, Any]:
    """Trajectories, frames, hints, per-axis bin histograms, LAND/evasion counts and splits of shard rows."""
    hints = df.group_by("hint").len().sort(["len", "hint"], descending=[True, False])
    splits = (
        df.group_by("split")
        .agg(pl.col("traj_id").n_unique().alias("trajectories"), pl.len().alias("frames"))
        .sort("split")
    )
    difficulty = df.group_by("difficulty").len().sort("difficulty")
    return {
        "trajectories": df["traj_id"].n_unique(),
        "frames": df.height,
        "land": int(df["land"].sum()),
        "evasion": int(df["evasion"].sum()),
        "hints": {row["hint"]: row["len"] for row in hints.iter_rows(named=True)},
        "splits": {r["split"]: {"trajectories": r["trajectories"], "frames": r["frames"]} for r in splits.iter_rows(named=True)},
        "difficulty": {row["difficulty"]: row["len"] for row in difficulty.iter_rows(named=True)},
        "bins": {axis: _bin_summary(df[f"bin_{axis}"].cast(pl.Int64).to_numpy()) for axis in ("dx", "dz", "dpsi")},
    }


def _labels_frame(labels: list[dict[str, Any]]) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "traj_id": [r["traj_id"] for r in labels],
            "hint": [r["hint"] for r in labels],
            "bin_dx": [r["bins"][0] for r in labels],
            "bin_dz": [r["bins"][1] for r in labels],
            "bin_dpsi": [r["bins"][2] for r in labels],
            "land": [r["land"] for r in labels],
            "evasion": [r["evasion"] for r in labels],
            "split": [r["split"] for r in labels],
            "difficulty": [r["difficulty"] for r in labels],
        },
        schema={"traj_id": pl.String, "hint": pl.String, "bin_dx": pl.Int64, "bin_dz": pl.Int64, "bin_dpsi": pl.Int64,
                "land": pl.Boolean, "evasion": pl.Boolean, "split": pl.String, "difficulty": pl.String},
    )


# ---------------------------------------------------------------- per-format reports

def _mcap_report(path: Path) -> dict[str, Any]:
    summary = read_mcap_summary(path)
    has_labels = any(channel["topic"] == LABELS_TOPIC for channel in summary["channels"])
    content = content_summary(_labels_frame(list(iter_mcap_labels(path)))) if has_labels else None
    return {"file": str(path), "format": "mcap", "summary": summary, "content": content}


def _parquet_file(path: Path) -> pq.ParquetFile:
    try:
        # verifies page CRCs where the writer stored them (write_page_checksum=True)
        return pq.ParquetFile(path, page_checksum_verification=True)
    except (pa.ArrowException, OSError) as error:
        raise ShardFormatError(f"{path}: corrupt or truncated Parquet file ({error})") from error


def _parquet_report(path: Path) -> dict[str, Any]:
    pf = _parquet_file(path)
    schema = pf.schema_arrow
    raw_meta = (schema.metadata or {}).get(METADATA_KEY)
    try:
        aerialvla_meta = json.loads(raw_meta) if raw_meta is not None else None
    except ValueError as error:
        raise ShardFormatError(f"{path}: file metadata 'aerialvla' is not JSON ({error})") from error
    missing = [name for name in CONTENT_COLUMNS if name not in schema.names]
    content = None
    if not missing:
        try:
            table = pf.read(columns=list(CONTENT_COLUMNS))  # never the image column
        except (pa.ArrowException, OSError) as error:
            raise ShardFormatError(f"{path}: corrupt Parquet data ({error})") from error
        content = content_summary(pl.from_arrow(table))
    summary = {
        "file_bytes": path.stat().st_size,
        "rows": pf.metadata.num_rows,
        "row_groups": pf.metadata.num_row_groups,
        "created_by": pf.metadata.created_by,
        "schema": [{"name": field.name, "type": str(field.type)} for field in schema],
        "metadata": {"aerialvla": aerialvla_meta},
        "other_metadata_keys": sorted(
            key.decode(errors="replace") for key in (schema.metadata or {}) if key not in (METADATA_KEY, b"ARROW:schema")
        ),
    }
    report: dict[str, Any] = {"file": str(path), "format": "parquet", "summary": summary, "content": content}
    if missing:
        report["content_missing_columns"] = missing
    return report


def _parquet_frame(path: Path, n: int) -> tuple[bytes, dict[str, Any], int]:
    pf = _parquet_file(path)
    total = pf.metadata.num_rows
    if not 0 <= n < total:
        raise FrameIndexError(f"{path}: frame {n} out of range (the file has {total} rows: 0..{total - 1})")
    missing = [name for name in (*LABEL_COLUMNS, "image") if name not in pf.schema_arrow.names]
    if missing:
        raise ShardFormatError(f"{path}: not an aerialvla shard (missing columns: {', '.join(missing)})")
    starts = np.cumsum([0] + [pf.metadata.row_group(g).num_rows for g in range(pf.metadata.num_row_groups)])
    group = int(np.searchsorted(starts, n, side="right")) - 1
    try:
        table = pf.read_row_group(group, columns=[*LABEL_COLUMNS, "image"])
    except (pa.ArrowException, OSError) as error:
        raise ShardFormatError(f"{path}: corrupt Parquet data in row group {group} ({error})") from error
    row = table.slice(n - int(starts[group]), 1).to_pylist()[0]
    return row["image"], labels_from_row(row), total


def _frame(path: Path, kind: str, n: int) -> tuple[bytes, dict[str, Any], int]:
    if kind == "parquet":
        return _parquet_frame(path, n)
    image, labels = read_mcap_frame(path, n)
    total = next(c["message_count"] for c in read_mcap_summary(path)["channels"] if c["topic"] == LABELS_TOPIC)
    return image, labels, total


# ---------------------------------------------------------------- drawing one frame

def _text_width(text: str) -> int:
    return cv2.getTextSize(text, _FONT, _FONT_SCALE, 1)[0][0]


def _wrap(text: str, width_px: int) -> list[str]:
    """Greedy word wrap measured in pixels; the built-in fonts draw ASCII only, so anything else becomes '?'."""
    lines: list[str] = []
    for paragraph in text.encode("ascii", "replace").decode().split("\n"):
        line = ""
        for word in paragraph.split(" "):
            candidate = f"{line} {word}" if line else word
            if line and _text_width(candidate) > width_px:
                lines.append(line)
                line = word
            else:
                line = candidate
        lines.append(line)
    return lines


def _put_lines(image: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]], top: int) -> None:
    """Text lines from y=top, each on a darkened band so it reads on any background."""
    for i, (text, color) in enumerate(lines):
        y = top + i * _LINE_H
        band = image[y:y + _LINE_H, : _text_width(text) + 2 * _MARGIN]
        band[:] = (band * 0.3).astype(np.uint8)
        cv2.putText(image, text, (_MARGIN, y + _LINE_H - 5), _FONT, _FONT_SCALE, color, 1, cv2.LINE_AA)


def render_frame(jpeg: bytes, labels: dict[str, Any], *, scale: int = EXPORT_SCALE) -> np.ndarray:
    """The mosaic upscaled (nearest) with its labels drawn on: prompt over the front view, labels over the down view."""
    mosaic = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if mosaic is None:
        raise ShardFormatError(f"{labels['traj_id']} frame {labels['frame']}: image is not a decodable JPEG")
    h, w = mosaic.shape[:2]
    image = cv2.resize(mosaic, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    seam = SEAM_ROW * scale
    cv2.line(image, (0, seam), (w * scale - 1, seam), (0, 255, 255), 1)
    white, yellow, red = (255, 255, 255), (0, 255, 255), (60, 60, 255)
    width_px = w * scale - 2 * _MARGIN

    header = f"{labels['traj_id']}  frame {labels['frame']} (#{labels['frame_index']})  {labels['split']} / {labels['difficulty']}"
    top = [(header, yellow)] + [(line, white) for line in _wrap(labels["prompt"], width_px)]
    fits = max(1, (seam - _MARGIN) // _LINE_H)
    if len(top) > fits:
        top = top[: fits - 1] + [("...", white)]
    _put_lines(image, top, _MARGIN)

    dx, dz, dpsi = labels["action"]
    bdx, bdz, bdpsi = labels["bins"]
    bottom = [
        (f"hint: {labels['hint'] or '(none)'}   bearing: {labels['bearing_deg']:+.1f} deg", white),
        (f"action: \"{labels['action_text']}\"   bins: dx {bdx}  dz {bdz}  dpsi {bdpsi}", white),
        (f"dx {dx:.3f} m   dz {dz:+.3f} m (down +)   dpsi {dpsi:+.4f} rad", white),
        (f"evasion: {'YES' if labels['evasion'] else 'no'}", yellow if labels["evasion"] else white),
    ]
    if labels["land"]:
        bottom.append(("LAND", red))
    _put_lines(image, bottom, h * scale - _MARGIN - len(bottom) * _LINE_H)
    return image


def _write_png_atomic(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ShardFormatError(f"{path}: PNG encoding failed")
    if not path.parent.is_dir():  # an export names a file in an existing folder: no folder is created
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path.parent))
    write_bytes_atomic(path, data.tobytes(), durable=False)


# ---------------------------------------------------------------- text output

def _fmt_bytes(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    size, units = n / 1024, ["KiB", "MiB", "GiB"]
    while size >= 1024 and len(units) > 1:
        size, units = size / 1024, units[1:]
    return f"{size:.2f} {units[0]}"


def _content_lines(content: dict[str, Any]) -> list[str]:
    splits = "; ".join(f"{name}: {v['trajectories']} traj, {v['frames']} frames" for name, v in content["splits"].items())
    hints = ", ".join(f"{hint or '(empty)'}: {count}" for hint, count in content["hints"].items())
    lines = [
        "content:",
        f"    trajectories: {content['trajectories']}   frames: {content['frames']}   "
        f"LAND: {content['land']}   evasion: {content['evasion']}",
        f"    splits:       {splits}",
        f"    difficulty:   {', '.join(f'{k}: {v}' for k, v in content['difficulty'].items())}",
        f"    hints:        {hints}",
    ]
    for axis, b in content["bins"].items():
        buckets = " ".join(f"{k}:{v}" for k, v in b["buckets"].items())
        extra = f"   out of range: {b['out_of_range']}" if b["out_of_range"] else ""
        lines.append(f"    bins {axis:<5}  {buckets}   min {b['min']} max {b['max']} mode {b['mode']} (x{b['mode_count']}){extra}")
    return lines


def _mcap_lines(report: dict[str, Any]) -> list[str]:
    s = report["summary"]
    lines = [
        f"file:         {report['file']} ({_fmt_bytes(s['file_bytes'])})",
        f"library:      {s['library']}",
        f"profile:      {s['profile']}",
        f"messages:     {s['message_count']}",
        f"duration:     {s['duration_s']:.9f}s",
        f"start:        {s['start_ns'] / 1e9:.9f}",
        f"end:          {s['end_ns'] / 1e9:.9f}",
        "compression:",
    ]
    for name, count in s["compression"].items():
        lines.append(
            f"    {name}: [{count}/{s['chunk_count']} chunks] [{_fmt_bytes(s['uncompressed_bytes'])}/"
            f"{_fmt_bytes(s['compressed_bytes'])} (ratio {s['compression_ratio']:.3f})]"
        )
    lines.append("channels:")
    width = max((len(c["topic"]) for c in s["channels"]), default=0)
    for c in s["channels"]:
        lines.append(
            f"    ({c['id']}) {c['topic']:<{width}}  {c['message_count']:>7} msgs ({c['rate_hz']:.2f} Hz)  : "
            f"{c['schema']} [{c['schema_encoding']}/{c['message_encoding']}]"
        )
    names: dict[str, int] = {}
    for record in s["metadata"]:
        names[record["name"]] = names.get(record["name"], 0) + 1
    lines.append(f"metadata:     {s['metadata_count']} records ({', '.join(f'{k} x{v}' for k, v in names.items())})")
    for record in s["metadata"]:
        if record["name"] == "aerialvla":
            lines.append(f"    aerialvla: {json.dumps(record['data'])}")
    lines.extend(_content_lines(report["content"]) if report["content"] else [f"content:      none (no {LABELS_TOPIC} channel)"])
    return lines


def _parquet_lines(report: dict[str, Any]) -> list[str]:
    s = report["summary"]
    lines = [
        f"file:         {report['file']} ({_fmt_bytes(s['file_bytes'])})",
        f"rows:         {s['rows']}",
        f"row groups:   {s['row_groups']}",
        f"created by:   {s['created_by']}",
        "schema:",
        *(f"    {field['name']}: {field['type']}" for field in s["schema"]),
        f"metadata:     aerialvla = {json.dumps(s['metadata']['aerialvla'])}",
    ]
    if s["other_metadata_keys"]:
        lines.append(f"    other keys: {', '.join(s['other_metadata_keys'])}")
    if report["content"]:
        lines.extend(_content_lines(report["content"]))
    else:
        lines.append(f"content:      none (not a shard; missing columns: {', '.join(report['content_missing_columns'])})")
    return lines


def _frame_lines(path: Path, n: int, total: int, image: bytes, labels: dict[str, Any], export: Path | None) -> list[str]:
    lines = [f"{path}: frame {n} of {total} ({len(image)} bytes JPEG)"]
    lines.extend(f"    {key:<12} {json.dumps(value, ensure_ascii=False)}" for key, value in labels.items())
    if export is not None:
        lines.append(f"exported:    {export}")
    return lines


# ---------------------------------------------------------------- entry point

def _fail(message: str) -> int:
    print(f"error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def inspect_file(path: Path, *, frame: int | None, export: Path | None, as_json: bool) -> int:
    """Print a summary of a .mcap or .parquet shard (or one frame's labels, optionally drawn to a PNG); exit code."""
    path = Path(path)
    if export is not None and frame is None:
        return _fail("--export needs --frame N")
    if export is not None and Path(export).suffix.lower() != ".png":
        return _fail(f"{export}: the export file must end in .png")
    if not path.exists():
        return _fail(f"{path}: no such file")
    if not path.is_file():
        return _fail(f"{path}: not a regular file")
    kind = {".mcap": "mcap", ".parquet": "parquet"}.get(path.suffix.lower())
    if kind is None:
        return _fail(f"{path}: unknown file type '{path.suffix}' (expected .mcap or .parquet)")
    try:
        if frame is None:
            report = _mcap_report(path) if kind == "mcap" else _parquet_report(path)
            text = _mcap_lines(report) if kind == "mcap" else _parquet_lines(report)
            out: Any = report
        else:
            image, labels, total = _frame(path, kind, frame)
            if export is not None:
                _write_png_atomic(Path(export), render_frame(image, labels))
            out = {"file": str(path), "format": kind, "frame": frame, "frames": total, "image_bytes": len(image),
                   "labels": labels, "export": str(export) if export is not None else None}
            text = _frame_lines(path, frame, total, image, labels, export)
    except (ShardFormatError, FrameIndexError) as error:
        return _fail(str(error))
    except OSError as error:
        return _fail(f"{error.filename or path}: {error.strerror or error}")
    print(json.dumps(out, ensure_ascii=False) if as_json else "\n".join(text))
    return 0
