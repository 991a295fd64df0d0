"""Fly seeded expert episodes over every map style and report what the recordings hold.

    .venv/bin/python scripts/expert_report.py [--out DIR] [--episodes 10] [--seed 1] [--workers 2]

`--episodes` is per map (default 10 on the three default maps: 30 episodes). The recording is
made with `simulate` (full episode profile: starts 60-300 m from the target), then every written
trajectory is read back from disk and judged with the curation's own functions
(`aerialvla.kernel.hints.bearing_deg`, `aerialvla.kernel.geofilter.decide` with the paper's thresholds; yaw rate
from the logged IMU, as the ingest stage takes it). Prints the landing error and path length
distributions, the success rate over all attempts, and the share of image frames that are
geometry-filter candidates, drops and kept evasions, per map style.
"""

from __future__ import annotations

import argparse
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from aerialvla.formats.traveluav.layout import CAMERAS, LOG_DIR, depth_dir
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.formats.traveluav.reader import list_ticks, parse_log_record, read_json, read_mark_target
from aerialvla.kernel.geofilter import FilterParams, decide
from aerialvla.kernel.hints import bearing_deg
from aerialvla.sim.maps import DEFAULT_MAPS, style_of
from aerialvla.sim.simulate import EpisodeProfile, simulate

EASY_MAX_M = 250.0


def analyse(traj_dir: Path, params: FilterParams) -> dict:
    _, target = read_mark_target(traj_dir)
    logs = list_ticks(traj_dir / LOG_DIR, ".json")
    ticks = {t: parse_log_record(t, read_json(paths[0])) for t, paths in sorted(logs.items())}
    pos = np.array([ticks[t].position for t in sorted(ticks)])
    counts = {"frames": 0, "candidates": 0, "drops": 0, "evasions": 0}
    for t in sorted(list_ticks(traj_dir / CAMERAS[0], ".png")):
        rec = ticks[t]

        def side_depth(side: str, t: int = t) -> np.ndarray:
            data = (traj_dir / depth_dir(f"{side}camera") / f"{t:06d}.png").read_bytes()
            return decode_png(data, grayscale=True)

        yaw_rate = rec.imu_angular_velocity[2] if rec.imu_angular_velocity is not None else None
        d = decide(bearing_deg(rec.position, rec.orientation, target), yaw_rate, side_depth, params)
        counts["frames"] += 1
        counts["candidates"] += d.candidate
        counts["drops"] += d.drop
        counts["evasions"] += d.evasion
    return {**counts, "landing_error": float(np.linalg.norm(pos[-1] - np.asarray(target))),
            "path_length": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())}


def quantiles(values: list[float]) -> str:
    v = np.asarray(values)
    q = np.percentile(v, [0, 10, 50, 90, 100])
    return "min {:.1f}  p10 {:.1f}  median {:.1f}  p90 {:.1f}  max {:.1f}".format(*q)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="recording folder (default: a temporary one)")
    ap.add_argument("--maps", nargs="+", default=list(DEFAULT_MAPS))
    ap.add_argument("--episodes", type=int, default=10, help="per map")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        report = simulate(out, args.maps, args.episodes, args.seed, args.workers, profile=EpisodeProfile())
        params = FilterParams()
        rows = [(style_of(traj.split("/")[0]), analyse(out / traj, params))
                for split in ("train", "test_seen", "test_unseen_object", "test_unseen_map")
                for traj, _ in report.splits[split]]
    attempts = len(report.written) + len(report.failures)
    print(f"episodes: {len(rows)} written of {report.requested} requested over {', '.join(args.maps)} "
          f"(seed {args.seed}); simulate wall time {report.wall_s:.0f} s")
    print(f"attempts: {attempts}, successful (landed <= 20 m, no collision) {len(report.written)} "
          f"= {100 * len(report.written) / max(attempts, 1):.1f}%")
    for f in report.failures:
        print(f"  failed {f.map_name}#{f.index} attempt {f.attempt}: {f.reason}")
    errs = [r["landing_error"] for _, r in rows]
    lengths = [r["path_length"] for _, r in rows]
    print(f"landing error (m):  {quantiles(errs)};  within 20 m: {sum(e <= 20 for e in errs)}/{len(errs)}")
    print(f"path length (m):    {quantiles(lengths)};  easy (<= {EASY_MAX_M:.0f} m) {sum(x <= EASY_MAX_M for x in lengths)}, "
          f"hard {sum(x > EASY_MAX_M for x in lengths)}")
    by_style: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for style, r in rows:
        for k in ("frames", "candidates", "drops", "evasions"):
            by_style[style][k] += r[k]
            by_style["all"][k] += r[k]
    print(f"geometry filter (|bearing| > {params.bearing_threshold_deg:g} deg, |yaw rate| <= "
          f"{params.yaw_rate_eps_rad_s} rad/s; side-view min depth > {params.depth_threshold_m:g} m drops):")
    print(f"  {'style':<6} {'frames':>7} {'candidates':>16} {'drops':>16} {'evasions':>16}")
    for style in [*sorted(k for k in by_style if k != "all"), "all"]:
        c = by_style[style]
        cells = [f"{c[k]:>6} ({100 * c[k] / max(c['frames'], 1):5.1f}%)" for k in ("candidates", "drops", "evasions")]
        print(f"  {style:<6} {c['frames']:>7} " + " ".join(f"{x:>16}" for x in cells))


if __name__ == "__main__":
    main()
