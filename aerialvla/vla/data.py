"""The training data: curated Parquet shards in, batches out.

- `open_runs`: the runs must be completed curations that pass `validate` and share one action
  preset and every input setting (`aerialvla.formats.inputs`: the mosaic, the description seed), which
  the checkpoint records for the closed loop; every row's labels are read (not its image) and
  every action text must be exactly the form the action codec writes. Row ids are positions in
  (run, shard path, row) order.
- `split_rows`: validation holds out whole trajectories: a seeded fraction of the training
  split's trajectories (chosen by a hash of the seed and the trajectory id, so adding a
  trajectory never moves another), plus every row of the shards' test splits.
- `epoch_plan`: the order rows are seen in one epoch: row groups in a seeded order, each row
  repeated per the oversampling rule, through a seeded shuffle buffer. The plan is computed from
  the labels alone, before any image is read, so it does not depend on the worker count, and a
  resumed run recomputes the very same plan.
- `rank_rows`: under data-parallel training each optimizer step's batch of the plan is cut into
  one contiguous part per rank, so the ranks' parts are disjoint and together are exactly the
  batch one process would see.
- `ImageBatches` + `image_loader`: worker processes read the plan's rows by Parquet row group
  (kept in a small cache), decode the mosaic JPEG with the curation's decoder and apply the
  vision processor's resize and normalisation; batches come back in plan order.
- `collate`: token ids right-padded, the loss on the action text, LAND and end-of-sequence only.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import torch

from aerialvla.formats.inputs import SETTINGS, InputSettings
from aerialvla.formats.run_manifest import MANIFEST_FILE, RunManifest, run_file
from aerialvla.formats.shard_row import COLUMNS, Column
from aerialvla.formats.shard_schema import METADATA_KEY
from aerialvla.kernel.actions import action_text, parse_action_text
from aerialvla.kernel.errors import AerialVLAError
from aerialvla.kernel.mosaic import decode_jpeg_rgb
from aerialvla.vla.tokenizer import Example
from pipeline.hashing import sha256_file, stable_hash

TURN_MIN_BINS = 2  # |dpsi bin - 49| <= 1 is no turn: 48 is the truncating quantizer meeting heading noise
NO_TURN_BIN = 49
VAL_SPLIT = "val"  # the held-out training trajectories


def loader_columns(columns: Sequence[Column] = COLUMNS) -> tuple[str, ...]:
    """The shard columns read for every row when the runs are opened (the image is read per batch)."""
    return tuple(c.name for c in columns if c.loader)


LABEL_COLUMNS = loader_columns()


class DatasetError(AerialVLAError, ValueError):
    """A run folder cannot be trained on: not a completed curation, fails validation, mixed presets
    or input settings, or rows whose action text is not of the codec's form."""


@dataclass(frozen=True)
class ShardFile:
    path: Path
    first_row: int  # row id of its first row
    row_group_rows: tuple[int, ...]


@dataclass
class ShardIndex:
    """Every row's labels and where its image lives."""

    runs: tuple[str, ...]  # as given
    manifests: dict[str, str]  # run as given -> sha256 of its manifest.json (provenance: run record, card)
    identities: dict[str, str]  # run as given -> its `run_identity`
    preset: str
    inputs: InputSettings  # what every run was curated with: the closed loop builds its steps with it
    files: list[ShardFile]
    labels: pl.DataFrame  # LABEL_COLUMNS + row, file, row_group
    run_rows: dict[str, tuple[int, int]]  # run as given -> its rows [first, end)

    @property
    def dataset_hash(self) -> str:
        """The runs' identities in the order given (row ids, and so the epoch plan, follow it)."""
        return hashlib.sha256(json.dumps([self.identities[r] for r in self.runs]).encode()).hexdigest()


def run_identity(manifest: RunManifest) -> str:
    """What a curated run gives training: its Parquet shards (path, split, sha256, which `validate`
    checks against the files) and the manifest's `config_hash` of the curation config that made
    them (what only describes the dataset left out). Not the manifest's own sha256: that covers
    the stages' code fingerprints, so a code edit that leaves every shard byte the same would
    still make the data look new."""
    shards = [[s.path, s.split, s.sha256] for s in manifest.shard_records("parquet")]
    return stable_hash({"config_hash": manifest.config_hash, "shards": shards})


