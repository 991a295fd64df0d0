"""`make bench`: the training side. Prints figures; asserts nothing.

- loader: our shard loader (Parquet row groups, JPEG decode, normalisation, worker processes)
  against a floor measured in the same run on the same frames, batch size and worker count: an
  on-the-fly loader that builds each mosaic from the two source PNGs as the released AeroVLA code
  does (PIL: each view bicubic to 224 x 224, pasted into 224 x 448, then the Siglip image
  processor squashes it to 224 x 224, rescales and normalises; without torchvision transformers
  uses its PIL backend, as here). Measured once the workers are up and with their start-up. Goal:
  ratio >= 10.
- feature extraction: the frozen EfficientNet-Lite0's one-time cost per frame.
- training: samples/s of the default compact model (cached features, batch 64), at 1 and 2
  threads; and of the from-scratch SigLIP tower (live pixels) for comparison.
- policy: step latency of a checkpoint policy on CPU (JPEG decode, tower, prefill, constrained
  decoding) over real shard rows, at 1 and 2 threads. Goal: median < 50 ms.

Data: the embedded default recording (`make curate`'s), curated into a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


class AeroVLAFloor(torch.utils.data.Dataset):
    """Batches built on the fly from the source PNGs, the released code's way."""

    def __init__(self, pairs: list[tuple[Path, Path]], batch: int) -> None:
        self.pairs, self.batch = pairs, batch
        self.processor = None

    def __len__(self) -> int:
        return (len(self.pairs) + self.batch - 1) // self.batch

    def __getitem__(self, b: int) -> torch.Tensor:
        from PIL import Image
        from transformers import SiglipImageProcessorPil

        if self.processor is None:
            self.processor = SiglipImageProcessorPil(size={"height": 224, "width": 224})
        images = []
        for front, down in self.pairs[b * self.batch:(b + 1) * self.batch]:
            canvas = Image.new("RGB", (224, 448))
            canvas.paste(Image.open(front).convert("RGB").resize((224, 224), Image.BICUBIC), (0, 0))
            canvas.paste(Image.open(down).convert("RGB").resize((224, 224), Image.BICUBIC), (0, 224))
            images.append(canvas)
        return self.processor(images=images, return_tensors="pt")["pixel_values"]


def _init(_: int) -> None:
    torch.set_num_threads(1)


def timed_epochs(dataset: torch.utils.data.Dataset, workers: int, epochs: int = 3) -> tuple[float, float]:
    """(samples/s once the workers are up, samples/s including their start-up) over `epochs`
    passes through one DataLoader with persistent workers."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=workers, worker_init_fn=_init,
                                         prefetch_factor=4 if workers else None, persistent_workers=workers > 0,
                                         multiprocessing_context="forkserver" if workers else None)
    n, n_after, t_first = 0, 0, None
    t = time.perf_counter()
    for _ in range(epochs):
        for batch in loader:
            k = len(batch["pixel_values"] if isinstance(batch, dict) else batch)
            n += k
            if t_first is None:
                t_first = time.perf_counter()
            else:
                n_after += k
    end = time.perf_counter()
    return n_after / (end - t_first), n / (end - t)


def bench_loader(run: Path, source: Path, workers: int) -> None:
    from aerialvla.vla.data import ImageBatches, ImagePreprocessor, open_runs
    from aerialvla.vla.tower import IMAGE_MEAN, IMAGE_STD

    index = open_runs([run])
    labels = index.labels
    plan = np.random.default_rng(0).permutation(labels.height)
    ours, ours_all = timed_epochs(ImageBatches(index.files, plan, 64, ImagePreprocessor(224, IMAGE_MEAN, IMAGE_STD)), workers)
    pairs = []
    for r in plan:
        traj, frame = labels["traj_id"][int(r)], int(labels["frame"][int(r)])
        pairs.append((source / traj / "frontcamera" / f"{frame:06d}.png", source / traj / "downcamera" / f"{frame:06d}.png"))
    floor, floor_all = timed_epochs(AeroVLAFloor(pairs, 64), workers)
    print(f"[loader: {labels.height} frames x 3 epochs, batch 64, {workers} workers; normalised float32 batches delivered]")
    print(f"  on-the-fly from the PNGs (AeroVLA way) {floor:8.1f} samples/s  ({floor_all:.1f} with worker start-up)")
    print(f"  shard loader (Parquet + JPEG)          {ours:8.1f} samples/s  ({ours_all:.1f} with worker start-up)   "
          f"ratio {ours / floor:.1f}x ({ours_all / floor_all:.1f}x) (goal >= 10x)")


def bench_features(run: Path, workers: int, out: Path) -> None:
    from aerialvla.vla.data import open_runs
    from aerialvla.vla.features import cached_features
    from aerialvla.vla.model import compact_model
    from aerialvla.vla.tokenizer import build_tokenizer
    from aerialvla.vla.training_config import resolve

    index = open_runs([run])
    model, pre = compact_model(resolve({}), build_tokenizer(index.labels.get_column("prompt").unique().sort().to_list()))
    t = time.perf_counter()
    feats = cached_features(model.model.vision_tower, index, pre, out, workers=workers, progress=False)
    dt = time.perf_counter() - t
    print(f"[feature extraction, EfficientNet-Lite0 224 px, {workers} worker processes x 1 thread]")
    print(f"  {len(feats) / dt:8.1f} frames/s  ({1000 * dt / len(feats):.1f} ms per frame, once per dataset)")


def bench_training(run: Path, steps: int, tmp: Path) -> None:
    """The real optimizer step (`Trainer.step`: collate, loss, backward, clipping, AdamW, warm-up and
    cosine schedule) on one fixed batch of training rows; the efficientnet tower's cached features
    are random (their values do not change the cost), the siglip tower's pixels decoded once."""
    from aerialvla.vla.data import RowReader, open_runs
    from aerialvla.vla.training import Trainer, _optimizer, lr_factor
    from aerialvla.vla.training_config import resolve

    index = open_runs([run])
    print(f"[training step (Trainer.step), batch 64, {steps} steps after 3 warm-up]")
    for tower in ("efficientnet-lite0", "siglip"):
        for threads in (1, 2):
            torch.set_num_threads(threads)
            cfg = resolve({"tower": tower, "threads": threads})
            trainer = Trainer(cfg, index, tmp / f"train-{tower}-{threads}", progress=False)
            model = trainer.model
            model.train()
            rows = np.random.default_rng(0).permutation(trainer.train_rows)[:cfg.batch_size]
            if cfg.cached_features:
                trainer.features = torch.randn(index.labels.height, 49, 1280).to(torch.float16)
                pixels = None
            else:
                pixels = trainer.preprocess(RowReader(index.files).images(rows))
            mb = cfg.micro_batch_size
            micro = [(rows[i * mb:(i + 1) * mb], None if pixels is None else pixels[i * mb:(i + 1) * mb])
                     for i in range(cfg.accumulation)]
            opt = _optimizer(model, cfg)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, steps + 3, cfg.warmup))
            for i in range(steps + 3):
                if i == 3:
                    t = time.perf_counter()
                trainer.step(opt, sched, micro)
            rate = steps * len(rows) / (time.perf_counter() - t)
            what = "cached features" if cfg.cached_features else "from scratch, live pixels"
            print(f"  {tower:<18} ({what:<25}) {threads} thread(s) {rate:8.1f} samples/s")


