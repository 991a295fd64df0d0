"""`make bench`: the Ray executor against the local executor, 2 workers each, on the same jobs and
the same frames. Prints figures, and whether both wrote the same shards; asserts only that the
trivial jobs' results are right.

Figures:
  start-up / shut-down : making the executor (a local Ray of 2 CPUs, or the local pool, which starts
                         its 2 forkserver processes, importing the stage modules, on first use: in the
                         warm-up round of 50 trivial jobs) and closing it;
  overhead per task    : 400 trivial jobs (`operator.add`) through each executor, after a warm-up
                         round: wall seconds per job, and Ray's extra over the local pool;
  throughput           : the curation (every stage, ledger, manifest) of bench.py's `realistic`
                         workload (256x256 views of about 55 KB, 50 frames per trajectory) at two
                         sizes; the marginal rate between them cancels each run's fixed costs
                         (planning, the workers' first imports, the ledger). Rounds alternate the
                         executors, so a change of machine load hits both.
Two clocks: wall seconds, and the CPU seconds of this process and every process below it (the local
pool's forkserver and workers; Ray's GCS, raylet, agents and workers), read from /proc while they
live. On a machine shared with other jobs the load moves the wall clock far more than CPU time;
compare ratios of one run.
"""

from __future__ import annotations

import argparse
import operator
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import _warm, realistic, replicate  # noqa: E402 - the workload bench.py measures

TRIVIAL_JOBS = 400


def _executor(kind: str, workers: int, temp_dir: str):
    from pipeline.executors import ProcessExecutor
    from pipeline.run_pipeline import stage_modules
    from stages import all_stages

    if kind == "local":
        return ProcessExecutor(workers, preload=stage_modules(all_stages()))
    from pipeline.executors.ray import RayExecutor

    return RayExecutor(workers=workers, temp_dir=temp_dir)


def _timed(fn: Callable[[], object]) -> tuple[object, float]:
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def tree_cpu() -> float:
    """CPU seconds (user + system, all threads) of this process and its live descendants."""
    tick = os.sysconf("SC_CLK_TCK")
    stats: dict[int, tuple[int, float]] = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        stats[int(pid)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    total, todo = 0.0, [os.getpid()]
    while todo:
        pid = todo.pop()
        total += stats.get(pid, (0, 0.0))[1]
        todo += children.get(pid, [])
    return total


def per_task(ex) -> tuple[float, float]:
    """(seconds of a warm-up round of 50 trivial jobs, in which the local pool starts its processes;
    wall seconds per trivial job after it)."""
    jobs = [(i, 1) for i in range(TRIVIAL_JOBS)]
    _, warm = _timed(lambda: list(ex.imap_unordered(operator.add, jobs[:50])))
    results, took = _timed(lambda: dict(ex.imap_unordered(operator.add, jobs)))
    assert results == {i: i + 1 for i in range(TRIVIAL_JOBS)}
    return warm, took / TRIVIAL_JOBS


def curate(ex, source: Path, out: Path) -> tuple[int, float, float, dict[str, str]]:
    """(frames, wall seconds, CPU seconds, shard path -> sha256) of one fresh curation."""
    from aerialvla.formats.curation_config import resolve
    from pipeline.run_pipeline import run_pipeline
    from pipeline.stage import RunContext
    from stages import all_stages

    shutil.rmtree(out, ignore_errors=True)
    cfg = resolve({}) | {"name": source.name}
    cpu = tree_cpu()
    report, took = _timed(lambda: run_pipeline(all_stages(), RunContext(out, source.resolve(), cfg), executor=ex,
                                               progress=False))
    cpu = tree_cpu() - cpu
    m = report.manifest
    return m["totals"]["in"], took, cpu, {s["path"]: s["sha256"] for s in m["shards"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sizes", type=int, nargs=2, default=(20, 60), metavar=("SMALL", "LARGE"),
                    help="trajectories of the two throughput workloads (LARGE a multiple of SMALL)")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    try:
        import ray  # noqa: F401
    except ImportError:
        print("bench_ray: Ray is not installed (pip install 'aerialvla-data[ray]'); skipped")
        return
    w, (small_n, large_n) = args.workers, args.sizes
    tmp = Path(tempfile.mkdtemp(prefix="avbench-ray-", dir="/tmp"))  # short: Ray's socket paths
    print(f"[ray executor vs local executor] {w} workers each, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f} at start")
    try:
        small = realistic(tmp / "small", small_n)
        large = replicate(small, tmp / "large", large_n // small_n)
        for src in (small, large):
            _warm(src)
        rows: dict[str, list[tuple[float, ...]]] = {"local": [], "ray": []}
        shards: dict[str, dict[str, str]] = {}
        for r in range(args.rounds):
            for kind in (("local", "ray") if r % 2 == 0 else ("ray", "local")):
                ex, start = _timed(lambda: _executor(kind, w, str(tmp / "ray")))
                warm, task = per_task(ex)
                n1, t1, c1, _ = curate(ex, small, tmp / "out-small")
                n2, t2, c2, shards[kind] = curate(ex, large, tmp / "out-large")
                _, stop = _timed(ex.close)
                rows[kind].append((start, warm, stop, task, t1, t2, c1, c2))
        print(f"  workload: bench.py's realistic, {small_n} and {large_n} trajectories ({n1} and {n2} frames)")
        for kind, runs in rows.items():
            for i, (start, warm, stop, task, t1, t2, c1, c2) in enumerate(runs):
                print(f"  {kind:>5} round {i + 1}: start-up {start:5.2f} s + warm-up {warm:5.2f} s, shut-down {stop:5.2f} s, "
                      f"{task * 1e3:6.2f} ms per trivial task")
                print(f"                 curation, wall clock: {n1 / t1:6.1f} frames/s ({n1} frames), {n2 / t2:6.1f} frames/s "
                      f"({n2} frames), marginal {(n2 - n1) / (t2 - t1):6.1f} frames/s")
                print(f"                 curation, CPU time:   {n1 / c1:6.1f} frames per CPU-second, {n2 / c2:6.1f}, "
                      f"marginal {(n2 - n1) / (c2 - c1):6.1f}")
        best = {k: (min(r[3] for r in v), max((n2 - n1) / (r[5] - r[4]) for r in v), max(n2 / r[5] for r in v),
                    max((n2 - n1) / (r[7] - r[6]) for r in v)) for k, v in rows.items()}
        ray_, loc = best["ray"], best["local"]
        print(f"  best of {args.rounds}: overhead per task ray {ray_[0] * 1e3:.2f} ms, local {loc[0] * 1e3:.2f} ms "
              f"(Ray's extra {1e3 * (ray_[0] - loc[0]):.2f} ms)")
        print(f"  throughput at {w} workers, ray / local: marginal wall clock {ray_[1]:.1f} / {loc[1]:.1f} frames/s = "
              f"{ray_[1] / loc[1]:.3f}; {n2}-frame run {ray_[2] / loc[2]:.3f}; marginal CPU time {ray_[3]:.1f} / "
              f"{loc[3]:.1f} frames per CPU-second = {ray_[3] / loc[3]:.3f}")
        print(f"  shards identical between the executors: {'yes' if shards['ray'] == shards['local'] else 'NO'} "
              f"({len(shards['ray'])} shards); load average {os.getloadavg()[0]:.2f} at the end")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