def open_runs(runs: Sequence[Path]) -> ShardIndex:
    """Check and index the curated runs (see the module docstring)."""
    from aerialvla.tools.validate import validate_run

    if not runs:
        raise DatasetError("no run folder given")
    files: list[ShardFile] = []
    frames: list[pl.DataFrame] = []
    manifests: dict[str, str] = {}
    identities: dict[str, str] = {}
    first_inputs: tuple[str, InputSettings] | None = None  # the first run and its config's input settings
    presets: dict[str, str] = {}  # shard -> the action preset its metadata records
    owner: dict[str, str] = {}  # trajectory -> the run holding it
    next_row = 0
    run_rows: dict[str, tuple[int, int]] = {}
    for run in runs:
        run = Path(run)
        first_row = next_row
        if str(run) in run_rows:
            raise DatasetError(f"run {run} is given twice")
        if not run.is_dir():
            raise DatasetError(f"run folder {run} does not exist")
        problems, _ = validate_run(run)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise DatasetError(f"{run} is not a usable curated run: {problems[0]}{more}")
        manifests[str(run)] = sha256_file(run / MANIFEST_FILE)
        manifest = RunManifest.load(run)
        identities[str(run)] = run_identity(manifest)
        inputs = InputSettings.of_config(manifest.config)
        first_inputs = first_inputs or (str(run), inputs)
        check_same_inputs(*first_inputs, str(run), inputs)  # before its shards are read
        shards = [r.path for r in manifest.shard_records("parquet")]
        if not shards:
            raise DatasetError(f"{run} holds no Parquet shard (no frame was kept)")
        for rel in shards:
            path = run_file(run, rel)
            pf = pq.ParquetFile(path)
            presets[str(path)] = json.loads(pf.schema_arrow.metadata[METADATA_KEY])["preset"]
            sizes = tuple(pf.metadata.row_group(g).num_rows for g in range(pf.metadata.num_row_groups))
            table = pl.from_arrow(pf.read(columns=list(LABEL_COLUMNS)))
            n = table.height
            fid = len(files)
            files.append(ShardFile(path, next_row, sizes))
            group = np.repeat(np.arange(len(sizes), dtype=np.int32), sizes)
            frames.append(table.with_columns(row=pl.Series(np.arange(next_row, next_row + n, dtype=np.int64)),
                                             file=pl.lit(fid, pl.Int32), row_group=pl.Series(group)))
            _check_action_texts(table, path)
            next_row += n
        run_rows[str(run)] = (first_row, next_row)
        for traj in sorted(set(pl.concat(frames[-len(shards):]).get_column("traj_id").to_list())):
            if owner.setdefault(traj, str(run)) != str(run):
                raise DatasetError(f"trajectory {traj} is in two runs: {owner[traj]} and {run}")
    if len(set(presets.values())) > 1:
        raise DatasetError(f"the shards were curated with different action presets: {sorted(set(presets.values()))}")
    labels = pl.concat(frames, how="vertical")
    assert first_inputs is not None  # there is a run
    return ShardIndex(tuple(str(r) for r in runs), manifests, identities, next(iter(presets.values())), first_inputs[1],
                      files, labels, run_rows)


def check_same_inputs(first_run: str, first: InputSettings, run: str, inputs: InputSettings) -> None:
    """DatasetError naming the first input setting `run` was curated with otherwise than `first_run`:
    a checkpoint records one set, and the closed loop flies it with that set."""
    want, got = first.record(), inputs.record()
    for key in SETTINGS:
        if want[key] != got[key]:
            raise DatasetError(f"the runs were curated with different input settings: {key} is {want[key]!r} in "
                               f"{first_run}, {got[key]!r} in {run}; curate them with one value (the checkpoint "
                               "records it for the closed loop)")


def _check_action_texts(table: pl.DataFrame, path: Path) -> None:
    texts = table.get_column("action_text")
    for i, text in enumerate(texts.to_list()):
        bins, land = parse_action_text(text or "")
        if bins is None or action_text(bins, land) != text:
            raise DatasetError(f"{path}: row {i} has action text {text!r}, not of the form 'NN NN NN' or 'NN NN NN LAND'")


