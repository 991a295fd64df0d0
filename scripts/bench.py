"""`make bench`: curation throughput against floors measured in the same run, on the same frames
with the same worker count; worker speedup; peak memory. Prints figures; asserts nothing.

Floors, the bare loop every curation must do at least, over each trajectory's image frames:
  opencv : decode the front and down PNGs with OpenCV, resize each to 224x112 (area), stack,
           encode the JPEG (the naive loop people write);
  fast   : the same loop with the faster PNG decoder the curation uses (libspng, identical pixels).
The ratios are curated frames/s over floor frames/s: 1.0 against `opencv` means the whole
curation (ingest, mosaic, hints, geometry filter, binning, Parquet + MCAP shards, ledger,
manifest) runs as fast as the naive mosaic loop alone.

Workloads:
  embedded  : the embedded world's default recording (24 trajectories, 1,363 frames, about 52 KB
              per view, some filter candidates) and a copy repeated `--copies` times;
  realistic : synthetic 256x256 views of about 55 KB (TravelUAV-like), five 10 Hz log records per
              image frame, 50 frames per trajectory, no filter candidates; 40 and 120 trajectories.
Marginal rates (between the two sizes) cancel the per-run fixed costs (worker start-up, planning).

Two clocks. Wall-clock rates with `--workers` processes are what a user sees, but on a machine
shared with other jobs they swing with the load. CPU time with one worker (the process's own CPU
seconds, all its threads) barely does: frames per CPU-second is the rate of one idle core, and its
ratios are what the wall-clock ratios converge to on an idle machine (both the floors and the
curation split the work by trajectory). Compare ratios measured in the same run, not absolute
numbers across runs.
"""

from __future__ import annotations

import argparse
import math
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
import pyspng

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "aerialvla.cli"]
FRAMES_PER_TRAJECTORY = 50
REAL_SIZES = (40, 120)


# ---------------------------------------------------------------- floors

