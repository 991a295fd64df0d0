"""`validate RUN`: the run folder still says what its manifest promises.

Checks: every shard's sha256 and size against the manifest; every Parquet shard's schema against
the shard schema; MCAP shards hold the same frames as their Parquet twins; counts reconcile
(per stage, ledger against manifest, shard rows against the ledger's kept frames).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq

from aerialvla.errors import ShardFormatError
from aerialvla.shard_schema import SHARD_SCHEMA
from pipeline.hashing import sha256_file


def validate_run(run: Path) -> tuple[list[str], str]:
    """(problems, a one-line summary of what was checked)."""
    run = Path(run)
    try:
        manifest: dict[str, Any] = json.loads((run / "manifest.json").read_text())
    except FileNotFoundError:
        return [f"{run / 'manifest.json'} is missing: not a completed run"], ""
    except json.JSONDecodeError as e:
        return [f"manifest.json does not parse: {e}"], ""
    problems: list[str] = []
    shards = manifest.get("shards", [])
    for rec in shards:
        path = run / rec["path"]
        if not path.is_file():
            problems.append(f"{rec['path']}: missing")
            continue
        if path.stat().st_size != rec["bytes"]:
            problems.append(f"{rec['path']}: {path.stat().st_size} bytes, manifest says {rec['bytes']}")
        digest = sha256_file(path)
        if digest != rec["sha256"]:
            problems.append(f"{rec['path']}: sha256 {digest[:16]}... != manifest {rec['sha256'][:16]}...")
            continue
        problems += _check_shard(run, rec)
    problems += _check_counts(run, manifest)
    listed = {rec["path"] for rec in shards}
    for f in sorted((run / "shards").rglob("shard-*")) if (run / "shards").is_dir() else []:
        if str(f.relative_to(run)) not in listed:
            problems.append(f"{f.relative_to(run)}: not listed in the manifest")
    frames = manifest.get("totals", {}).get("kept", 0)
    return problems, f"{len(shards)} shard(s) re-hashed, {frames} kept frames reconciled in {run}"


def _check_shard(run: Path, rec: dict[str, Any]) -> list[str]:
    path = run / rec["path"]
    if rec["format"] == "parquet":
        try:
            schema = pq.read_schema(path)
            rows = pq.ParquetFile(path).metadata.num_rows
        except Exception as e:  # pyarrow raises several types for a damaged file
            return [f"{rec['path']}: unreadable Parquet ({e})"]
        out = []
        if not schema.remove_metadata().equals(SHARD_SCHEMA):
            out.append(f"{rec['path']}: schema differs from the shard schema")
        if rows != rec["rows"]:
            out.append(f"{rec['path']}: {rows} rows, manifest says {rec['rows']}")
        return out
    from aerialvla.mcap_io import iter_mcap_labels, read_mcap_summary

    try:
        summary = read_mcap_summary(path)
        frames = [(lab["traj_id"], lab["frame"]) for lab in iter_mcap_labels(path)]
    except ShardFormatError as e:
        return [f"{rec['path']}: {e}"]
    out = [f"{rec['path']}: {c['topic']} has {c['message_count']} messages, expected {rec['rows']}"
           for c in summary["channels"] if c["message_count"] != rec["rows"]]
    twin = run / rec["path"].replace("shards/mcap/", "shards/parquet/", 1).replace(".mcap", ".parquet")
    if twin.is_file():
        try:
            table = pq.read_table(twin, columns=["traj_id", "frame"])
        except Exception:  # a damaged twin: its own manifest record reports it
            return out
        if frames != list(zip(table.column("traj_id").to_pylist(), table.column("frame").to_pylist())):
            out.append(f"{rec['path']}: frames differ from its Parquet twin {twin.relative_to(run)}")
    return out


def _check_counts(run: Path, manifest: dict[str, Any]) -> list[str]:
    from pipeline.run import ReconciliationError, reconcile

    out = []
    try:
        reconcile(manifest)
    except ReconciliationError as e:
        out.append(f"manifest counts: {e}")
    try:
        ledger = pl.read_parquet(run / "ledger.parquet", columns=["status", "shard"])
    except FileNotFoundError:
        return out + ["ledger.parquet is missing"]
    status = Counter(ledger.get_column("status").to_list())
    t = manifest["totals"]
    for k, key in (("kept", "kept"), ("dropped", "dropped"), ("quarantined", "quarantined")):
        if status.get(k, 0) != t[key]:
            out.append(f"ledger has {status.get(k, 0)} {k} frames, manifest totals say {t[key]}")
    if ledger.height != t["frames_in"]:
        out.append(f"ledger has {ledger.height} rows, manifest says {t['frames_in']} frames in")
    per_shard = Counter(ledger.filter(pl.col("status") == "kept").get_column("shard").to_list())
    for rec in manifest.get("shards", []):
        if rec["format"] == "parquet" and per_shard.get(rec["path"], 0) != rec["rows"]:
            out.append(f"{rec['path']}: ledger places {per_shard.get(rec['path'], 0)} kept frames there, manifest {rec['rows']}")
    return out
