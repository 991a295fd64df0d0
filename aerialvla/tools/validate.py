"""`validate RUN`: the run folder still says what its manifest promises.

Checks: every shard's sha256 and size against the manifest; every Parquet shard's schema against
the shard schema; MCAP shards hold the same frames as their Parquet twins; counts reconcile
(per stage, ledger against manifest, shard rows against the ledger's kept frames).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import polars as pl
import pyarrow.parquet as pq

from aerialvla.formats.run_manifest import RunManifest, ShardRecord, read_run_table, run_file
from aerialvla.formats.shard_schema import SHARD_SCHEMA
from aerialvla.kernel.errors import ManifestError, RunTableError, ShardFormatError
from pipeline.hashing import sha256_file


def validate_run(run: Path) -> tuple[list[str], str]:
    """(problems, a one-line summary of what was checked)."""
    run = Path(run)
    try:
        manifest = RunManifest.load(run)
    except ManifestError as e:
        return [str(e)], ""
    problems: list[str] = []
    for rec in manifest.shards:
        try:
            path = run_file(run, rec.path)
        except ManifestError as e:  # never hash (or report on) a file outside the run
            problems.append(str(e))
            continue
        if not path.is_file():
            problems.append(f"{rec.path}: missing")
            continue
        if path.stat().st_size != rec.bytes:
            problems.append(f"{rec.path}: {path.stat().st_size} bytes, manifest says {rec.bytes}")
        digest = sha256_file(path)
        if digest != rec.sha256:
            problems.append(f"{rec.path}: sha256 {digest[:16]}... != manifest {rec.sha256[:16]}...")
            continue
        problems += _check_shard(run, rec, path)
    problems += _check_counts(run, manifest)
    listed = {rec.path for rec in manifest.shards}
    for f in sorted((run / "shards").rglob("shard-*")) if (run / "shards").is_dir() else []:
        if f.relative_to(run).as_posix() not in listed:
            problems.append(f"{f.relative_to(run)}: not listed in the manifest")
    return problems, f"{len(manifest.shards)} shard(s) re-hashed, {manifest.totals.kept} kept frames reconciled in {run}"


def _check_shard(run: Path, rec: ShardRecord, path: Path) -> list[str]:
    if rec.format == "parquet":
        try:
            schema = pq.read_schema(path)
            rows = pq.ParquetFile(path).metadata.num_rows
        except Exception as e:  # pyarrow raises several types for a damaged file
            return [f"{rec.path}: unreadable Parquet ({e})"]
        out = []
        if not schema.remove_metadata().equals(SHARD_SCHEMA):
            out.append(f"{rec.path}: schema differs from the shard schema")
        if rows != rec.rows:
            out.append(f"{rec.path}: {rows} rows, manifest says {rec.rows}")
        return out
    from aerialvla.formats.mcap_io import iter_mcap_labels, read_mcap_summary

    try:
        summary = read_mcap_summary(path)
        frames = [(lab["traj_id"], lab["frame"]) for lab in iter_mcap_labels(path)]
    except ShardFormatError as e:
        return [f"{rec.path}: {e}"]
    out = [f"{rec.path}: {c['topic']} has {c['message_count']} messages, expected {rec.rows}"
           for c in summary["channels"] if c["message_count"] != rec.rows]
    try:
        twin = run_file(run, rec.path.replace("shards/mcap/", "shards/parquet/", 1).replace(".mcap", ".parquet"))
    except ManifestError as e:
        return out + [f"{rec.path}: its Parquet twin: {e}"]
    if twin.is_file():
        try:
            table = pq.read_table(twin, columns=["traj_id", "frame"])
        except Exception as e:  # a damaged twin is reported where it is checked itself; say why no comparison
            return out + [f"{rec.path}: its Parquet twin {twin.relative_to(run)} is unreadable ({e})"]
        if frames != list(zip(table.column("traj_id").to_pylist(), table.column("frame").to_pylist())):
            out.append(f"{rec.path}: frames differ from its Parquet twin {twin.relative_to(run)}")
    return out


def _check_counts(run: Path, manifest: RunManifest) -> list[str]:
    from pipeline.run_pipeline import LEDGER_FILE, ReconciliationError, reconcile

    out = []
    try:
        reconcile(manifest.raw)
    except ReconciliationError as e:
        out.append(f"manifest counts: {e}")
    try:
        ledger = read_run_table(run, LEDGER_FILE, columns=["status", "shard"])
    except RunTableError as e:
        return out + [str(e)]
    status = Counter(ledger.get_column("status").to_list())
    t = manifest.totals
    for k, n in (("kept", t.kept), ("dropped", t.dropped), ("quarantined", t.quarantined)):
        if status.get(k, 0) != n:
            out.append(f"ledger has {status.get(k, 0)} {k} frames, manifest totals say {n}")
    if ledger.height != t.received:
        out.append(f"ledger has {ledger.height} rows, manifest says {t.received} frames in")
    per_shard = Counter(ledger.filter(pl.col("status") == "kept").get_column("shard").to_list())
    for rec in manifest.shard_records("parquet"):
        if per_shard.get(rec.path, 0) != rec.rows:
            out.append(f"{rec.path}: ledger places {per_shard.get(rec.path, 0)} kept frames there, manifest {rec.rows}")
    return out