def floor_trajectory(traj_dir: str, decoder: str, size: int = 224, quality: int = 95) -> int:
    """Decode front + down PNGs, resize each to size x size/2, stack, encode JPEG; frames done."""
    d = Path(traj_dir)
    n = 0
    for front in sorted((d / "frontcamera").glob("*.png")):
        down = d / "downcamera" / front.name
        if decoder == "opencv":
            a = cv2.imdecode(np.frombuffer(front.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
            b = cv2.imdecode(np.frombuffer(down.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        else:  # RGB from libspng: the same resize, and the encoder is handed BGR
            a, b = pyspng.load(front.read_bytes()), pyspng.load(down.read_bytes())
        m = np.concatenate([cv2.resize(a, (size, size // 2), interpolation=cv2.INTER_AREA),
                            cv2.resize(b, (size, size // 2), interpolation=cv2.INTER_AREA)])
        if decoder != "opencv":
            m = cv2.cvtColor(m, cv2.COLOR_RGB2BGR)
        cv2.imencode(".jpg", m, [cv2.IMWRITE_JPEG_QUALITY, quality])
        n += 1
    return n


def trajectories(source: Path) -> list[str]:
    return sorted(str(p) for p in source.glob("*/*") if (p / "frontcamera").is_dir())


def run_floor(source: Path, workers: int, decoder: str) -> tuple[int, float, float]:
    """(frames, wall seconds, CPU seconds of this process: meaningful for one worker only)."""
    trajs = trajectories(source)
    t, c = time.perf_counter(), time.process_time()
    if workers == 1:
        n = sum(floor_trajectory(p, decoder) for p in trajs)
    else:
        with ProcessPoolExecutor(workers) as ex:
            n = sum(ex.map(floor_trajectory, trajs, [decoder] * len(trajs)))
    return n, time.perf_counter() - t, time.process_time() - c


# ---------------------------------------------------------------- curation

def run_pipeline_in_process(source: Path, out: Path, workers: int) -> tuple[dict, float, float]:
    """The curation itself (every stage, ledger, manifest): no interpreter start-up, no card."""
    from aerialvla.formats.curation_config import resolve
    from pipeline.run_pipeline import run_pipeline
    from pipeline.stage import RunContext
    from stages import all_stages

    shutil.rmtree(out, ignore_errors=True)
    cfg = resolve({}) | {"name": source.name}
    ctx = RunContext(out, source.resolve(), cfg)
    t, c = time.perf_counter(), time.process_time()
    report = run_pipeline(all_stages(), ctx, workers=workers, progress=False)
    return report.manifest, time.perf_counter() - t, time.process_time() - c


_PEAK_WRAPPER = (
    "import resource, subprocess, sys\n"
    "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def run_curate(source: Path, out: Path, workers: int) -> tuple[float, int]:
    """A fresh `curate` in a subprocess: (seconds, peak RSS KiB of its largest process)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [*CLI, "curate", "--source", str(source), "--out", str(out), "--workers", str(workers), "--quiet",
           "--card-dir", str(out / "card")]
    t = time.perf_counter()
    # A wrapper process per run, so the peak is this run's alone (ru_maxrss of waited-for descendants).
    done = subprocess.run([sys.executable, "-c", _PEAK_WRAPPER, *cmd], check=True, cwd=ROOT, capture_output=True, text=True)
    return time.perf_counter() - t, int(done.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- workloads

def replicate(source: Path, dest: Path, copies: int) -> Path:
    """A larger dataset: the same trajectories under new uuids (hard links, no extra disk)."""
    shutil.rmtree(dest, ignore_errors=True)
    for traj in trajectories(source):
        p = Path(traj)
        for c in range(copies):
            shutil.copytree(p, dest / p.parent.name / f"{p.name}-x{c}", copy_function=os.link)
    return dest


def _scene(rng: np.random.Generator, noise: float = 0.5) -> np.ndarray:
    """A rendered-looking 256x256 view: gradients, 25 shaded boxes, faint sensor noise; about 55 KB
    as PNG (TravelUAV's renders are of that size)."""
    y, x = np.mgrid[0:256, 0:256]
    img = np.stack([x, y, 255 - x], axis=-1) * 0.5 + 60.0
    for _ in range(25):
        x0, y0 = rng.integers(0, 240, 2)
        w, h = rng.integers(10, 90, 2)
        img[y0:y0 + h, x0:x0 + w] = rng.integers(0, 255, 3) + (y[y0:y0 + h, x0:x0 + w, None] - y0) * 0.3
    img += rng.normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def realistic(dest: Path, n_trajectories: int, pool: int = 60) -> Path:
    """`n_trajectories` of FRAMES_PER_TRAJECTORY frames: front and down views drawn (hard links)
    from a pool of distinct ~55 KB PNGs, tiny PNGs for the other views and the depth maps (no frame
    is a filter candidate, so the filter reads none), five log records per frame, flying north at
    2 m/s towards a target straight ahead."""
    from aerialvla.formats.traveluav.layout import CAMERAS, IMAGE_EVERY, LOG_PERIOD_S, depth_dir
    from aerialvla.formats.traveluav.recording import TrajectoryWriter, make_log_record
    from aerialvla.kernel.geometry import quat_from_euler

    shutil.rmtree(dest, ignore_errors=True)
    rng = np.random.default_rng(0)
    views = dest / ".pool"
    views.mkdir(parents=True)
    for i in range(pool):
        cv2.imwrite(str(views / f"{i}.png"), _scene(rng))
    cv2.imwrite(str(views / "small.png"), np.zeros((256, 256, 3), np.uint8))
    cv2.imwrite(str(views / "depth.png"), np.full((256, 256), 200, np.uint8))
    ticks = (FRAMES_PER_TRAJECTORY - 1) * IMAGE_EVERY + 1
    for t in range(n_trajectories):
        w = TrajectoryWriter(dest, f"Map{t % 4}", f"traj-{t:04d}")
        for tick in range(ticks):
            s = tick * LOG_PERIOD_S
            w.write_log(tick, make_log_record(
                tick, (2.0 * s, 0.0, -20.0), quat_from_euler(0.0, 0.0, 0.0), linear_velocity=(2.0, 0.0, 0.0),
                imu_angular_velocity=(0.0, 0.0, 0.0), imu_linear_acceleration=(0.0, 0.0, -9.81)))
            if tick % IMAGE_EVERY:
                continue
            k = (t * FRAMES_PER_TRAJECTORY + tick // IMAGE_EVERY) * 2
            for cam in CAMERAS:
                src = {"frontcamera": f"{k % pool}.png", "downcamera": f"{(k + 1) % pool}.png"}.get(cam, "small.png")
                (w.dir / cam).mkdir(parents=True, exist_ok=True)
                os.link(views / src, w.dir / cam / f"{tick:06d}.png")
            for cam in ("leftcamera", "rightcamera"):
                (w.dir / depth_dir(cam)).mkdir(parents=True, exist_ok=True)
                os.link(views / "depth.png", w.dir / depth_dir(cam) / f"{tick:06d}.png")
        w.write_mark("target_car", (500.0, 0.0, 0.0))
        w.write_descriptions(["a red car"])
    shutil.rmtree(views)  # the links keep the files
    return dest


def _warm(source: Path) -> None:
    """Read every file once, so no measurement pays for the first read from disk."""
    for p in source.rglob("*"):
        if p.is_file():
            p.read_bytes()


def describe(source: Path, manifest: dict) -> str:
    views = [p for t in trajectories(source)[:3] for p in sorted((Path(t) / "frontcamera").glob("*.png"))[:5]]
    kb = np.mean([p.stat().st_size for p in views]) / 1024
    logs = sum(1 for t in trajectories(source)[:3] for _ in (Path(t) / "log").glob("*.json"))
    frames = sum(1 for t in trajectories(source)[:3] for _ in (Path(t) / "frontcamera").glob("*.png"))
    g = manifest["geofilter"]
    return (f"256x256 views of {kb:.0f} KB, {logs / frames:.1f} log records per image frame, "
            f"{100 * g['candidates'] / manifest['totals']['in']:.1f}% filter candidates")


def measure(label: str, sources: list[tuple[str, Path]], workers: int, tmp: Path, cli: bool) -> None:
    rows = []
    for size, source in sources:
        _warm(source)
        n_cv, t_cv, _ = run_floor(source, workers, "opencv")
        n_fast, t_fast, _ = run_floor(source, workers, "fast")
        manifest, t_pipe, _ = run_pipeline_in_process(source, tmp / "pipe", workers)
        frames = manifest["totals"]["in"]
        assert n_cv == n_fast == frames, (n_cv, n_fast, frames)
        _, _, c_cv = run_floor(source, 1, "opencv")
        _, _, c_fast = run_floor(source, 1, "fast")
        _, t_pipe1, c_pipe = run_pipeline_in_process(source, tmp / "pipe1", 1)
        t_cli, rss = run_curate(source, tmp / "cli", workers) if cli else (math.nan, 0)
        rows.append((size, frames, (t_cv, t_fast, t_pipe), (c_cv, c_fast, c_pipe)))
        print(f"[{label} {size}: {frames} frames, {len(trajectories(source))} trajectories; {describe(source, manifest)}]")
        print(f"  wall clock, {workers} workers: floor opencv {frames / t_cv:7.1f}, floor fast {frames / t_fast:7.1f}, "
              f"curation {frames / t_pipe:7.1f} frames/s; curation / opencv floor {t_cv / t_pipe:.3f}, "
              f"/ fast floor {t_fast / t_pipe:.3f}")
        print(f"  CPU time, 1 worker:  floor opencv {frames / c_cv:7.1f}, floor fast {frames / c_fast:7.1f}, "
              f"curation {frames / c_pipe:7.1f} frames per CPU-second; curation / opencv floor {c_cv / c_pipe:.3f}, "
              f"/ fast floor {c_fast / c_pipe:.3f}")
        print(f"  curation speedup {workers} vs 1 workers (wall clock) {t_pipe1 / t_pipe:.2f}x")
        if cli:
            print(f"  `curate` command end to end {frames / t_cli:7.1f} frames/s ({t_cli:.2f} s, with interpreter start-up "
                  f"and the data card); peak RSS of its largest process {rss / 1024:.0f} MiB")
    (s1, f1, w1, c1), (s2, f2, w2, c2) = rows
    for clock, a, b, unit in (("wall clock", w1, w2, "frames/s"), ("CPU time", c1, c2, "frames per CPU-second")):
        cv, fast, pipe = ((f2 - f1) / (b[i] - a[i]) for i in range(3))
        print(f"[{label}, marginal {s1} -> {s2}, {clock}] curation {pipe:.1f}, floor opencv {cv:.1f}, floor fast {fast:.1f} "
              f"{unit}; curation / opencv floor {pipe / cv:.3f}, / fast floor {pipe / fast:.3f}; "
              f"fixed cost per run {a[2] - f1 / pipe:.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workload", choices=("embedded", "realistic", "both"), default="both")
    ap.add_argument("--source", type=Path, help="the embedded workload's folder (default: the embedded recording)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--copies", type=int, default=3, help="the embedded workload's larger size repeats every trajectory this many times")
    ap.add_argument("--no-cli", action="store_true", help="skip the end-to-end `curate` runs (and the peak memory)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aerialvla-bench-"))
    w = args.workers
    print(f"{w} workers, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start; frames per second "
          "count input image frames")
    try:
        if args.workload in ("embedded", "both"):
            source = args.source
            if source is None:
                from aerialvla.sim.simulate import default_recording

                source = default_recording(ROOT / "data" / "embedded", progress=True)
            big = replicate(source, tmp / "embedded-big", args.copies)
            measure("embedded", [("1x", source), (f"{args.copies}x", big)], w, tmp, not args.no_cli)
        if args.workload in ("realistic", "both"):
            small = realistic(tmp / "realistic-small", REAL_SIZES[0])
            large = replicate(small, tmp / "realistic-large", REAL_SIZES[1] // REAL_SIZES[0])
            measure("realistic", [(str(REAL_SIZES[0]), small), (str(REAL_SIZES[1]), large)], w, tmp, not args.no_cli)
        print(f"load average {os.getloadavg()[0]:.2f} at the end")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