def direction(bins: np.ndarray) -> np.ndarray:
    """Per dz or dpsi bin: +1 / -1 above / below the zero bin 49 by 2 or more (for dpsi a right /
    left turn), 0 within one bin of it (level, no turn)."""
    d = np.asarray(bins, dtype=np.int64) - NO_TURN_BIN
    return np.where(np.abs(d) >= TURN_MIN_BINS, np.sign(d), 0)


def held_out_trajectories(traj_ids: Sequence[str], fraction: float, seed: int) -> set[str]:
    """ceil(fraction x n) trajectories, those first in the order of sha256(seed, id)."""
    ids = sorted(set(traj_ids))
    if fraction <= 0 or not ids:
        return set()
    n = min(len(ids) - 1, math.ceil(fraction * len(ids)))
    ranked = sorted(ids, key=lambda t: hashlib.sha256(f"aerialvla-val/{seed}/{t}".encode()).hexdigest())
    return set(ranked[:n])


def demonstration_of(traj_id: pl.Expr) -> pl.Expr:
    """The demonstration a trajectory comes from: a DAgger round's trajectory is named after the
    one it flew (`<map>/<uuid>-r<round>`, `eval.dagger.dagger_uuid`), a demonstration after itself."""
    return traj_id.str.replace(r"-r\d+$", "")


