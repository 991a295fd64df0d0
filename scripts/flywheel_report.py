"""What the flywheel did, from its own files: per training (its runs, frames, closed-loop SR per
split and terminations, from an evaluation folder that flew its checkpoint) and per DAgger round
(labelled states, the expert's share, the on-policy agreement of the policy's bins with the
expert's labels at the states it flew, terminations). Writes OUT (markdown) and OUT's plot of SR
against training frames; asserts nothing.

    .venv/bin/python scripts/flywheel_report.py --train runs/train-round0=runs/eval-round0 \\
        --train runs/train=runs/eval --round data/dagger/round0 --round data/dagger/round1 --out runs/flywheel.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SPLITS = ("test_seen", "test_unseen_object", "test_unseen_map")
AXES = ("dx", "dz", "dpsi")


def _metrics(eval_dir: Path, train_dir: Path) -> tuple[dict | None, str | None]:
    """(metrics, decoding rule) of the policy folder in `eval_dir` that flew `train_dir`'s checkpoint."""
    for doc_path in sorted(eval_dir.glob("*/eval.json")):
        policy = json.loads(doc_path.read_text())["config"]["policy"]
        if Path(str(policy.get("checkpoint", ""))).resolve() == (train_dir / "checkpoint").resolve():
            return json.loads((doc_path.parent / "metrics.json").read_text()), policy.get("decode")
    return None, None


def training_rows(pairs: list[tuple[Path, Path]]) -> list[dict]:
    rows = []
    for t, eval_dir in pairs:
        meta = json.loads((t / "checkpoint" / "aerialvla.json").read_text())
        m, decode = _metrics(eval_dir, t)
        cfg = meta.get("training_config") or {}
        rows.append({"training": str(t), "eval": str(eval_dir), "runs": list(meta.get("runs", {})),
                     "weights": cfg.get("run_weights") or [1.0] * len(meta.get("runs", {})),
                     "train_frames": meta["frames"]["train"], "steps": meta.get("steps"),
                     "decode": decode or cfg.get("decode"),
                     "sr": m and m["overall"]["full"]["sr"], "spl": m and m["overall"]["full"]["spl"],
                     "splits": m and {s: m["splits"][s]["full"]["sr"] for s in SPLITS if s in m["splits"]},
                     "terminations": m and m.get("terminations")})
    return rows


def round_rows(rounds: list[Path]) -> list[dict]:
    rows = []
    for r in rounds:
        doc = json.loads((r / "round.json").read_text())
        eps = doc["episodes"]
        agree = {k: sum(e["agreement"].get(k, 0) for e in eps) for k in
                 ["policy_steps"] + [f"{a}_{w}" for a in AXES for w in ("exact", "within1")]}
        ends: dict[str, int] = {}
        for e in eps:
            ends[e["termination"]] = ends.get(e["termination"], 0) + 1
        rows.append({"round": doc["identity"]["round"], "beta": doc["identity"]["beta"], "folder": str(r),
                     "episodes": len(eps), "states": sum(e["steps"] for e in eps),
                     "expert_states": sum(e["expert_steps"] for e in eps), "agreement": agree, "terminations": ends})
    return rows


def _pct(n: int, d: int) -> str:
    return f"{100 * n / d:.1f}%" if d else "-"


def render(trains: list[dict], rounds: list[dict]) -> str:
    out = ["# Flywheel report", "", "## Trainings and their closed-loop success", "",
           "| training | runs | training frames | steps | decode | SR | SPL | " + " | ".join(SPLITS)
           + " | terminations |", "|---|---|---:|---:|---|---:|---:|" + "---:|" * len(SPLITS) + "---|"]
    for t in trains:
        sr = "-" if t["sr"] is None else f"{t['sr']:.2f}"
        spl = "-" if t["spl"] is None else f"{t['spl']:.2f}"
        splits = " | ".join("-" if not t["splits"] or s not in t["splits"] else f"{t['splits'][s]:.2f}" for s in SPLITS)
        runs = ", ".join(f"`{r}` x{w:g}" for r, w in zip(t["runs"], t["weights"]))
        out.append(f"| `{t['training']}` | {runs} | {t['train_frames']} | {t['steps']} "
                   f"| {t['decode']} | {sr} | {spl} | {splits} | {t['terminations'] or '-'} |")
    out += ["", "## DAgger rounds", "",
            "On-policy agreement: at the states the policy flew, its bins against the expert's label for the same "
            "state (exact, and within one bin).", "",
            "| round | beta | episodes | labelled states | flown by the expert | policy steps | "
            + " | ".join(f"{a} exact / ±1" for a in AXES) + " | terminations |",
            "|---:|---:|---:|---:|---:|---:|" + "---|" * len(AXES) + "---|"]
    for r in rounds:
        a = r["agreement"]
        n = a["policy_steps"]
        axes = " | ".join(f"{_pct(a[f'{x}_exact'], n)} / {_pct(a[f'{x}_within1'], n)}" for x in AXES)
        out.append(f"| {r['round']} | {r['beta']} | {r['episodes']} | {r['states']} | {r['expert_states']} | {n} | "
                   f"{axes} | {r['terminations']} |")
    return "\n".join(out) + "\n"


def plot(trains: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [(t["train_frames"], t["sr"], Path(t["training"]).name) for t in trains if t["sr"] is not None]
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-")
    for x, y, name in pts:
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("training frames")
    ax.set_ylabel("closed-loop SR (%)")
    ax.set_title("SR against training frames")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", action="append", default=[], metavar="TRAINING=EVAL",
                    help="a training folder and the evaluation folder that flew its checkpoint (repeat)")
    ap.add_argument("--round", type=Path, action="append", default=[], help="a DAgger round folder (repeat)")
    ap.add_argument("--out", type=Path, default=Path("runs/flywheel.md"))
    args = ap.parse_args()
    pairs = [tuple(Path(p) for p in t.split("=", 1)) for t in args.train]
    trains, rounds = training_rows(pairs), round_rows(args.round)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(trains, rounds))
    if trains:
        plot(trains, args.out.with_suffix(".png"))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
