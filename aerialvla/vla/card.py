"""The training card: OUT/README.md and OUT/plots/loss.png, beside the checkpoint, and a copy in
the checkpoint folder (its model card). Generated from OUT/run.json, OUT/metrics.jsonl and the
checkpoint's description only."""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.style

from aerialvla.tools.datacard import _figure, _png, _table
from pipeline.atomic import write_bytes_atomic

PLOT = "plots/loss.png"


def _metrics(out: Path) -> list[dict[str, Any]]:
    path = out / "metrics.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line] if path.is_file() else []


def loss_plot(metrics: list[dict[str, Any]]) -> bytes:
    with matplotlib.style.context("default"):
        fig = _figure(7.0, 3.6)
        ax = fig.add_subplot()
        train = [(m["epoch"], m["loss"]) for m in metrics if "loss" in m]
        if train:
            ax.plot(*zip(*train), color="#1f77b4", label="training (label tokens, mean per token)")
        groups = sorted({g for m in metrics for g in m.get("val_loss", {})})
        for colour, g in zip(("#d62728", "#2ca02c", "#9467bd", "#ff7f0e"), groups):
            pts = [(m["epoch"], m["val_loss"][g]) for m in metrics if m.get("val_loss", {}).get(g) is not None]
            if pts:
                ax.plot(*zip(*pts), "o-", color=colour, label=f"held out: {g}")
        ax.set_xlabel("epoch")
        ax.set_ylabel("cross-entropy")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        return _png(fig)


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def validation_tables(group: Mapping[str, Any]) -> str:
    axes = _table(["axis", "exact", "majority exact", "within 2 bins", "majority within 2", "majority bin",
                   "mean |error| (bins)"],
                  [(a, _f(v["exact"]), _f(v["majority_exact"]), _f(v["within2"]), _f(v["majority_within2"]),
                    f"{v['majority_bin']:02d}", _f(v["mean_abs_error"])) for a, v in group["axes"].items()])
    classes = _table(["class", "accuracy", "majority"],
                     [("dx hover (bin 0) vs moving", _f(group["dx_hover"]["accuracy"]), _f(group["dx_hover"]["majority"])),
                      ("dz climb / level / descend (|bin - 49| <= 1 level)", _f(group["dz_direction"]["accuracy"]),
                       _f(group["dz_direction"]["majority"])),
                      ("dpsi left / none / right (|bin - 49| <= 1 none)", _f(group["dpsi_direction"]["accuracy"]),
                       _f(group["dpsi_direction"]["majority"]))])
    land = group["land"]
    h = group["hint"]
    rows = []
    for label, key in (("lateral-hint frames", "lateral"),
                       ("lateral-hint frames where the expert turns", "lateral_expert_turning")):
        b = h[key]
        rows.append((label, b["frames"], b["predicted_turns"], _f(b["turn_agrees_with_hint"]), _f(b["turn_agrees_with_expert"]),
                     _f(b["mirror_flips"]), _f(b["mirror_flips_of_predicted_turns"])))
    hint = _table(["frames", "n", "predicted turns", "turn on the hint's side", "turn as the expert's",
                   "mirrored hint flips the turn (of n)", "flips (of predicted turns)"], rows)
    return "\n\n".join([
        axes, classes,
        f"LAND: precision {_f(land['precision'])}, recall {_f(land['recall'])} ({land['predicted']} predicted, "
        f"{land['labels']} labelled). Unparsable outputs: {group['unparsable']}.",
        hint,
        f"False turns (a predicted turn where the expert does not turn): {_f(h['false_turns'])} of "
        f"{group['frames'] - h['expert_turning_frames']} frames.",
    ])


def _weights(cfg: Mapping[str, Any], runs: int) -> list[float]:
    """Each run's sampling weight, in the order the runs were given (1 each unless configured)."""
    return list(cfg.get("run_weights") or [1.0] * runs)


