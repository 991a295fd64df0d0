"""`EVAL/report.md` and its plots: every evaluated policy side by side in the paper's table layout.

One table per test split (the paper's Tables 1-3: Full / Easy / Hard, each NE, SR, OSR, SPL), one
over every episode, how the episodes ended, the plots (SR and SPL by split and policy; top-down
flight paths over the map footprint for a sample of episodes, every policy's path on each), the
input settings each policy was flown with, what each policy is, and the rules where ours differ
from the benchmark's loop. Paths in the report are relative to EVAL (or as the user gave them):
nothing names this machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from aerialvla.eval.episodes import SPLIT_LABELS, EpisodeSource
from aerialvla.eval.loop import PROGRESS_SAMPLES, STUCK_M, STUCK_STEPS, SUCCESS_M
from aerialvla.formats.inputs import SETTINGS
from aerialvla.formats.traveluav.reader import read_log_ticks
from pipeline.atomic import write_atomic, write_bytes_atomic

PLOTS = "plots"
SAMPLE_PER_SPLIT = 1  # flight-path panels per split
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _fmt(x: Any) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.2f}"


def _table(results: Sequence[Any], pick: Callable[[dict[str, Any]], dict[str, Any]]) -> list[str]:
    """The paper's layout: a row per method, Full / Easy / Hard blocks of NE, SR, OSR, SPL."""
    lines = ["| Method | Full n | NE | SR | OSR | SPL | Easy n | NE | SR | OSR | SPL | Hard n | NE | SR | OSR | SPL |",
             "|---|" + "---:|" * 15]
    for r in results:
        block = pick(r.metrics)
        cells = []
        for part in ("full", "easy", "hard"):
            m = block[part]
            cells += [str(m["n"]), _fmt(m["ne"]), _fmt(m["sr"]), _fmt(m["osr"]), _fmt(m["spl"])]
        lines.append(f"| {r.name} | " + " | ".join(cells) + " |")
    return lines


def _inputs_table(results: Sequence[Any]) -> list[str]:
    """A row per policy: the input settings it was flown with, by curation config key."""
    lines = ["| Method | " + " | ".join(f"`{key}`" for key in SETTINGS) + " |", "|---|" + "---|" * len(SETTINGS)]
    for r in results:
        record = r.inputs.record()
        lines.append(f"| {r.name} | " + " | ".join(str(record[key]) for key in SETTINGS) + " |")
    return lines