def bench_policy(run: Path, checkpoint: Path | None, tmp: Path, n: int) -> None:
    import pyarrow.parquet as pq

    from aerialvla.eval.registry import load_policy
    from aerialvla.policy import Observation
    from aerialvla.vla.checkpoint import save_checkpoint
    from aerialvla.vla.data import open_runs
    from aerialvla.vla.model import compact_model
    from aerialvla.vla.tokenizer import build_tokenizer
    from aerialvla.vla.training_config import resolve

    index = open_runs([run])
    if checkpoint is None:  # the default architecture, untrained: latency does not depend on the weights
        tok = build_tokenizer(index.labels.get_column("prompt").unique().sort().to_list())
        model, pre = compact_model(resolve({}), tok)
        checkpoint = save_checkpoint(tmp / "ckpt", model.eval(), tok, pre, {"kind": "compact", "preset": index.preset})
    rows = pq.read_table(index.files[0].path, columns=["image", "prompt", "hint"]).to_pylist()[:n]
    print(f"[policy step on CPU: {checkpoint.name}, {len(rows)} shard rows]")
    for threads in (1, 2):
        policy = load_policy(str(checkpoint), preset=index.preset)
        policy.threads = threads  # the policy's own default is one thread
        times = []
        for i, r in enumerate(rows):
            obs = Observation(step=i, image_jpeg=r["image"], prompt=r["prompt"], hint=r["hint"])
            t = time.perf_counter()
            policy.act(obs)
            times.append(1000 * (time.perf_counter() - t))
        times = times[3:]
        print(f"  {threads} thread(s): median {statistics.median(times):.1f} ms, p90 {np.percentile(times, 90):.1f} ms "
              f"(goal < 50 ms)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--policy-steps", type=int, default=60)
    ap.add_argument("--checkpoint", type=Path, help="a trained checkpoint folder for the latency figure")
    args = ap.parse_args()
    from aerialvla.formats.curation_config import resolve as curation_config
    from aerialvla.formats.run_manifest import header
    from aerialvla.sim.simulate import default_recording
    from pipeline.run_pipeline import run_pipeline
    from pipeline.stage import RunContext
    from stages import all_stages

    source = default_recording(ROOT / "data" / "embedded", progress=True)
    tmp = Path(tempfile.mkdtemp(prefix="aerialvla-bench-train-"))
    try:
        run = tmp / "run"
        cfg = curation_config({}) | {"name": "embedded"}
        hdr = header(name="embedded", source="data/embedded", license=cfg["dataset"]["license"], splits=None,
                     spawn_areas=None, config=cfg)  # a typed manifest: training opens only valid runs
        run_pipeline(all_stages(), RunContext(run, source.resolve(), cfg), workers=args.workers, progress=False,
                     header=hdr)
        print(f"{os.cpu_count()} cores; machine load average {os.getloadavg()[0]:.1f} at the start")
        bench_loader(run, source, args.workers)
        bench_features(run, args.workers, tmp / "features")
        bench_training(run, args.steps, tmp)
        bench_policy(run, args.checkpoint, tmp, args.policy_steps)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
