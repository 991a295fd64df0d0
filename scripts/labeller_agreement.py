"""How well the privileged expert labeller agrees with the demonstrations' own labels, on the
demonstrations' states: per train trajectory of a curated run, a fresh `ExpertPolicy` is asked
about every image frame's logged pose in flight order (it re-plans from a pose off its plan), and
its quantized answer is compared with the shard label on the frames the curation kept.

    .venv/bin/python scripts/labeller_agreement.py [--source data/benchmark/train]
        [--run runs/benchmark-train] [--max-trajectories N] [--json OUT]

Per axis: exact-bin and within-1-bin agreement and the mean bin distance, over all compared frames
and by the demonstration's phase (dx bin 0 without LAND: take-off, turns, descent; dx bin > 0:
forward flight; the LAND frames); the majority-class baseline (the most common demonstration bin's
share); and LAND precision / recall of the expert's LAND against the demonstrations' LAND frames.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aerialvla.eval.episodes import select_episodes  # noqa: E402
from aerialvla.eval.expert import ExpertPolicy  # noqa: E402
from aerialvla.eval.loop import LoopSettings, policy_episode  # noqa: E402
from aerialvla.formats.traveluav.layout import IMAGE_EVERY  # noqa: E402
from aerialvla.kernel.actions import AXES, N_BINS, preset, quantize, zero_bins  # noqa: E402
from aerialvla.sim.planner import NoPathError  # noqa: E402

PRESET = "paper"
COLUMNS = ["traj_id", "frame", "bin_dx", "bin_dz", "bin_dpsi", "land", "split"]


@dataclass
class Comparison:
    """Per compared frame (in traj_id, frame order): its trajectory and tick, the demonstration's
    label and the expert's (the zero bins where it says LAND)."""

    traj_id: list[str] = field(default_factory=list)
    frame: list[int] = field(default_factory=list)
    demo_bins: list[tuple[int, int, int]] = field(default_factory=list)
    demo_land: list[bool] = field(default_factory=list)
    expert_bins: list[tuple[int, int, int]] = field(default_factory=list)
    expert_land: list[bool] = field(default_factory=list)
    trajectories: int = 0  # walked to the end
    no_path: list[str] = field(default_factory=list)  # the expert found no plan from the start
    not_in_source: list[str] = field(default_factory=list)  # a train trajectory of the run the source lacks
    unmatched_frames: int = 0  # shard frames with no image tick in the source's log (never compared)
    asked: int = 0  # expert labels asked for (every image tick, kept by the curation or not)
    # per trajectory with both: image steps from the expert's first LAND to the demonstration's
    land_lead: list[int] = field(default_factory=list)
    never_land: list[str] = field(default_factory=list)  # trajectories the expert never says LAND on


def train_rows(run: Path) -> dict[str, dict[int, tuple[tuple[int, int, int], bool]]]:
    """traj_id -> frame -> (bins, land) of the run's train split (images are never read)."""
    files = sorted((run / "shards" / "parquet").glob("**/*.parquet"))
    if not files:
        raise SystemExit(f"error: no Parquet shards under {run / 'shards' / 'parquet'}")
    out: dict[str, dict[int, tuple[tuple[int, int, int], bool]]] = {}
    for f in files:
        t = pq.read_table(f, columns=COLUMNS).to_pydict()
        for traj, frame, bx, bz, bp, land, split in zip(*(t[c] for c in COLUMNS)):
            if split == "train":
                out.setdefault(traj, {})[int(frame)] = ((int(bx), int(bz), int(bp)), bool(land))
    return out