def write_report(out: Path, results: Sequence[Any], episodes: Sequence[EpisodeSource], settings: Any) -> Path:
    out = Path(out)
    splits = [s for s in SPLIT_LABELS if any(e.split == s for e in episodes)]
    plots = _plots(out, results, episodes, splits, settings)
    lines = ["# Closed-loop evaluation", ""]
    counts = ", ".join(f"{SPLIT_LABELS[s]} {sum(e.split == s for e in episodes)}" for s in splits)
    easy = sum(e.difficulty == "easy" for e in episodes)
    sim = f"AirSim at {settings.airsim[0]}:{settings.airsim[1]}" if settings.airsim else "the embedded world"
    loop = settings.loop
    lines += [f"{len(episodes)} episodes ({counts}; {easy} easy, {len(episodes) - easy} hard), flown in {sim} through "
              f"the `{settings.client}` client; control `{loop.control}`, seed {settings.seed}, at most "
              f"{loop.max_steps} policy steps; each policy's inputs under Inputs. SR, OSR and SPL in percent, NE in "
              "metres (to the end of the ground-truth path), as the TravelUAV metric script computes them; `n` counts "
              "the scored episodes.", ""]
    for s in splits:
        lines += [f"## {SPLIT_LABELS[s]}", "", *_table(results, lambda m, s=s: m["splits"][s]), ""]
    if len(splits) > 1:
        lines += ["## All episodes", "", *_table(results, lambda m: m["overall"]), ""]
    lines += ["## How the episodes ended", "",
              f"| Method | episodes | landed (success) | landed (> {SUCCESS_M:g} m) | collision | stuck | no progress | step limit | error | unparsable outputs | mean steps | reused |",
              "|---|" + "---:|" * 11]
    for r in results:
        t = r.metrics["terminations"]
        landed_ok = sum(1 for row in r.rows if row["success"])
        steps = [row["steps"] for row in r.rows if row["termination"] != "error"]
        lines.append(f"| {r.name} | {len(r.rows)} | {landed_ok} | {t.get('landed', 0) - landed_ok} | "
                     f"{t.get('collision', 0)} | {t.get('stuck', 0)} | {t.get('no_progress', 0)} | "
                     f"{t.get('step_limit', 0)} | {t.get('error', 0)} | {r.metrics['unparsable_outputs']} | "
                     f"{(sum(steps) / len(steps)) if steps else 0:.1f} | {r.reused} |")
    errors = [(r.name, row) for r in results for row in r.rows if row["termination"] == "error"]
    if errors:
        lines += ["", "Episodes in error (not scored; flown again by the next run):", ""]
        lines += [f"- {name} {row['episode_id']}: {row['errors']}" for name, row in errors]
    lines += ["", "## Plots", ""]
    lines += [f"![{title}]({PLOTS}/{name})" for name, title in plots]
    lines += ["", "## Inputs", "",
              "What each policy was shown, built by the curation's own functions with these settings of its config: "
              "a checkpoint's are those of the runs it was trained on, a baseline's the defaults.", "",
              *_inputs_table(results)]
    lines += ["", "## Policies", ""]
    for r in results:
        desc = ", ".join(f"{k} {v}" for k, v in r.describe.items() if k not in ("name",))
        lines.append(f"- **{r.name}**: {desc}")
    lines += ["", "## Rules", "",
              "- Each step: front + down views -> the curation's mosaic; the hint from the pose and the target and the "
              "curation's prompt with the object description its seed chooses; the policy's text parsed with the "
              "labels' codec in the policy's preset.",
              "- Landing: LAND in the text, or an action within one bin of `00 49 49` on every axis; the episode ends "
              f"at the landing decision. Success: landed within {SUCCESS_M:g} m (3D, inclusive) of the target.",
              f"- Oracle: a logged position strictly within {SUCCESS_M:g} m of the target (the benchmark tests its "
              "commanded waypoints instead). A success counts as oracle.",
              "- Terminations: the step limit; the simulator's own collision flag (the benchmark infers collisions "
              f"from depth images); stuck (< {STUCK_M:g} m horizontal motion over {STUCK_STEPS} steps); no progress (the "
              f"distance to the target not decreasing over {PROGRESS_SAMPLES} consecutive per-step samples, ties included, "
              "as the benchmark).",
              "- Five log samples per step (the benchmark's count), the step's views attached to its last sample "
              "(log 0, 5, 10, ...); only the front and down views the policy saw are saved.",
              "", "## Checking with the benchmark's own script", "",
              "From a TravelUAV checkout (numpy and tqdm suffice), for each policy folder:", "",
              "```sh", f"python utils/metric.py --root_dir {out.as_posix()}/<policy> --analysis_list results "
              "--path_type_list full easy hard", "```", "",
              "It prints the same NE / SR / OSR / SPL as the tables above (its `unseen scene` / `unseen object` "
              "types key on TravelUAV's map names, not on our split files). `ori_info.json` holds absolute paths, "
              "as the benchmark's loop writes them: run the script on the machine that wrote them.", ""]
    path = out / "report.md"
    write_bytes_atomic(path, "\n".join(lines).encode())
    return path


def _plots(out: Path, results: Sequence[Any], episodes: Sequence[EpisodeSource], splits: list[str],
           settings: Any) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[str, str]] = []
    if not results:
        return made
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.8 / len(results)
    for i, r in enumerate(results):
        for ax, key in zip(axes, ("sr", "spl")):
            values = [r.metrics["splits"][s]["full"][key] or 0.0 for s in splits]
            bars = ax.bar([k + i * width for k in range(len(splits))], values, width, label=r.name,
                          color=_COLOURS[i % len(_COLOURS)])
            ax.bar_label(bars, fmt="%.0f", fontsize=7)  # a zero bar is invisible without its label
    for ax, title in zip(axes, ("SR (%)", "SPL (%)")):
        ax.set_xticks([k + 0.4 - width / 2 for k in range(len(splits))], [SPLIT_LABELS[s] for s in splits], fontsize=8)
        ax.set_ylim(0, 108)
        ax.set_title(title)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    made.append(_save(fig, out / PLOTS / "sr_spl_by_split.png", "SR and SPL by split and policy"))
    plt.close(fig)

    sample = [e for s in splits for e in [x for x in episodes if x.split == s][:SAMPLE_PER_SPLIT]]
    if sample:
        fig, axes = plt.subplots(1, len(sample), figsize=(4.6 * len(sample), 4.6), squeeze=False)
        for ax, e in zip(axes[0], sample):
            _paths_panel(ax, e, results, embedded=settings.airsim is None)
        handles, labels = axes[0][0].get_legend_handles_labels()
        labels = [label.split(" (")[0] for label in labels]  # the policy, not this panel's ending
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 8), fontsize=8, frameon=False)
        fig.suptitle(f"v: landed, x: ended otherwise; dotted: {SUCCESS_M:g} m around the target; "
                     "grey: obstacles by height", fontsize=8)
        fig.tight_layout(rect=(0, 0.07, 1, 0.96))
        made.append(_save(fig, out / PLOTS / "flight_paths.png", "Top-down flight paths for a sample of episodes"))
        plt.close(fig)
    return made