def render(record: Mapping[str, Any], meta: Mapping[str, Any], metrics: list[dict[str, Any]]) -> str:
    cfg = meta["training_config"]
    p = meta["parameters"]
    rate = record.get("samples_per_s")
    last = [m for m in metrics if "loss" in m][-1:] or [{}]
    what = f"compact Llava ({cfg['tower']} tower)" if meta["kind"] == "compact" else f"LoRA fine-tune of {meta['base']}"
    epochs = meta["steps"] / record["steps_per_epoch"]
    ranks = meta.get("processes", 1)  # data parallel: each process takes its share of every batch
    split = (f"{ranks} processes x {cfg['batch_size'] // cfg['micro_batch_size'] // ranks} x {cfg['micro_batch_size']}"
             if ranks > 1 else f"{cfg['batch_size'] // cfg['micro_batch_size']} x {cfg['micro_batch_size']}")
    lines = [
        "# Training card", "",
        f"A {what} trained by aerialvla-data {meta['toolkit']} on the curated shards below, action preset `{meta['preset']}`. "
        f"Checkpoint: `checkpoint/` (fly it with `load_policy(\"<this folder>/checkpoint\")`).", "",
        "## Training", "",
        _table(["", ""], [
            ("parameters", f"{p['trainable']:,} trained of {p['total']:,}"),
            ("steps", f"{meta['steps']} ({epochs:.2f} epochs of {record['steps_per_epoch']} steps, "
                      f"batch {cfg['batch_size']} = {split})"),
            ("optimiser", f"AdamW lr {cfg['lr']}, weight decay {cfg['weight_decay']}, warm-up {cfg['warmup']:.0%} then cosine, "
                          f"gradient clip {cfg['grad_clip']}, seed {cfg['seed']}"),
            ("oversampling", f"turning frames x{cfg['repeat_turn']}, LAND frames x{cfg['repeat_land']}, "
                             f"yaw digits of turning frames weighted {cfg['turn_dpsi_weight']}"),
            ("final training loss", _f(last[0].get("loss"))),
            ("training throughput", "n/a" if rate is None else f"{rate:.1f} samples/s (whole loop, this run's machine)"),
        ]), "",
        f"![loss]({PLOT})", "",
        "The training loss is over the oversampled stream (turning frames repeated), the held-out loss over the "
        "held-out frames as they are: the two are not comparable in level.", "",
        "## Data", "",
        _table(["run (as given)", "weight", "manifest sha256"],
               [(run, f"{w:g}", sha) for (run, sha), w in zip(meta["runs"].items(), _weights(cfg, len(meta["runs"])))]), "",
        _table(["frames", "count"], sorted(meta["frames"].items())), "",
        "Input settings of the runs' curation config, recorded in the checkpoint: the closed loop builds each step's "
        "mosaic and prompt with them: " + ", ".join(f"`{k}` {v}" for k, v in meta["inputs"].items()) + ".", "",
        "Validation holds out whole trajectories: `val` is a seeded "
        f"{cfg['val_fraction']:.0%} of the training split's trajectories; test splits of the shards, when present, "
        "are validated too.", "",
        f"## Validation (decoding `{cfg.get('decode', 'greedy')}`, held-out trajectories)", "",
        "Majority: the training frames' most frequent class, scored on the same held-out frames. Directions use a "
        "dead band (|bin - 49| <= 1 is level / no turn). Hint use: on frames whose hint names a side, the predicted "
        "turn's side, and how often rebuilding the prompt with the mirrored hint (left <-> right) flips the "
        "predicted turn.", "",
    ]
    for name, group in meta["validation"].items():
        lines += [f"### {name}: {group['frames']} frames, {group['trajectories']} trajectories", "", validation_tables(group), ""]
    lines += ["## Not shown here", "",
              "Held-out accuracy is a proxy: the closed-loop success rate is the test.", "",
              "## Config", "", "```json", json.dumps(cfg, indent=2, sort_keys=True), "```", ""]
    return "\n".join(lines)


def write_card(out: Path, record: Mapping[str, Any], meta: Mapping[str, Any]) -> Path:
    out = Path(out)
    metrics = _metrics(out)
    write_bytes_atomic(out / PLOT, loss_plot(metrics))
    write_bytes_atomic(out / "README.md", render(record, meta, metrics).encode())
    ckpt = out / "checkpoint"
    if ckpt.is_dir():
        (ckpt / "plots").mkdir(exist_ok=True)
        shutil.copyfile(out / PLOT, ckpt / PLOT)
        shutil.copyfile(out / "README.md", ckpt / "README.md")
    return out / "README.md"
