"""`make bench`: LeRobot export throughput against a floor measured in the same run. Prints figures;
asserts nothing.

floor = the bare loop an export with image statistics must do at least, over the same shards: read
every Parquet shard, decode every mosaic JPEG, write the JPEG bytes and the frame columns into one
Parquet file. The export adds `validate` (re-hashing every shard, reconciling the ledger), the
per-episode and dataset statistics, the metadata files and the atomic folder rename.

Usage: python scripts/bench_export.py [RUN] [--repeat N]   (RUN default runs/embedded, curated first if missing)
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aerialvla.export.lerobot import export_lerobot
from aerialvla.tools.validate import validate_run

CLI = [sys.executable, "-m", "aerialvla.cli"]


def floor(run: Path, out: Path) -> int:
    manifest = json.loads((run / "manifest.json").read_text())
    tables = []
    for shard in sorted((s for s in manifest["shards"] if s["format"] == "parquet"), key=lambda s: s["path"]):
        table = pq.read_table(run / shard["path"])
        for jpeg in table.column("image").to_pylist():
            cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        tables.append(table.select(["image", "frame", "action_dx", "action_dz", "action_dpsi", "position", "yaw"]))
    combined = pa.concat_tables(tables)
    pq.write_table(combined, out, compression="snappy")
    return combined.num_rows


def timed(fn) -> tuple[float, object]:
    t = time.perf_counter()
    result = fn()
    return time.perf_counter() - t, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", type=Path, default=Path("runs/embedded"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        tmp = Path(tmp)
        if not (args.run / "manifest.json").is_file():
            print(f"curating the embedded default dataset into {args.run} first", file=sys.stderr)
            subprocess.run([*CLI, "curate", "--out", str(args.run), "--card-dir", str(tmp / "cards"), "--quiet"], check=True)
        floors, exports, validates = [], [], []
        frames = 0
        for i in range(args.repeat):  # interleaved, so load changes on a shared machine hit both alike
            t, frames = timed(lambda: floor(args.run, tmp / "floor.parquet"))
            floors.append(t)
            t, report = timed(lambda: export_lerobot(args.run, tmp / "lerobot"))
            exports.append(t)
            t, _ = timed(lambda: validate_run(args.run))
            validates.append(t)
        size = sum(p.stat().st_size for p in (tmp / "lerobot").rglob("*") if p.is_file())
        shutil.rmtree(tmp / "lerobot")
    f, e, v = (float(np.median(x)) for x in (floors, exports, validates))
    print(f"LeRobot export of {args.run}: {frames} frames, {report.episodes} episodes, {report.tasks} tasks, "
          f"{size / 2**20:.1f} MiB (median of {args.repeat})")
    print(f"  floor (read shards, decode JPEGs, write one Parquet): {f:.2f} s = {frames / f:.0f} frames/s")
    print(f"  export lerobot (validate + stats + metadata):        {e:.2f} s = {frames / e:.0f} frames/s, "
          f"ratio {f / e:.2f} of floor")
    print(f"  of which validate alone:                              {v:.2f} s")


if __name__ == "__main__":
    main()
