"""`make bench`: curation throughput against a floor measured in the same run, worker speedup,
and peak memory at two dataset sizes. Prints figures; asserts nothing.

floor = the bare loop every curation must do at least: decode the front and down PNGs, resize,
encode the JPEG mosaic, over the same frames with the same worker count. The ratio is
curated frames/s divided by floor frames/s (1.0 would mean all the bookkeeping is free).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "aerialvla.cli"]


def floor_trajectory(traj_dir: str, size: int = 224, quality: int = 95) -> int:
    """Decode front + down PNGs, resize each to size x size/2, stack, encode JPEG; frames done."""
    d = Path(traj_dir)
    n = 0
    for front in sorted((d / "frontcamera").glob("*.png")):
        down = d / "downcamera" / front.name
        a = cv2.imdecode(np.frombuffer(front.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        b = cv2.imdecode(np.frombuffer(down.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        m = np.concatenate([cv2.resize(a, (size, size // 2), interpolation=cv2.INTER_AREA),
                            cv2.resize(b, (size, size // 2), interpolation=cv2.INTER_AREA)])
        cv2.imencode(".jpg", m, [cv2.IMWRITE_JPEG_QUALITY, quality])
        n += 1
    return n


def trajectories(source: Path) -> list[str]:
    return sorted(str(p) for p in source.glob("*/*") if (p / "frontcamera").is_dir())


def run_floor(source: Path, workers: int) -> tuple[int, float]:
    trajs = trajectories(source)
    t = time.perf_counter()
    if workers == 1:
        n = sum(floor_trajectory(p) for p in trajs)
    else:
        with ProcessPoolExecutor(workers) as ex:
            n = sum(ex.map(floor_trajectory, trajs))
    return n, time.perf_counter() - t


def run_curate(source: Path, out: Path, workers: int) -> tuple[dict, float, int]:
    """A fresh curate in a subprocess: (manifest, seconds, peak RSS KiB of its largest process)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [*CLI, "curate", "--source", str(source), "--out", str(out), "--workers", str(workers), "--quiet",
           "--card-dir", str(out / "card")]
    t = time.perf_counter()
    # A wrapper process per run, so the peak is this run's alone (ru_maxrss of waited-for descendants).
    done = subprocess.run([sys.executable, "-c", _PEAK_WRAPPER, *cmd], check=True, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    manifest = json.loads((out / "manifest.json").read_text())
    return manifest, seconds, int(done.stdout.strip().splitlines()[-1])


_PEAK_WRAPPER = (
    "import resource, subprocess, sys\n"
    "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def replicate(source: Path, dest: Path, copies: int) -> Path:
    """A larger dataset: the same trajectories under new uuids (hard links, no extra disk)."""
    shutil.rmtree(dest, ignore_errors=True)
    for traj in trajectories(source):
        p = Path(traj)
        for c in range(copies):
            target = dest / p.parent.name / f"{p.name}-x{c}"
            shutil.copytree(p, target, copy_function=os.link)
    return dest


def run_pipeline_in_process(source: Path, out: Path, workers: int) -> tuple[int, float]:
    """The curation itself (every stage, ledger, manifest): no interpreter start-up, no card."""
    from aerialvla.config import resolve
    from pipeline.run import run_pipeline
    from pipeline.stage import RunContext
    from stages import all_stages

    shutil.rmtree(out, ignore_errors=True)
    cfg = resolve({}) | {"name": source.name}
    ctx = RunContext(out, source.resolve(), cfg)
    t = time.perf_counter()
    report = run_pipeline(all_stages(), ctx, workers=workers, progress=False)
    return report.manifest["totals"]["in"], time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", type=Path, help="TravelUAV-layout folder (default: the embedded recording)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--copies", type=int, default=3, help="the larger dataset repeats every trajectory this many times")
    args = ap.parse_args()
    if args.source is None:
        from aerialvla.sim.simulate import default_recording

        args.source = default_recording(ROOT / "data" / "embedded", progress=True)
    tmp = Path(tempfile.mkdtemp(prefix="aerialvla-bench-"))
    w = args.workers
    try:
        big = replicate(args.source, tmp / "big", args.copies)
        print(f"{w} workers, {os.cpu_count()} cores; floor = decode front+down PNG, resize to 224x112 each, encode JPEG")
        measured = []
        for label, source in (("1x", args.source), (f"{args.copies}x", big)):
            n_floor, t_floor = run_floor(source, w)
            frames, t_pipe = run_pipeline_in_process(source, tmp / "pipe", w)
            _, t_pipe1 = run_pipeline_in_process(source, tmp / "pipe1", 1)
            _, t_cli, peak = run_curate(source, tmp / "cli", w)
            floor_fps, pipe_fps = n_floor / t_floor, frames / t_pipe
            print(f"[{label}: {frames} frames, {len(trajectories(source))} trajectories]")
            print(f"  floor                 {floor_fps:8.1f} frames/s  ({t_floor:.2f} s)")
            print(f"  curation (all stages) {pipe_fps:8.1f} frames/s  ({t_pipe:.2f} s)   ratio to floor {pipe_fps / floor_fps:.3f}")
            print(f"  curation, 1 worker    {frames / t_pipe1:8.1f} frames/s  ({t_pipe1:.2f} s)   speedup {w} vs 1 workers {t_pipe1 / t_pipe:.2f}x")
            print(f"  `curate` command      {frames / t_cli:8.1f} frames/s  ({t_cli:.2f} s, with interpreter start-up and the data card)")
            print(f"  peak RSS, largest process of `curate`: {peak / 1024:.0f} MiB")
            measured.append((frames, t_pipe, n_floor, t_floor))
        # The cost of each extra frame, with the per-run fixed costs (worker start-up, planning,
        # ledger) cancelled out between the two sizes.
        (f1, p1, n1, l1), (f2, p2, n2, l2) = measured
        marginal, marginal_floor = (f2 - f1) / (p2 - p1), (n2 - n1) / (l2 - l1)
        print(f"[marginal, {args.copies}x minus 1x] curation {marginal:.1f} frames/s, floor {marginal_floor:.1f} frames/s, "
              f"ratio {marginal / marginal_floor:.3f}; fixed cost per run {p1 - f1 / marginal:.2f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