def _paths_panel(ax: Any, e: EpisodeSource, results: Sequence[Any], *, embedded: bool) -> None:
    import numpy as np
    from matplotlib.patches import Circle

    gt = np.asarray(e.gt_positions)
    xs, ys = [gt[:, 0]], [gt[:, 1]]
    ax.plot(gt[:, 1], gt[:, 0], color="0.6", lw=1.2, ls="--", label="demonstration")
    for i, r in enumerate(results):
        row = next((x for x in r.rows if x["episode_id"] == e.episode_id), None)
        if row is None or not row.get("folder"):
            continue
        p = np.asarray([t.position for t in read_log_ticks(r.output.results / row["folder"])])
        xs.append(p[:, 0])
        ys.append(p[:, 1])
        colour = _COLOURS[i % len(_COLOURS)]
        ax.plot(p[:, 1], p[:, 0], color=colour, lw=1.2, label=f"{r.name} ({row['termination']})")
        ax.scatter([p[-1, 1]], [p[-1, 0]], color=colour, marker="v" if row["landing"] else "x", s=40, zorder=5)
    lo = np.array([min(a.min() for a in xs), min(a.min() for a in ys)]) - 25.0
    hi = np.array([max(a.max() for a in xs), max(a.max() for a in ys)]) + 25.0
    if embedded:
        _footprint(ax, e, lo, hi)
    ax.scatter([e.start_position[1]], [e.start_position[0]], color="green", marker="o", s=50, zorder=6, label="start")
    ax.scatter([e.target.position[1]], [e.target.position[0]], color="magenta", marker="*", s=140, zorder=6,
               label="target")
    ax.add_patch(Circle((e.target.position[1], e.target.position[0]), SUCCESS_M, fill=False, color="magenta", lw=0.8, ls=":"))
    ax.set_xlim(lo[1], hi[1])
    ax.set_ylim(lo[0], hi[0])
    ax.set_aspect("equal")
    ax.set_title(f"{SPLIT_LABELS[e.split]}: {e.episode_id[:24]}... ({e.difficulty})", fontsize=8)
    ax.set_xlabel("east (m)", fontsize=7)
    ax.set_ylabel("north (m)", fontsize=7)
    ax.tick_params(labelsize=7)


def _footprint(ax: Any, e: EpisodeSource, lo: Any, hi: Any) -> None:
    """The map's obstacles seen from above (east right, north up), shaded by height."""
    from matplotlib.patches import Circle, Rectangle

    from aerialvla.sim.maps import shared_world

    for ob in shared_world(e.map_name).obstacles_2d():
        if ob[0] == "box":
            _, x0, y0, x1, y1, top = ob
            if x1 < lo[0] or x0 > hi[0] or y1 < lo[1] or y0 > hi[1]:
                continue
            ax.add_patch(Rectangle((y0, x0), y1 - y0, x1 - x0, color=_shade(top), lw=0))
        else:
            _, cx, cy, r, top = ob
            if not (lo[0] - r <= cx <= hi[0] + r and lo[1] - r <= cy <= hi[1] + r):
                continue
            ax.add_patch(Circle((cy, cx), r, color=_shade(top), lw=0))


def _shade(top_z: float) -> str:
    return str(max(0.35, 0.85 - min(-top_z, 100.0) / 200.0))


def _save(fig: Any, path: Path, title: str) -> tuple[str, str]:
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None}))
    return path.name, title