def split_rows(labels: pl.DataFrame, fraction: float, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(training row ids, {validation group: row ids}); groups: "val" and each test split present.

    Validation holds out whole demonstrations; the DAgger trajectories flown from a held-out
    demonstration's episode are left out of training too (they show its scene), and not validated on."""
    train = labels.filter(pl.col("split") == "train").with_columns(demo=demonstration_of(pl.col("traj_id")))
    held = held_out_trajectories(train.get_column("demo").to_list(), fraction, seed)
    in_held = pl.col("demo").is_in(sorted(held))
    groups: dict[str, np.ndarray] = {}
    if held:
        groups[VAL_SPLIT] = train.filter(in_held & (pl.col("traj_id") == pl.col("demo"))).get_column("row").to_numpy()
    for split in sorted(set(labels.get_column("split").to_list()) - {"train"}):
        groups[split] = labels.filter(pl.col("split") == split).get_column("row").to_numpy()
    return train.filter(~in_held).get_column("row").to_numpy(), groups


def repeats(labels: pl.DataFrame, rows: np.ndarray, repeat_turn: int, repeat_land: int,
            run_weights: Sequence[float] = (), run_rows: Sequence[tuple[int, int]] = (), seed: int = 0) -> np.ndarray:
    """How often each of `rows` appears per epoch: turning frames repeat_turn times, LAND frames
    repeat_land times (the larger when both), others once; then times its run's weight (the
    `run_weights` of the runs in `run_rows` order), a fractional part taken by a seeded draw per row
    (a weight 0.5 keeps about half of a run's rows once, the same half every epoch)."""
    sub = labels[rows.tolist()] if len(rows) else labels.clear()
    r = np.ones(len(rows), dtype=np.int64)
    r = np.where(direction(sub.get_column("bin_dpsi").to_numpy()) != 0, np.maximum(r, repeat_turn), r)
    r = np.where(sub.get_column("land").to_numpy(), np.maximum(r, repeat_land), r)
    if not run_weights:
        return r
    weight = np.ones(len(rows), dtype=np.float64)
    for w, (lo, hi) in zip(run_weights, run_rows):
        weight[(rows >= lo) & (rows < hi)] = w
    scaled = r * weight
    whole = np.floor(scaled)
    u = np.random.default_rng([seed, 0x5EED]).random(len(rows))
    return (whole + (u < scaled - whole)).astype(np.int64)


def epoch_plan(labels: pl.DataFrame, rows: np.ndarray, counts: np.ndarray, *, seed: int, epoch: int,
               buffer: int) -> np.ndarray:
    """Row ids in the order of one epoch (see the module docstring)."""
    rng = np.random.default_rng([seed, epoch, 0x7A1])
    sub = labels[rows.tolist()].select("row", "file", "row_group").with_columns(count=pl.Series(counts))
    groups = sub.group_by(["file", "row_group"], maintain_order=True).agg(pl.col("row"), pl.col("count"))
    order = rng.permutation(groups.height)
    stream = np.concatenate([np.repeat(np.asarray(groups["row"][int(g)].to_list(), dtype=np.int64),
                                       np.asarray(groups["count"][int(g)].to_list(), dtype=np.int64))
                             for g in order]) if groups.height else np.zeros(0, np.int64)
    out = np.empty_like(stream)
    held = list(stream[:buffer])
    k = 0
    for item in stream[buffer:]:
        j = int(rng.integers(len(held)))
        out[k] = held[j]
        held[j] = item
        k += 1
    rest = np.asarray(held, dtype=np.int64)
    out[k:] = rest[rng.permutation(len(rest))]
    return out


def rank_rows(plan: np.ndarray, batch_size: int, rank: int, ranks: int) -> np.ndarray:
    """Rank `rank`'s rows of `plan` (whole batches of `batch_size`) when `ranks` processes share each
    optimizer step: of every batch, the `rank`-th of `ranks` equal contiguous parts, in plan order."""
    if batch_size % ranks or len(plan) % batch_size:
        raise ValueError(f"a plan of {len(plan)} rows in batches of {batch_size} cannot be split over {ranks} ranks")
    return plan.reshape(-1, ranks, batch_size // ranks)[:, rank].reshape(-1)


# ------------------------------------------------------------------ images


@dataclass(frozen=True)
class ImagePreprocessor:
    """The vision processor's resize and normalisation, vectorised: a square mosaic is resized to
    `size` x `size` (bicubic) unless it has that size, scaled to [0, 1], then (x - mean) / std."""

    size: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    def resize(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.shape[0] == self.size and rgb.shape[1] == self.size:
            return rgb
        return cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_CUBIC)

    def normalize(self, batch: np.ndarray) -> torch.Tensor:
        """(B, H, W, 3) uint8 RGB -> (B, 3, H, W) float32 (x / 255 - mean) / std, as one scale and
        one offset per channel (two passes over the output)."""
        x = torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2)
        std = np.asarray(self.std, dtype=np.float64)
        scale = torch.tensor(1.0 / (255.0 * std), dtype=torch.float32).view(1, 3, 1, 1)
        offset = torch.tensor(-np.asarray(self.mean, dtype=np.float64) / std, dtype=torch.float32).view(1, 3, 1, 1)
        out = torch.empty(x.shape, dtype=torch.float32)
        return out.copy_(x).mul_(scale).add_(offset)

    def __call__(self, jpegs: Sequence[bytes]) -> torch.Tensor:
        return self.normalize(np.stack([self.resize(decode_jpeg_rgb(j)) for j in jpegs]))

    def to_hf(self) -> dict[str, Any]:
        """preprocessor_config.json in the form transformers' Siglip image processor reads."""
        return {"image_processor_type": "SiglipImageProcessor", "do_resize": True,
                "size": {"height": self.size, "width": self.size}, "resample": 3, "do_rescale": True,
                "rescale_factor": 1 / 255, "do_normalize": True, "image_mean": list(self.mean),
                "image_std": list(self.std), "do_convert_rgb": True}

    @classmethod
    def from_hf(cls, d: dict[str, Any]) -> ImagePreprocessor:
        """From a Siglip-style (size height x width) or CLIP-style (shortest edge, then a centre
        crop) processor config; on a square mosaic both come down to one square resize."""
        size = d.get("crop_size") if d.get("do_center_crop") else d.get("size")
        if isinstance(size, dict):
            side = size.get("height", size.get("shortest_edge"))
            if "width" in size and size["width"] != side:
                raise ValueError(f"non-square processor size {size}")
        else:
            side = size
        if not isinstance(side, int):
            raise ValueError(f"processor config has no usable size ({d.get('size')!r})")
        mean = tuple(float(v) for v in d.get("image_mean", (0.0, 0.0, 0.0)))
        std = tuple(float(v) for v in d.get("image_std", (1.0, 1.0, 1.0)))
        if not d.get("do_normalize", True):
            mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        return cls(side, mean, std)  # type: ignore[arg-type]


class RowReader:
    """Images of rows by id, one Parquet row group at a time, the last few groups cached."""

    CACHE_GROUPS = 8

    def __init__(self, files: Sequence[ShardFile]) -> None:
        self.files = list(files)
        self.starts = np.array([f.first_row for f in self.files], dtype=np.int64)
        self.ends = [np.cumsum(f.row_group_rows) for f in self.files]  # per file: its row groups' local end rows
        self._groups: OrderedDict[tuple[int, int], list[bytes]] = OrderedDict()
        self._handles: dict[int, pq.ParquetFile] = {}

    def locate(self, row: int) -> tuple[int, int, int]:
        fid = int(np.searchsorted(self.starts, row, side="right") - 1)
        local = row - self.files[fid].first_row
        ends = self.ends[fid]
        g = int(np.searchsorted(ends, local, side="right"))
        return fid, g, int(local - (ends[g - 1] if g else 0))

    def _group(self, fid: int, g: int) -> list[bytes]:
        key = (fid, g)
        if key in self._groups:
            self._groups.move_to_end(key)
            return self._groups[key]
        if fid not in self._handles:
            self._handles[fid] = pq.ParquetFile(self.files[fid].path)
        images = self._handles[fid].read_row_group(g, columns=["image"]).column("image").to_pylist()
        self._groups[key] = images
        if len(self._groups) > self.CACHE_GROUPS:
            self._groups.popitem(last=False)
        return images

    def images(self, rows: Sequence[int]) -> list[bytes]:
        out = []
        for r in rows:
            fid, g, i = self.locate(int(r))
            out.append(self._group(fid, g)[i])
        return out


class ImageBatches(torch.utils.data.Dataset):
    """Batch b of `plan` (rows plan[b*B:(b+1)*B]) as {"rows", "pixel_values"}."""

    def __init__(self, files: Sequence[ShardFile], plan: np.ndarray, batch_size: int,
                 preprocess: ImagePreprocessor) -> None:
        self.files, self.plan, self.batch_size, self.preprocess = list(files), np.asarray(plan), batch_size, preprocess
        self._reader: RowReader | None = None

    def __len__(self) -> int:
        return math.ceil(len(self.plan) / self.batch_size)

    def __getitem__(self, b: int) -> dict[str, torch.Tensor]:
        if self._reader is None:  # opened in the worker process, never pickled
            self._reader = RowReader(self.files)
        rows = self.plan[b * self.batch_size:(b + 1) * self.batch_size]
        return {"rows": torch.from_numpy(rows.copy()), "pixel_values": self.preprocess(self._reader.images(rows))}


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def image_loader(dataset: ImageBatches, workers: int, *, start: int = 0) -> torch.utils.data.DataLoader:
    """Batches `start`, `start` + 1, ... of `dataset` in order, decoded by `workers` processes."""
    if start:
        dataset = torch.utils.data.Subset(dataset, range(start, len(dataset)))  # type: ignore[assignment]
    return torch.utils.data.DataLoader(dataset, batch_size=None, shuffle=False, num_workers=workers,
                                       worker_init_fn=_worker_init if workers else None,
                                       prefetch_factor=4 if workers else None,
                                       multiprocessing_context="forkserver" if workers else None)


# ------------------------------------------------------------------ text


def collate(examples: Sequence[Example], pad_id: int, dpsi_weight: Sequence[float]) -> dict[str, torch.Tensor]:
    """Right-padded ids and attention mask; `targets` holds the label id at every label position
    (-100 elsewhere: prompt, image tokens, padding) and `weights` each label token's loss weight
    (`dpsi_weight[i]` on example i's yaw digits, 1 on its other label tokens)."""
    n = max(len(e.ids) for e in examples)
    ids = torch.full((len(examples), n), pad_id, dtype=torch.long)
    mask = torch.zeros((len(examples), n), dtype=torch.long)
    targets = torch.full((len(examples), n), -100, dtype=torch.long)
    weights = torch.zeros((len(examples), n), dtype=torch.float32)
    for i, e in enumerate(examples):
        L = len(e.ids)
        ids[i, :L] = torch.from_numpy(e.ids)
        mask[i, :L] = 1
        targets[i, e.n_prompt:L] = torch.from_numpy(e.ids[e.n_prompt:])
        weights[i, e.n_prompt:L] = torch.from_numpy(np.where(e.dpsi, dpsi_weight[i], 1.0).astype(np.float32))
    return {"input_ids": ids, "attention_mask": mask, "targets": targets, "weights": weights}