def compare(source: Path, run: Path, *, max_trajectories: int | None = None) -> Comparison:
    rows = train_rows(run)
    episodes = {e.episode_id: e for e in select_episodes(source, splits=["train"])}
    space, settings = preset(PRESET), LoopSettings(preset=PRESET)
    c = Comparison()
    for traj_id in sorted(rows)[:max_trajectories]:
        demo = rows[traj_id]
        ep = episodes.get(traj_id)
        if ep is None:
            c.not_in_source.append(traj_id)
            continue
        pose = dict(zip(ep.gt_ticks, zip(ep.gt_positions, ep.gt_orientations)))
        c.unmatched_frames += len(set(demo) - set(ep.image_ticks))
        expert = ExpertPolicy(preset=PRESET)
        expert.reset(policy_episode(ep, settings, 0, privileged=True))
        compared: list[tuple[int, tuple[int, int, int], bool]] = []
        first_land: int | None = None
        try:
            # every image tick, kept or not: the expert's plan follows each pose it is asked about
            for tick in ep.image_ticks:
                values, land = expert.label(*pose[tick])
                if land and first_land is None:
                    first_land = tick
                if tick in demo:
                    bins = zero_bins(space) if land else tuple(int(b) for b in quantize(list(values), space)[0])
                    compared.append((tick, bins, bool(land)))  # type: ignore[arg-type]
        except NoPathError:  # only the first label plans from scratch: nothing of this trajectory counts
            c.no_path.append(traj_id)
            continue
        c.asked += len(ep.image_ticks)
        for tick, bins, land in compared:
            c.traj_id.append(traj_id)
            c.frame.append(tick)
            c.demo_bins.append(demo[tick][0])
            c.demo_land.append(demo[tick][1])
            c.expert_bins.append(bins)
            c.expert_land.append(land)
        c.trajectories += 1
        demo_land = [t for t, (_, land) in demo.items() if land]
        if first_land is None:
            c.never_land.append(traj_id)
        elif demo_land:
            c.land_lead.append((min(demo_land) - first_land) // IMAGE_EVERY)
    return c


def _axis_figures(demo: np.ndarray, expert: np.ndarray) -> dict[str, Any]:
    """Per axis exact / within-1 agreement and mean |bin difference|; dpsi's distance goes round the
    circle (bins 0 and 98 are both a half turn: the expert answers whole heading errors, up to +-pi)."""
    if len(demo) == 0:
        return {"frames": 0}
    d = np.abs(demo - expert)
    d[:, 2] = np.minimum(d[:, 2], N_BINS - 1 - d[:, 2])
    out: dict[str, Any] = {"frames": len(demo)}
    for i, a in enumerate(AXES):
        out[a] = {"exact": float((d[:, i] == 0).mean()), "within1": float((d[:, i] <= 1).mean()),
                  "mean_bin_error": float(d[:, i].mean())}
    return out


def figures(c: Comparison) -> dict[str, Any]:
    demo = np.array(c.demo_bins, dtype=int).reshape(-1, 3)
    expert = np.array(c.expert_bins, dtype=int).reshape(-1, 3)
    dl, el = np.array(c.demo_land, dtype=bool), np.array(c.expert_land, dtype=bool)
    phases = {"all": np.ones(len(dl), bool), "demo dx bin 0 (no LAND)": (demo[:, 0] == 0) & ~dl,
              "demo dx bin > 0": demo[:, 0] > 0, "demo LAND": dl}
    majority: dict[str, Any] = {a: None for a in AXES}
    if len(demo):
        for i, a in enumerate(AXES):
            values, counts = np.unique(demo[:, i], return_counts=True)
            majority[a] = {"bin": int(values[counts.argmax()]), "share": float(counts.max() / len(demo))}
    tp = int((dl & el).sum())
    return {
        "preset": PRESET, "trajectories": c.trajectories, "no_path": c.no_path, "not_in_source": c.not_in_source,
        "frames_compared": len(dl), "labels_asked": c.asked, "unmatched_frames": c.unmatched_frames,
        "phases": {name: _axis_figures(demo[m], expert[m]) for name, m in phases.items()},
        "majority_baseline": majority,
        "land": {"demo": int(dl.sum()), "expert": int(el.sum()), "both": tp,
                 "precision": tp / int(el.sum()) if el.any() else None,
                 "recall": tp / int(dl.sum()) if dl.any() else None,
                 "lead_steps": sorted(c.land_lead), "never": c.never_land},
    }


def print_table(f: dict[str, Any]) -> None:
    print(f"expert labeller vs demonstrations ({f['preset']} preset): {f['trajectories']} trajectories, "
          f"{f['frames_compared']} frames compared of {f['labels_asked']} labels asked; "
          f"no path {len(f['no_path'])}, not in source {len(f['not_in_source'])}, "
          f"unmatched frames {f['unmatched_frames']}")
    head = "".join(f"{a + ' exact':>11}{'±1':>7}{'|Δ|':>6}" for a in AXES)
    print(f"  {'frames':<24}{'n':>6}{head}")
    for name, p in f["phases"].items():
        cells = "".join(f"{p[a]['exact']:>11.1%}{p[a]['within1']:>7.1%}{p[a]['mean_bin_error']:>6.1f}" for a in AXES) \
            if p["frames"] else ""
        print(f"  {name:<24}{p['frames']:>6}{cells}")
    m = f["majority_baseline"]
    if m["dx"] is not None:
        print(f"  {'majority baseline':<24}{'':>6}" + "".join(
            f"{m[a]['share']:>11.1%}{'(bin ' + format(m[a]['bin'], '02d') + ')':>13}" for a in AXES))
    land = f["land"]

    def frac(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.3f}"
    print(f"  LAND: demonstrations {land['demo']}, expert {land['expert']}, both {land['both']}: "
          f"precision {frac(land['precision'])}, recall {frac(land['recall'])}")
    if land["lead_steps"]:
        lead = land["lead_steps"]
        print(f"  expert's first LAND, image steps before the demonstration's: min {lead[0]}, "
              f"median {float(np.median(lead)):g}, max {lead[-1]}; never says LAND on {len(land['never'])}")
    if land["never"]:
        print(f"  the expert never says LAND on: {', '.join(land['never'])}")
    if f["no_path"]:
        print(f"  no path from the start: {', '.join(f['no_path'])}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", type=Path, default=ROOT / "data/benchmark/train",
                    help="the TravelUAV-layout recording (with split files) the run was curated from")
    ap.add_argument("--run", type=Path, default=ROOT / "runs/benchmark-train", help="its curated run folder")
    ap.add_argument("--max-trajectories", type=int, default=None, help="the first N train trajectories (default all)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    f = figures(compare(args.source, args.run, max_trajectories=args.max_trajectories))
    f["wall_s"] = round(time.perf_counter() - t0, 2)
    print_table(f)
    print(f"  wall time {f['wall_s']:.1f} s")
    if args.json is not None:
        args.json.write_text(json.dumps(f, indent=2) + "\n")
    return f


if __name__ == "__main__":
    main()
