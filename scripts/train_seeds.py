"""Closed-loop SR over training seeds: one training run is no measurement (float kernels and the
seed move SR by several points), so train the same recipe on the same runs with each seed, fly
every checkpoint on the same evaluation set (and the hint baseline beside them) and print SR per
seed, per split, and the mean. Prints figures and writes OUT/seeds.json; asserts nothing.

    .venv/bin/python scripts/train_seeds.py --run runs/benchmark-train --run runs/dagger-round0 \\
        --seeds 0 1 2 --out runs/seeds

The trainings share one feature cache (OUT/features, or --feature-cache), so the frozen tower runs
once per frame.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aerialvla.eval.evaluate import EvalOptions, evaluate  # noqa: E402
from aerialvla.sim.simulate import evaluation_recording  # noqa: E402
from aerialvla.vla.training import train  # noqa: E402
from aerialvla.vla.training_config import load_config_file, resolve  # noqa: E402

SPLITS = ("test_seen", "test_unseen_object", "test_unseen_map")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", type=Path, required=True, help="a curated run (repeat)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=Path("runs/seeds"))
    ap.add_argument("--config", type=Path, help="training config overrides (TOML/JSON)")
    ap.add_argument("--decode", nargs="+", default=[None], help="decoding rules to fly each checkpoint with "
                    "(default: the checkpoint's own)")
    ap.add_argument("--source", type=Path, default=Path("data/benchmark/eval"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--feature-cache", type=Path, help="a feature cache to share with other trainings "
                    "(default: OUT/features)")
    args = ap.parse_args()
    overrides = load_config_file(args.config) if args.config else {}
    if args.source == Path("data/benchmark/eval"):
        evaluation_recording(args.source, progress=False, workers=args.workers)
    rows = []
    for seed in args.seeds:
        cfg = resolve({**overrides, "seed": seed, "workers": args.workers,
                       "feature_cache": str(args.feature_cache or args.out / "features")})
        t0 = time.monotonic()
        out = args.out / f"seed{seed}"
        train(cfg, args.run, out, resume=True, force=False, progress=False, log=None)
        train_s = time.monotonic() - t0
        for rule in args.decode:
            results = evaluate(EvalOptions(policies=[str(out / "checkpoint"), "hint"], source=args.source,
                                           out=args.out / f"eval-{rule or 'own'}", workers=args.workers,
                                           progress=False, decode=rule))
            for r in results:
                m = r.metrics["overall"]
                ends: dict[str, int] = {}
                for row in r.rows:
                    ends[row["termination"]] = ends.get(row["termination"], 0) + 1
                rows.append({"seed": seed, "decode": rule or r.describe.get("decode", "-"), "policy": r.name,
                             "sr": m["full"]["sr"], "spl": m["full"]["spl"],
                             **{s: r.metrics["splits"][s]["full"]["sr"] for s in SPLITS if s in r.metrics["splits"]},
                             "ends": ends, "train_s": round(train_s, 1)})
                print(json.dumps(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "seeds.json").write_text(json.dumps(rows, indent=1) + "\n")
    print(f"\n{'seed':>4} {'decode':>7} {'policy':>18} {'SR':>6} {'seen':>6} {'u.obj':>6} {'u.map':>6}  ends")
    for r in rows:
        print(f"{r['seed']:>4} {r['decode']:>7} {r['policy']:>18} {r['sr']:6.2f} "
              + " ".join(f"{r.get(s, float('nan')):6.2f}" for s in SPLITS) + f"  {r['ends']}")
    for rule in {r["decode"] for r in rows if r["policy"] != "hint"}:
        srs = [r["sr"] for r in rows if r["decode"] == rule and r["policy"] != "hint"]
        print(f"mean SR ({rule}, {len(srs)} seeds): {statistics.mean(srs):.2f}"
              + (f" (sd {statistics.stdev(srs):.2f})" if len(srs) > 1 else ""))


if __name__ == "__main__":
    main()
