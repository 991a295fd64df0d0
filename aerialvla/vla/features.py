"""The frozen tower's features, computed once per dataset and reused every epoch.

A frozen pretrained backbone gives the same features for a frame every epoch, and on two CPU
cores it costs more than the rest of a training step, so every row's features are computed
once and kept as float16 (the precision the tower itself rounds to, so cached and live features
are the same numbers). Each worker process decodes its batches and runs the backbone on them
with one thread: processes share two busy cores far better than threads of one process do.

On disk: `FOLDER/meta.json` (what the cache was computed from: the backbone's weights hash, the
preprocessing, the dataset) and `FOLDER/chunk-NNNNN.npy`, CHUNK rows each, written atomically:
an interrupted extraction resumes at the first missing chunk, a changed dataset or tower starts
over. `FOLDER.lock` is held (flock) while a process checks and extracts a run's features, so two
trainings started side by side on the same run extract it once: the second waits, then reads.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import shutil
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from aerialvla.kernel.errors import AerialVLAError
from aerialvla.vla.data import (
    ImageBatches,
    ImagePreprocessor,
    ShardFile,
    ShardIndex,
    image_loader,
)
from aerialvla.vla.tower import EfficientNetLiteTower, backbone, backbone_features
from pipeline.atomic import write_bytes_atomic, write_json_atomic
from pipeline.hashing import stable_hash

CHUNK = 1024
BATCH = 32  # CHUNK is a multiple: a chunk is whole batches


class FeatureCacheError(AerialVLAError, ValueError):
    """Features that should be in the cache are not (a rank reading what rank 0 computed)."""


def tower_hash(tower: EfficientNetLiteTower) -> str:
    """What the features depend on: the input size, the feature layer and the backbone's weights
    (not the config's bookkeeping fields, which differ between a fresh and a loaded model)."""
    h = hashlib.sha256(json.dumps([tower.config.image_size, tower.config.feature]).encode())
    for name, t in sorted(tower.backbone.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


class FeatureBatches(ImageBatches):
    """Batch b of `plan` as {"rows", "features"}: decoded and run through the backbone where it
    is loaded. The backbone travels to a worker process as serialized bytes (pickling the module
    would share every tensor through its own file descriptor) and is rebuilt there once."""

    def __init__(self, files: list[ShardFile], plan: np.ndarray, batch_size: int, preprocess: ImagePreprocessor,
                 tower: EfficientNetLiteTower) -> None:
        super().__init__(files, plan, batch_size, preprocess)
        buf = io.BytesIO()
        torch.save(tower.backbone.state_dict(), buf)
        self.state, self.image_size, self.feature = buf.getvalue(), tower.config.image_size, tower.config.feature
        self._net: nn.Module | None = None

    def __getitem__(self, b: int) -> dict[str, torch.Tensor]:
        if self._net is None:
            self._net = backbone(self.image_size)
            self._net.load_state_dict(torch.load(io.BytesIO(self.state), weights_only=True))
            self._net.eval()
        item = super().__getitem__(b)
        return {"rows": item["rows"], "features": backbone_features(self._net, self.feature, item["pixel_values"])}


def _save_npy(path: Path, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    write_bytes_atomic(path, buf.getvalue())


def cached_features(tower: EfficientNetLiteTower, index: ShardIndex, preprocess: ImagePreprocessor, folder: Path, *,
                    workers: int, progress: bool, compute: bool = True) -> torch.Tensor:
    """(rows, tokens, channels) float16 features of every row of `index`, by row id.

    Cached per curated run, in `folder/<key>/` with key = sha256 of what the features depend on
    (tower, preprocessing, the run's `run_identity`: its shards and curation config), so trainings on
    the same runs (other seeds, other recipes, a DAgger round added, a re-curation that wrote the
    same shards) share them. Without `compute` the cache is only read, and a missing part is a
    FeatureCacheError."""
    n = index.labels.height
    features: torch.Tensor | None = None
    for run in index.runs:
        lo, hi = index.run_rows[run]
        meta = {"tower": tower_hash(tower), "preprocess": preprocess.to_hf(), "run": index.identities[run],
                "rows": hi - lo, "chunk": CHUNK}
        part = _run_features(tower, index, preprocess, Path(folder) / stable_hash(meta)[:24], meta, lo, hi,
                             workers=workers, progress=progress, compute=compute)
        if features is None:
            features = torch.empty((n, *part.shape[1:]), dtype=torch.float16)  # one copy in memory
        features[lo:hi] = part
    assert features is not None
    return features


@contextmanager
def _extracting(folder: Path, progress: bool) -> Iterator[None]:
    """Hold `folder`.lock exclusively (waiting, and saying so, while another process holds it)."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(folder.with_name(folder.name + ".lock"), "a+b") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if progress:
                print(f"features: waiting for another process extracting {folder}", file=sys.stderr)
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _run_features(tower: EfficientNetLiteTower, index: ShardIndex, preprocess: ImagePreprocessor, folder: Path,
                  meta: dict, lo: int, hi: int, *, workers: int, progress: bool, compute: bool) -> torch.Tensor:
    if compute:
        with _extracting(folder, progress):
            _extract(tower, index, preprocess, folder, meta, lo, hi, workers=workers, progress=progress)
    return _read(folder, meta, hi - lo)


def _chunk_paths(folder: Path, n: int) -> list[tuple[int, Path]]:
    return [(c, folder / f"chunk-{c:05d}.npy") for c in range((n + CHUNK - 1) // CHUNK)]


def _current(folder: Path, meta: dict) -> bool:
    meta_path = folder / "meta.json"
    return meta_path.is_file() and json.loads(meta_path.read_text()) == meta


def _extract(tower: EfficientNetLiteTower, index: ShardIndex, preprocess: ImagePreprocessor, folder: Path,
             meta: dict, lo: int, hi: int, *, workers: int, progress: bool) -> None:
    """Compute the chunks of rows lo..hi not on disk yet (all of them for another `meta`)."""
    n = hi - lo
    chunks = _chunk_paths(folder, n)
    if not _current(folder, meta):
        shutil.rmtree(folder, ignore_errors=True)
        write_json_atomic(folder / "meta.json", meta)
    todo = [(c, p) for c, p in chunks if not p.is_file()]
    if todo:
        rows = lo + np.concatenate([np.arange(c * CHUNK, min(n, (c + 1) * CHUNK)) for c, _ in todo])
        tower.eval()  # the backbone is always in eval mode; this also sets the rest
        batches = image_loader(FeatureBatches(index.files, rows, BATCH, preprocess, tower), workers)
        bar = tqdm(total=len(rows), desc="features", unit="frame", disable=not progress, file=sys.stderr)
        pending: list[np.ndarray] = []
        pending_rows = 0
        k = 0
        for batch in batches:
            pending.append(batch["features"].numpy())
            pending_rows += len(batch["rows"])
            bar.update(len(batch["rows"]))
            c, path = todo[k]
            if pending_rows == min(n, (c + 1) * CHUNK) - c * CHUNK:
                _save_npy(path, np.concatenate(pending))
                pending, pending_rows, k = [], 0, k + 1
        bar.close()


def _read(folder: Path, meta: dict, n: int) -> torch.Tensor:
    chunks = _chunk_paths(folder, n)
    if not (_current(folder, meta) and all(p.is_file() for _, p in chunks)):
        raise FeatureCacheError(f"the features rank 0 cached in {folder} are not all there: every rank must see "
                                "the same OUT (and feature_cache) folder, on one filesystem")
    first = np.load(chunks[0][1])
    features = torch.empty((n, *first.shape[1:]), dtype=torch.float16)
    for c, path in chunks:
        features[c * CHUNK:min(n, (c + 1) * CHUNK)] = torch.from_numpy(first if c == 0 else np.load(path))
    return features
