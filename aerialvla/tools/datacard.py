"""The data card of a curation run: a Hugging Face dataset card with the Datasheets for Datasets
sections and an audit ("Curation") section, generated from RUN/manifest.json, RUN/ledger.parquet
and RUN/trajectories.parquet only, so that anyone holding the run folder can regenerate it.

Deterministic: the same run gives byte-identical README.md and PNGs (no clock, no host name,
sorted groupings, matplotlib without pyplot's global state and without PNG software metadata).
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.style
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from aerialvla.formats.curation_config import check_dataset_name, config_image_step_s
from aerialvla.formats.hf_features import card_features_yaml
from aerialvla.formats.run_manifest import RunManifest, read_run_table
from aerialvla.formats.shard_row import COLUMNS, Column
from aerialvla.formats.shard_schema import arrow_schema
from aerialvla.kernel.actions import AXES, N_BINS, preset
from aerialvla.kernel.geofilter import FilterParams
from aerialvla.kernel.hints import HINTS
from pipeline.atomic import write_bytes_atomic
from pipeline.run_pipeline import LEDGER_FILE

PLOT_DIR = "plots"
# Hugging Face's size_categories buckets, by upper bound (exclusive).
_SIZE_BUCKETS = (
    (1_000, "n<1K"),
    (10_000, "1K<n<10K"),
    (100_000, "10K<n<100K"),
    (1_000_000, "100K<n<1M"),
    (10_000_000, "1M<n<10M"),
    (100_000_000, "10M<n<100M"),
    (1_000_000_000, "100M<n<1B"),
)
_COLOURS = {"passed": "#2ca02c", "quarantined": "#7f7f7f", "evasion": "#ff7f0e", "dropped": "#d62728"}


@dataclass(frozen=True)
class _Run:
    manifest: RunManifest
    ledger: pl.DataFrame
    trajectories: pl.DataFrame


def size_category(n: int) -> str:
    for bound, name in _SIZE_BUCKETS:
        if n < bound:
            return name
    return "n>1B"


def card_folder(card_dir: Path, name: object) -> Path:
    """CARD_DIR/NAME, where a dataset's card is copied: NAME (a config's or a run manifest's
    dataset name) must be one folder name, so the card stays inside CARD_DIR."""
    return Path(card_dir) / check_dataset_name(name)


def write_data_card(run_dir: Path, card_dir: Path) -> Path:
    """Write card_dir/README.md and card_dir/plots/*.png for the run in run_dir; returns the README path."""
    run_dir, card_dir = Path(run_dir), Path(card_dir)
    run = _Run(
        manifest=RunManifest.load(run_dir),
        ledger=read_run_table(run_dir, LEDGER_FILE),
        trajectories=read_run_table(run_dir, "trajectories.parquet"),  # stages.ingest's TRAJECTORIES_FILE
    )
    plots = {
        "hints.png": _plot_hints(run),
        "bins.png": _plot_bins(run),
        "funnel.png": _plot_funnel(run),
        "geofilter.png": _plot_geofilter(run),
    }
    for name, data in plots.items():
        write_bytes_atomic(card_dir / PLOT_DIR / name, data)
    readme = card_dir / "README.md"
    write_bytes_atomic(readme, _render_card(run).encode())
    return readme


# ---------------------------------------------------------------- numbers from the ledger

def _geofilter_numbers(run: _Run) -> dict[str, Any]:
    led = run.ledger
    n_in = led.height
    dropped = led.filter((pl.col("stage") == "geofilter") & (pl.col("status") == "dropped")).height
    candidates = led.filter(pl.col("candidate").fill_null(False)).height
    evasions = led.filter(pl.col("evasion").fill_null(False)).height
    evasions_kept = led.filter(pl.col("evasion").fill_null(False) & (pl.col("status") == "kept")).height
    return {
        "in": n_in,
        "candidates": candidates,
        "dropped": dropped,
        "evasions": evasions,
        "evasions_kept": evasions_kept,
        "drop_percent": 100.0 * dropped / n_in if n_in else 0.0,
    }


def _fate_table(led: pl.DataFrame) -> list[tuple[str, str, str, int]]:
    """(status, stage, reason, count) for every frame not kept, sorted."""
    rows = (
        led.filter(pl.col("status") != "kept")
        .group_by("status", "stage", "reason")
        .len()
        .sort("status", "stage", "reason", nulls_last=True)
    )
    return [(r["status"], r["stage"], r["reason"] or "", int(r["len"])) for r in rows.iter_rows(named=True)]


def _contributing(run: _Run) -> pl.DataFrame:
    """Trajectories with at least one kept frame, joined to their trajectory record."""
    kept_ids = run.ledger.filter(pl.col("status") == "kept").select("traj_id").unique()
    return run.trajectories.join(kept_ids, on="traj_id", how="semi")


def _eps_justification(run: _Run) -> tuple[float, str]:
    """The effective epsilon and why: the config's own value, or the derived default. A resolved
    config fills a derived value in and says so in `yaw_rate_eps_source`."""
    m = run.manifest
    eps = m.geofilter.yaw_rate_eps_rad_s
    if m.config["geofilter"].get("yaw_rate_eps_source") == "config":
        return eps, f"set in the config (`geofilter.yaw_rate_eps_rad_s = {m.config['geofilter']['yaw_rate_eps_rad_s']}`)"
    lo, hi = m.config.get("binning", {}).get("dpsi") or preset(m.preset).dpsi
    width = (hi - lo) / (N_BINS - 1)
    step = config_image_step_s(m.config)
    return eps, (
        f'derived, "one yaw bin per image step": yaw bin width / image step = ({hi:.6f} - ({lo:.6f})) rad / '
        f"{N_BINS - 1} / {step:g} s = {width:.6f} rad / {step:g} s = {width / step:.6f} rad/s "
        f"(preset `{m.preset}`; image step = 5 log periods of {m.config['ingest']['log_period_s']:g} s). A label "
        "whose yaw changes by less than one bin over its image step is below what the label can resolve, so "
        "such flight counts as straight"
    )


def _hint_counts(run: _Run) -> tuple[list[str], dict[str, int], dict[str, int]]:
    """(hints in the paper's table order, then others sorted; manifest counts; kept-frame counts from the ledger)."""
    kept = run.ledger.filter((pl.col("status") == "kept") & pl.col("hint").is_not_null()).group_by("hint").len()
    kept_hints = {r["hint"]: int(r["len"]) for r in kept.iter_rows(named=True)}
    after_hints = dict(run.manifest.hints)
    seen = set(after_hints) | set(kept_hints)
    order = [h for h in HINTS if h in seen] + sorted(h for h in seen if h not in HINTS)
    return order, after_hints, kept_hints


def _checks(run: _Run) -> list[tuple[str, str, str, bool]]:
    """(what, manifest value, ledger/recomputed value, agrees): the card says where the run's own records disagree."""
    m, led = run.manifest, run.ledger
    totals, geo = m.totals, _geofilter_numbers(run)
    status = {s: led.filter(pl.col("status") == s).height for s in ("kept", "dropped", "quarantined")}
    kept = led.filter(pl.col("status") == "kept")
    out: list[tuple[str, Any, Any]] = [
        ("input frames", totals.received, led.height),
        ("kept frames", totals.kept, status["kept"]),
        ("dropped frames", totals.dropped, status["dropped"]),
        ("quarantined frames", totals.quarantined, status["quarantined"]),
        ("trajectories", m.trajectories.found, run.trajectories.height),
        ("geofilter candidates", m.geofilter.candidates, geo["candidates"]),
        ("geofilter drops", m.geofilter.dropped, geo["dropped"]),
        ("geofilter evasions", m.geofilter.evasions, geo["evasions"]),
        ("geofilter drop % of input", f"{m.geofilter.drop_percent_of_input:.2f}", f"{geo['drop_percent']:.2f}"),
        ("LAND labels", m.land_count, led.filter(pl.col("terminal").fill_null(False) & (pl.col("status") == "kept")).height),
    ]
    out += [(f"{ax} bin histogram total", sum(m.bins[ax]), status["kept"]) for ax in AXES]
    for fmt in sorted({s.format for s in m.shards}):
        rows = sum(s.rows for s in m.shard_records(fmt))
        out.append((f"{fmt} shard rows", rows, status["kept"]))
    per_shard = {r["shard"]: int(r["len"]) for r in kept.group_by("shard").len().iter_rows(named=True)}
    for s in m.shard_records("parquet"):
        out.append((f"rows of `{s.path}`", s.rows, per_shard.get(s.path, 0)))
    return [(what, str(a), str(b), str(a) == str(b)) for what, a, b in out]


# ---------------------------------------------------------------- markdown

def _fmt_map(d: Mapping[str, int]) -> str:
    return ", ".join(f"{k or '(empty)'} {v}" for k, v in sorted(d.items()))


def _pct(n: int, d: int) -> str:
    return f"{100.0 * n / d:.2f}%" if d else "n/a"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _yaml_list(key: str, values: Sequence[str], indent: str = "") -> list[str]:
    return [f"{indent}{key}:"] + [f"{indent}- {json.dumps(v)}" for v in values]


def _front_matter(run: _Run) -> str:
    m = run.manifest
    ds = m.dataset
    lines = [
        "---",
        f"license: {json.dumps(ds.license)}",
        f"pretty_name: {json.dumps(_title(m))}",
        *_yaml_list("source_datasets", [ds.name]),
        *_yaml_list("task_categories", ["robotics"]),
        *_yaml_list("tags", ["aerialvla", "uav", "drone", "vision-language-navigation", "vla", "airsim",
                             f"preset-{m.preset}"]),
        *_yaml_list("size_categories", [size_category(m.totals.kept)]),
        "configs:",
        "- config_name: \"default\"",
        "  data_files:",
    ]
    for split in _splits(m):
        lines.append(f"  - split: {json.dumps(split)}")
        lines += _yaml_list("path", _shard_paths(m, split, "parquet"), indent="    ")
    # the shards' columns as `datasets` features, so that load_dataset(RUN) decodes `image` as an Image
    lines += ["dataset_info:", '  config_name: "default"', "  features:", *shard_features_yaml(indent="  ")]
    lines.append("---")
    return "\n".join(lines)


def shard_features_yaml(columns: Sequence[Column] = COLUMNS, indent: str = "") -> list[str]:
    """The shards' columns as `datasets` features, the JPEG column as an Image."""
    return card_features_yaml(arrow_schema(columns), image_columns={c.name for c in columns if c.image}, indent=indent)


def shard_fields(columns: Sequence[Column] = COLUMNS) -> list[tuple[str, str, str]]:
    """The card's table of a shard row's fields: name, Arrow type, meaning."""
    return [(f"`{c.name}`", f"`{c.arrow}`", c.meaning) for c in columns]


def _title(m: RunManifest) -> str:
    return f"{m.dataset.name} curated for AerialVLA (preset {m.preset})"


def _splits(m: RunManifest) -> list[str]:
    """Splits holding parquet shards, in the manifest's own split order (then any others, sorted)."""
    with_shards = {s.split for s in m.shard_records("parquet")}
    ordered = [s for s in m.splits if s in with_shards]
    return ordered + sorted(with_shards - set(ordered))


def _shard_paths(m: RunManifest, split: str, fmt: str) -> list[str]:
    return [s.path for s in m.shard_records(fmt, split)]


def _render_card(run: _Run) -> str:
    """The README.md text (front matter + sections); pure function of the run's three files."""
    m = run.manifest
    totals, geo = m.totals, _geofilter_numbers(run)
    contributing = _contributing(run)
    kept = totals.kept
    ds = m.dataset
    size = int(m.config["mosaic"]["size"])
    parts = [_front_matter(run), f"# {_title(m)}", (
        f"{kept} training frames from {contributing.height} trajectories of `{ds.name}`, curated by "
        f"{m.toolkit_name} {m.toolkit_version} (code `{m.code_fingerprint}`, config hash "
        f"`{m.config_hash}`). Each frame pairs a {size}x{size} front-over-down mosaic and a prompt (fuzzy directional "
        "hint + object description) with the expert's next action as three 2-digit bins (plus LAND on terminal "
        "frames). This card is generated from the run folder; do not edit it by hand."
    )]

    parts.append("## Motivation\n\n" + (
        "Vision-language-action training data for UAV object-goal navigation as described by the AerialVLA paper: "
        "a drone told only a fuzzy direction (\"forward-right\") and a description of the target must fly to it "
        "and land. The source demonstrations are human-piloted (or simulator-recorded) flights in the TravelUAV "
        "layout; this derivative turns them into per-frame (image, prompt, action) samples, and removes frames "
        "whose expert action contradicts the hint (the geometry-consistent filter) so the model does not learn "
        f"to ignore it. Preset `{m.preset}` selects between the paper's specification (`paper`) and the "
        "released code's behaviour (`aerovla`) where the two differ."
    ))

    parts.append("## Composition\n\n" + _composition(run, contributing))

    parts.append("## Collection process\n\n" + (
        f"The source is `{ds.name}` read from `{ds.source}` (TravelUAV layout: per trajectory a 10 Hz log "
        "of NED poses, RGB and uint8 depth images of five cameras every 5th log tick (0.5 s), the target's "
        "position in `mark.json` and free-text descriptions in `object_description.json`). Nothing was "
        f"recollected: {totals.received} input image frames of {run.trajectories.height} trajectories "
        "were read as they are on disk."
    ))

    parts.append("## Preprocessing, cleaning and labeling\n\n" + (
        "Stages, in order: `ingest` (validate the layout, join logs to image frames, poses, yaw rate, target, "
        f"description, split, easy/hard), `mosaic` (front over down, {size}x{size} JPEG, seam at row {size // 2}), "
        "`hints` "
        "(bearing of the target in the body frame -> fuzzy hint), `geofilter` (lateral bearing + a straight-flight "
        "label: the side camera's depth decides drop or keep), `binning` (heading-frame (dx, dz, dpsi) over one "
        f"image step -> {N_BINS} bins -> text), `shards` (Parquet + MCAP). Every input frame has one row in `ledger.parquet` "
        "with its fate (kept, dropped with the reason and the measured values, quarantined with the input "
        "error). The raw source data is not modified and not redistributed here; the toolkit that produced "
        f"this card ({m.toolkit_name} {m.toolkit_version}) regenerates it from the source. "
        "Details and counts: see Curation below."
    ))

    parts.append("## Uses\n\n" + (
        "Intended: training and evaluating vision-language-action policies for UAV object-goal navigation "
        "(AerialVLA-style, single-step actions decoded from three numeric tokens), and studying the effect of "
        "the geometry-consistent filter (the ledger keeps every dropped frame's measurements). Not suitable for: "
        "metric depth or pose estimation (images are JPEG mosaics, poses come from the simulator), lateral "
        "motion control (the action space has no lateral component), or real-world flight without further "
        "validation (the source is simulated)."
    ))

    parts.append("## Distribution\n\n" + (
        "Parquet shards (one row per frame, the mosaic as JPEG bytes; loadable with `datasets`, polars or "
        "pyarrow through the `configs` above) and MCAP shards with the same frames in the same order "
        "(`/camera/mosaic` foxglove.CompressedImage, `/uav/pose` foxglove.PoseInFrame, `/labels` JSON), "
        "listed with sha256 under Shards. Paths are relative to the dataset root. License: "
        f"`{ds.license}`; the source dataset's terms apply to this derivative."
    ))

    parts.append("## Maintenance\n\n" + (
        f"Regenerate with `aerialvla-data curate --preset {m.preset}` from the same source: with the same "
        f"code (fingerprint `{m.code_fingerprint}`) and config (hash `{m.config_hash}`) the shards, the "
        "ledger and this card are reproduced byte for byte (the sha256 below let a user check). Errors in the "
        "source are recorded as quarantined frames in the ledger rather than silently skipped."
    ))

    parts.append(_curation(run, geo))
    return "\n\n".join(parts) + "\n"


def _composition(run: _Run, contributing: pl.DataFrame) -> str:
    m = run.manifest
    kept = run.ledger.filter(pl.col("status") == "kept")
    frames = {r["split"]: int(r["len"]) for r in kept.group_by("split").len().iter_rows(named=True)}
    by_split = contributing.group_by("split", "difficulty").len()
    counts = {(r["split"], r["difficulty"]): int(r["len"]) for r in by_split.iter_rows(named=True)}
    rows = []
    for split in _splits(m):
        part = contributing.filter(pl.col("split") == split)
        rows.append((split, part.height, frames.get(split, 0), counts.get((split, "easy"), 0),
                     counts.get((split, "hard"), 0), part.select("map").unique().height,
                     len(_shard_paths(m, split, "parquet"))))
    text = [
        "Per split (trajectories with at least one kept frame; easy = ground-truth path length <= 250 m):",
        _table(("split", "trajectories", "frames", "easy", "hard", "maps", "parquet shards"), rows),
    ]
    map_rows = (
        contributing.group_by("map", "split").len().sort("map", "split").iter_rows(named=True)
    )
    text += ["Trajectories per map and split:",
             _table(("map", "split", "trajectories"), [(r["map"], r["split"], r["len"]) for r in map_rows])]
    lengths = contributing.get_column("gt_path_length_m").drop_nulls()
    if lengths.len():
        text.append(
            f"Ground-truth path length: min {lengths.min():.1f} m, median {lengths.median():.1f} m, "
            f"max {lengths.max():.1f} m."
        )
    rounds = m.raw.get("label_rounds")
    if rounds:  # a DAgger round's source (the label addition): its provenance, per round
        text += ["Labelled by the expert (DAgger rounds: the policy named by its weights' sha256 flew, the expert "
                 "labelled every state and flew a share beta of the steps):",
                 _table(("round", "trajectories", "labelled frames", "frames flown by the expert", "beta", "parent"),
                        [(k, v["trajectories"], v["frames"], v["expert_frames"], ", ".join(map(str, v["beta"])),
                          ", ".join(f"`{p[:12]}`" for p in v["parent"])) for k, v in rounds.items()])]
    fates = run.trajectories.group_by("status", "reason").len().sort("status", "reason", nulls_last=True)
    text += ["Trajectories found in the source, by status:",
             _table(("status", "reason", "trajectories"),
                    [(r["status"], r["reason"] or "", r["len"]) for r in fates.iter_rows(named=True)])]
    text += ["Fields of a Parquet shard row (one per kept frame):",
             _table(("field", "type", "meaning"), shard_fields())]
    return "\n\n".join(text)


def _stage_rows(m: RunManifest) -> list[tuple[Any, ...]]:
    rows = []
    for s in m.stage_order:
        c = m.stages[s].counts
        rows.append((s, c.received, c.kept, _by_reason(c.dropped), _by_reason(c.quarantined)))
    return rows


def _by_reason(d: Mapping[str, int]) -> str:
    total = sum(d.values())
    return f"{total} ({_fmt_map(d)})" if total else "0"


def _curation(run: _Run, geo: Mapping[str, Any]) -> str:
    m = run.manifest
    totals = m.totals
    kept = totals.kept
    params = FilterParams.from_config(m.config["geofilter"])
    eps, why = _eps_justification(run)
    out = ["## Curation"]

    ds = m.dataset
    src = [(k, f"`{v}`" if v is not None else "(none)") for k, v in (
        ("license", ds.license), ("name", ds.name), ("source", ds.source), ("spawn_areas", ds.spawn_areas),
        ("splits", ds.splits))]
    out += ["### Sources", _table(("field", "value"), src)]
    out += ["### Toolkit and config", _table(("field", "value"), [
        ("toolkit", f"{m.toolkit_name} {m.toolkit_version}"),
        ("code fingerprint", f"`{m.code_fingerprint}`"),
        ("preset", f"`{m.preset}`"),
        ("config hash", f"`{m.config_hash}`"),
    ]), "Per-stage code fingerprints (a stage re-runs when the code it imports changes):",
        _table(("stage", "code fingerprint"), [(s, f"`{m.stages[s].code_fingerprint}`") for s in m.stage_order]),
        "Full config:", "```json\n" + json.dumps(m.config, indent=2, sort_keys=True) + "\n```"]

    out += ["### Per-stage counts",
            _table(("stage", "in", "kept", "dropped (by reason)", "quarantined (by reason)"), _stage_rows(m)),
            "![per-stage funnel](plots/funnel.png)"]

    fates = _fate_table(run.ledger)
    out += ["### Drop and quarantine reasons (ledger)",
            f"Of {totals.received} input frames: {totals.kept} kept, {totals.dropped} dropped, "
            f"{totals.quarantined} quarantined.",
            _table(("status", "stage", "reason", "frames", "% of input"),
                   [(s, st, r, n, _pct(n, run.ledger.height)) for s, st, r, n in fates]) if fates
            else "No frame was dropped or quarantined."]

    step = config_image_step_s(m.config)
    rate_rule = (f"the label's own turn: the step yaw rate = the yaw change from the frame to the pose one image step "
                 f"later (the action's dpsi) / {step:g} s (`geofilter.yaw_rate_source = \"step\"`)"
                 if params.yaw_rate_source == "step" else
                 "the IMU's instantaneous yaw rate at the frame (`geofilter.yaw_rate_source = \"imu\"`; the default "
                 "decides on the label's own turn instead)")
    out += ["### Geometry-consistent filter", (
        f"Candidates: |bearing| > {params.bearing_threshold_deg:g} deg and a straight-flight label, |yaw rate| <= "
        f"eps = {eps:.6f} rad/s, where the yaw rate is {rate_rule}. Terminal frames (LAND labels) are never "
        "candidates. The ledger holds both rates of every frame (`yaw_rate_step`, `yaw_rate_imu`) and the one "
        f"that decided (`yaw_rate`). For a candidate, the side camera on the target's side (left or right) is read "
        f"over the region {list(params.region)} (fractions y0, y1, x0, x1 of the image); min depth > "
        f"{params.depth_threshold_m:g} m means the lateral space is clear and straight flight contradicts the hint: "
        "DROP (`lateral_clear`); otherwise an obstacle justifies flying straight: KEEP as an evasion. Each frame's "
        "`explanation` column in the ledger gives the rule applied to its values."
    ), _table(("quantity", "frames", "share"), [
        ("candidates", geo["candidates"], f"{_pct(geo['candidates'], geo['in'])} of input"),
        ("dropped (lateral_clear)", geo["dropped"], f"{geo['drop_percent']:.2f}% of input"),
        ("kept as evasion", geo["evasions"], f"{_pct(geo['evasions'], geo['candidates'])} of candidates"),
        ("evasions in the final data", geo["evasions_kept"], f"{_pct(geo['evasions_kept'], kept)} of kept"),
    ]), (
        f"The geometry filter removed {geo['dropped']} of {geo['in']} input frames "
        f"(**{geo['drop_percent']:.2f}%**; the paper reports about 4% on TravelUAV)."
    ), f"Yaw-rate epsilon: {eps:.6f} rad/s, {why}.",
        "![geofilter decisions: |bearing| vs |yaw rate|](plots/geofilter.png)"]

    order, after_hints, kept_hints = _hint_counts(run)
    out += ["### Hint distribution",
            "Frames leaving the hints stage (manifest `hints`) and frames kept in the dataset (ledger): the "
            "difference is what later stages, the geometry filter above all, removed.",
            _table(("hint", "after the hints stage", "kept", "share of kept"),
                   [(h or "(empty)", after_hints.get(h, 0), kept_hints.get(h, 0), _pct(kept_hints.get(h, 0), kept))
                    for h in order]),
            "![hint distribution](plots/hints.png)"]

    bin_rows = []
    for ax in AXES:
        counts = np.asarray(m.bins[ax], dtype=np.int64)
        used = np.flatnonzero(counts)
        clips = m.clips[ax]
        bin_rows.append((ax, int(counts.sum()), len(used), int(used.min()) if used.size else "",
                         int(used.max()) if used.size else "", int(np.argmax(counts)) if used.size else "",
                         clips["low"], clips["high"]))
    out += ["### Action bins",
            f"{N_BINS} levels per axis; clipped values are counted before binning to the range's end.",
            _table(("axis", "frames", "bins used", "min bin", "max bin", "mode bin", "clipped low", "clipped high"),
                   bin_rows),
            f"LAND labels: {m.land_count} ({_pct(m.land_count, kept)} of kept; the last "
            f"{m.config['binning']['land_frames']} pose-valid frame(s) of each trajectory, preset `{m.preset}`).",
            "![per-axis bin histograms](plots/bins.png)"]

    out += ["### Coordinate conventions", "\n".join([
        "- World: AirSim NED, metres: x north, y east, z down (ground z = 0; 30 m altitude is z = -30).",
        "- Body: x forward, y right, z down. Bearing = atan2(y_body, x_body) in degrees, positive right.",
        "- Orientation quaternions in (x, y, z, w) order; yaw = rotation about +z (down), radians, "
        "positive turns right.",
        f"- Actions: dx forward m, dz vertical m (positive down), dpsi yaw change rad, over one image step "
        f"({step:g} s, 5 log ticks) from the frame, in the heading (yaw-only) frame of the frame: x forward level, "
        "y right level, z down. The paper says \"body frame\"; roll and pitch are left out on purpose, since a "
        "multirotor tilts to accelerate and in the tilted frame forward motion would leak into dz. A frame "
        "without a pose one step later is dropped (`next_frame_gap`), so no action spans two steps.",
        "- Depth (source PNGs): uint8, metres = value * 100 / 255 (0.392 m per count, clipped at 100 m; "
        "20 m is count 51).",
        f"- Time: log tick every {m.config['ingest']['log_period_s']:g} s; image frames every 5th tick; "
        f"`timestamp_s` = tick * {m.config['ingest']['log_period_s']:g}.",
    ])]

    shard_rows = [(f"`{s.path}`", s.format, s.split, s.rows, s.bytes, f"`{s.sha256}`")
                  for s in sorted(m.shards, key=lambda s: s.path)]
    out += ["### Shards", _table(("path", "format", "split", "rows", "bytes", "sha256"), shard_rows)]

    out += ["### Consistency checks (manifest vs ledger)",
            _table(("check", "manifest", "ledger", "result"),
                   [(w, a, b, "ok" if ok else "**MISMATCH**") for w, a, b, ok in _checks(run)])]
    return "\n\n".join(out)


# ---------------------------------------------------------------- plots

def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    # Software=None: no matplotlib version string, so the bytes depend on the data alone.
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return buf.getvalue()


def _figure(w: float, h: float) -> Figure:
    # A bare Figure (no pyplot): no backend selection, no global figure registry.
    return Figure(figsize=(w, h), layout="constrained")


def _styled(fn: Callable[[_Run], Figure]) -> Callable[[_Run], bytes]:
    """Render under matplotlib's defaults, whatever a user's matplotlibrc says."""
    def wrapper(run: _Run) -> bytes:
        with matplotlib.style.context("default"):
            return _png(fn(run))
    return wrapper


def _paired_barh(size: tuple[float, float], title: str, labels: Sequence[str],
                 pairs: tuple[tuple[str, Sequence[int]], tuple[str, Sequence[int]]]) -> Figure:
    """Two horizontal bars per label (light: the first series, dark: the second), top to bottom."""
    fig = _figure(*size)
    ax = fig.add_subplot()
    y = np.arange(len(labels))
    for offset, colour, (name, values) in zip((-0.2, 0.2), ("#aec7e8", "#1f77b4"), pairs):
        ax.barh(y + offset, values, height=0.4, color=colour, label=name)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlabel("frames")
    ax.legend(loc="lower right")
    ax.set_title(title)
    return fig


@_styled
def _plot_hints(run: _Run) -> Figure:
    order, after_hints, kept_hints = _hint_counts(run)
    return _paired_barh((7, 3.8), "Hint distribution", [h or "(empty)" for h in order],
                        (("after the hints stage", [after_hints.get(h, 0) for h in order]),
                         ("kept", [kept_hints.get(h, 0) for h in order])))


@_styled
def _plot_bins(run: _Run) -> Figure:
    fig = _figure(10, 3.2)
    axes = fig.subplots(1, len(AXES))
    for ax, name in zip(axes, AXES):
        counts = np.asarray(run.manifest.bins[name], dtype=np.int64)
        ax.bar(np.arange(N_BINS), counts, width=1.0, color="#1f77b4")
        ax.set_xlim(-0.5, N_BINS - 0.5)
        clips = run.manifest.clips[name]
        ax.set_title(f"{name} (clipped low {clips['low']}, high {clips['high']})", fontsize=9)
        ax.set_xlabel("bin")
    axes[0].set_ylabel("frames")
    return fig


@_styled
def _plot_funnel(run: _Run) -> Figure:
    rows = _stage_rows(run.manifest)
    return _paired_barh((7, 3.5), "Per-stage funnel", [r[0] for r in rows],
                        (("in", [r[1] for r in rows]), ("kept", [r[2] for r in rows])))


@_styled
def _plot_geofilter(run: _Run) -> Figure:
    led = run.ledger.filter(pl.col("bearing_deg").is_not_null() & pl.col("yaw_rate").is_not_null())
    by_filter = pl.col("stage") == "geofilter"
    led = led.with_columns(
        pl.when(by_filter & (pl.col("status") == "dropped")).then(pl.lit("dropped"))
        .when(by_filter & (pl.col("status") == "quarantined")).then(pl.lit("quarantined"))
        .when(pl.col("evasion").fill_null(False)).then(pl.lit("evasion"))
        .otherwise(pl.lit("passed"))
        .alias("decision"),
        pl.col("bearing_deg").abs().alias("abs_bearing"),
        pl.col("yaw_rate").abs().alias("abs_yaw_rate"),
    )
    eps, _ = _eps_justification(run)
    params = FilterParams.from_config(run.manifest.config["geofilter"])
    thr = params.bearing_threshold_deg
    fig = _figure(7, 5)
    ax = fig.add_subplot()
    labels = {"passed": "not a candidate", "quarantined": "quarantined (no usable depth)",
              "evasion": "kept as evasion", "dropped": "dropped (lateral_clear)"}
    size = 16.0 if led.height < 5000 else 3.0  # a small run's points must stay visible, a large one's must not merge
    # drawn last = on top: the rare decisions stay visible
    for decision in ("passed", "quarantined", "evasion", "dropped"):
        part = led.filter(pl.col("decision") == decision)
        # drops as crosses: an evasion at the very same values still shows through
        cross = decision == "dropped"
        ax.scatter(part["abs_bearing"].to_numpy(), part["abs_yaw_rate"].to_numpy(), s=size * (2 if cross else 1),
                   c=_COLOURS[decision], marker="x" if cross else "o", linewidths=1.0 if cross else 0.0,
                   label=f"{labels[decision]} ({part.height})", rasterized=True)
    ax.axvline(thr, color="k", ls="--", lw=1)
    ax.axhline(eps, color="k", ls=":", lw=1)
    ax.text(thr, 0.98, f" |bearing| = {thr:g} deg", transform=ax.get_xaxis_transform(), va="top", fontsize=8)
    ax.text(179.0, eps, f"eps = {eps:.3f} rad/s", ha="right", va="bottom", fontsize=8)
    # Linear up to eps (where the decision happens), logarithmic above: turns reach several rad/s.
    ax.set_yscale("symlog", linthresh=eps, linscale=2.0)
    top = max(float(led["abs_yaw_rate"].max() or 0.0), 2 * eps) * 1.5
    ticks = [0.0, eps / 2, eps] + [10.0**k for k in range(-3, 3) if eps < 10.0**k < top]
    ax.set_yticks(ticks, [f"{t:.3g}" for t in ticks])
    ax.set_ylim(-0.03 * eps, top)
    ax.set_xlim(0, 180)
    ax.set_xticks(range(0, 181, 30))
    ax.set_xlabel("|bearing| (deg)")
    ax.set_ylabel(f"|{params.rate_name}| (rad/s)")
    ax.set_title("Geometry-consistent filter decisions")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=8, frameon=False)
    return fig
