"""The training loop: AdamW, warm-up then cosine, gradient clipping and accumulation, seeded,
with exact resume.

An output folder holds one training run:
    OUT/run.json          what the run is (config, runs and their manifest hashes, step count) and
                          whether it finished; a rerun or `--resume` is checked against it
    OUT/metrics.jsonl     one line per logged step (loss, lr, samples/s), per epoch (validation
                          loss) and the final validation figures
    OUT/state-NNNNNNN/    the latest resumable state (trained weights, optimizer, schedule, RNG,
                          step), pointed to by OUT/state.json; written whole, then pointed to
    OUT/features/         the frozen tower's cached features (`aerialvla.vla.features`)
    OUT/checkpoint/       the final checkpoint (`aerialvla.vla.checkpoint`)
    OUT/README.md + OUT/plots/   the training card

Exact resume: everything a step depends on is a function of (config, data, step): the epoch plan
is recomputed from the seed, the weights, optimizer moments, schedule and RNG come back from the
state. A run killed at any point (SIGKILL included) and resumed ends with the same weights as an
uninterrupted one (same machine, same thread count, same number of processes).

Data parallel (`aerialvla.vla.distributed`, launched by torchrun): each rank trains on its part of
every optimizer step's batch (`data.rank_rows`), the gradients are summed across the ranks, and
rank 0 alone writes OUT (it decides the run record, then shares it). The number of processes is
recorded (`processes` in run.json, absent for one) and a resume must use the same number.
"""

from __future__ import annotations

import json
import math
import pickle
import re
import shutil
import sys
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from aerialvla import __version__
from aerialvla.kernel.errors import AerialVLAError
from aerialvla.vla.card import write_card
from aerialvla.vla.checkpoint import save_checkpoint
from aerialvla.vla.data import (
    ImageBatches,
    RowReader,
    ShardIndex,
    collate,
    direction,
    epoch_plan,
    image_loader,
    open_runs,
    rank_rows,
    repeats,
    split_rows,
)
from aerialvla.vla.decoding import ActionGrammar, decode_actions
from aerialvla.vla.distributed import Peers, World, joined, rank_seed
from aerialvla.vla.features import cached_features
from aerialvla.vla.model import (
    base_model,
    compact_model,
    count_parameters,
    enable_gradient_checkpointing,
    freeze_for_training,
    image_inputs,
    llava_of,
    read_base_config,
    torch_threads,
    tower_dtype,
    weighted_loss,
)
from aerialvla.vla.tokenizer import Example, ExampleEncoder, build_tokenizer
from aerialvla.vla.training_config import TrainConfig, load_config_file, resolve
from aerialvla.vla.validation import majority, validate
from pipeline.atomic import remove_stale_temps, write_bytes_atomic, write_json_atomic

RUN_FILE = "run.json"
STATE_POINTER = "state.json"
STATE_NAME = re.compile(r"state-\d{7}")  # what save_state names a state folder
VAL_BATCH = 64
TIMING_STEPS = 4  # steps timed to turn --minutes into a step count


class TrainingRunError(AerialVLAError, ValueError):
    """The output folder holds another run, or `--resume` does not match the run there."""


@dataclass
class TrainReport:
    out: Path
    up_to_date: bool
    steps: int = 0
    resumed_from: int = 0
    samples_per_s: float | None = None
    validation: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0


# ------------------------------------------------------------------ the run folder


def _identity(cfg: TrainConfig, index: ShardIndex) -> dict[str, Any]:
    return {"config": cfg.identity(), "dataset": index.dataset_hash}


def _claim(out: Path, identity: dict[str, Any], *, resume: bool, force: bool,
           processes: int = 1) -> dict[str, Any] | None:
    """The run record already in `out` to continue (None: start fresh). Refuses, unless `force`,
    an out folder holding anything but this run, or an unfinished run of another process count."""
    record_path = out / RUN_FILE
    if out.exists() and not out.is_dir():
        raise TrainingRunError(f"--out {out} is a file, not a folder")
    if force:
        if out.exists():
            shutil.rmtree(out)
        return None
    if not out.exists() or {p.name for p in out.iterdir()} <= {"features"}:
        return None  # empty, or only a feature cache (it checks itself against the data)
    if not record_path.is_file():
        raise TrainingRunError(f"{out} holds files that are not a training run; choose another --out or pass --force")
    record = json.loads(record_path.read_text())
    if record.get("identity") != identity:
        what = ("config" if record.get("identity", {}).get("config") != identity["config"]
                else "dataset: other shard bytes or curation config")
        if resume:
            raise TrainingRunError(f"--resume: the run in {out} was trained with a different {what}; "
                                   "give the same config and runs, or --force to start over")
        raise TrainingRunError(f"{out} holds another training run (different {what}); choose another --out or pass --force")
    if record.get("complete"):
        return record
    if not resume:
        raise TrainingRunError(f"{out} holds an unfinished run of this config; pass --resume to continue it "
                               "or --force to start over")
    if record.get("processes", 1) != processes:
        had = record.get("processes", 1)
        raise TrainingRunError(f"--resume: the run in {out} trains on {had} process{'es' * (had != 1)}, this launch has "
                               f"{processes}: resume it with {had} (each rank's part of a batch and the order of the "
                               "gradient sums follow the count), or --force to start over")
    return record


# ------------------------------------------------------------------ schedule and state


def lr_factor(step: int, total: int, warmup: float) -> float:
    """Linear warm-up over the first `warmup` of the steps, then cosine to zero."""
    w = max(1, round(warmup * total)) if warmup > 0 else 0
    if step < w:
        return (step + 1) / w
    return 0.5 * (1.0 + math.cos(math.pi * (step - w) / max(1, total - w)))


def _optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.ndim >= 2]
    flat = [p for p in params if p.ndim < 2]  # biases and norms: no weight decay
    return torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay}, {"params": flat, "weight_decay": 0.0}],
                             lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8)


def _trainable(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.detach().contiguous() for n, p in model.named_parameters() if p.requires_grad}


def rank_rng(device: torch.device) -> dict[str, torch.Tensor]:
    """This rank's random state: torch's, and its own GPU's when it trains on one."""
    rng = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        rng["cuda"] = torch.cuda.get_rng_state(device)
    return rng


def save_state(out: Path, step: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
               scheduler: Any, extra: dict[str, Any], ranks_rng: list[dict[str, torch.Tensor]] | None = None) -> None:
    """The resumable state after `step` optimizer steps: a new folder, then the pointer, then the
    old folder goes (a kill at any moment leaves the pointer on a complete state). `ranks_rng`:
    every rank's random state (`rank_rng`) of a parallel run, in rank order."""
    folder = out / f"state-{step:07d}"
    tmp = out / f".state-{step:07d}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file(_trainable(model), str(tmp / "trainable.safetensors"))
    if ranks_rng is not None:
        rng: dict[str, Any] = {"ranks": ranks_rng}
    else:
        rng = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": rng}, tmp / "optim.pt")
    write_json_atomic(tmp / "progress.json", {"step": step, **extra})
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    write_json_atomic(out / STATE_POINTER, {"state": folder.name, "step": step})
    for old in out.glob("state-*"):
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)


def load_state(out: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any,
               world: World = World(), device: torch.device = torch.device("cpu")) -> dict[str, Any] | None:
    """The state OUT/state.json points to, loaded into the model, optimizer and schedule, with the
    random state of `world`'s rank (None: no state yet). The pointer may only name a state folder
    of OUT, and optim.pt is read with the safe unpickler (tensors and plain values), so a crafted
    state cannot run code or read another folder; a damaged one is a TrainingRunError."""
    pointer = out / STATE_POINTER
    if not pointer.is_file():
        return None
    try:
        name = json.loads(pointer.read_text()).get("state")
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        raise TrainingRunError(f"{pointer} is not a state pointer; pass --force to start over") from None
    if not (isinstance(name, str) and STATE_NAME.fullmatch(name)):
        raise TrainingRunError(f"{pointer} names {name!r}, not a state folder of {out} (state-NNNNNNN); "
                               "pass --force to start over")
    folder = out / name
    params = dict(model.named_parameters())
    try:
        weights = load_file(str(folder / "trainable.safetensors"))
        saved = torch.load(folder / "optim.pt", weights_only=True)
        with torch.no_grad():
            for key, value in weights.items():
                params[key].copy_(value)
        optimizer.load_state_dict(saved["optimizer"])
        scheduler.load_state_dict(saved["scheduler"])
        rng = saved["rng"]
        if world.parallel:
            if len(rng.get("ranks", ())) != world.size:
                raise ValueError(f"it holds the random state of {len(rng.get('ranks', ())) or 1} rank(s), not {world.size}")
            mine = rng["ranks"][world.rank]
            torch.set_rng_state(mine["torch"])
            if "cuda" in mine and device.type == "cuda":
                torch.cuda.set_rng_state(mine["cuda"], device)
        else:
            torch.set_rng_state(rng["torch"])
            if "cuda" in rng and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(rng["cuda"])
        progress = json.loads((folder / "progress.json").read_text())
        return {"step": int(progress["step"]), "ce": float(progress["ce"]), "tokens": int(progress["tokens"])}
    except pickle.UnpicklingError:
        raise TrainingRunError(f"cannot resume from {folder} (optim.pt holds more than tensors and plain values); "
                               "pass --force to start over") from None
    except (OSError, SafetensorError, KeyError, TypeError, ValueError, RuntimeError) as e:
        detail = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise TrainingRunError(f"cannot resume from {folder} ({detail}); pass --force to start over") from None


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop lines a killed run logged after the state it resumes from."""
    if not path.is_file():
        return
    keep = [line for line in path.read_text().splitlines() if line and json.loads(line).get("step", 0) <= step]
    write_bytes_atomic(path, ("\n".join(keep) + "\n").encode() if keep else b"")


# ------------------------------------------------------------------ the loop


def training_device(cfg: TrainConfig, world: World) -> torch.device:
    """A LoRA run trains on this rank's GPU when there is one; the compact model on the CPU."""
    return torch.device("cuda", world.local_rank) if cfg.model == "base" and torch.cuda.is_available() else torch.device("cpu")


class Trainer:
    """Everything one run (one rank of a parallel run) needs: data, model, examples, images;
    `step()` runs one optimizer step.

    `bf16` (autocast, and the frozen base weights stored in bf16) and `checkpointing` (gradient
    checkpointing) default to on for a GPU, off on the CPU; the tests turn them on on the CPU."""

    def __init__(self, cfg: TrainConfig, index: ShardIndex, out: Path, *, progress: bool, peers: Peers | None = None,
                 bf16: bool | None = None, checkpointing: bool | None = None) -> None:
        self.cfg, self.index, self.out, self.progress = cfg, index, out, progress
        self.peers = peers or Peers(World(), training_device(cfg, World()))
        self.world, self.device = self.peers.world, self.peers.device
        gpu = self.device.type == "cuda"
        self.bf16 = gpu if bf16 is None else bf16
        self.checkpointing = gpu if checkpointing is None else checkpointing
        n = self.world.size
        if cfg.batch_size % (cfg.micro_batch_size * n):
            raise TrainingRunError(f"batch_size {cfg.batch_size} cannot be split over {n} processes in micro-batches of "
                                   f"{cfg.micro_batch_size}: set micro_batch_size to a divisor of {cfg.batch_size // n}"
                                   if cfg.batch_size % n == 0 else
                                   f"batch_size {cfg.batch_size} cannot be split over {n} processes: make it a multiple of {n}")
        self.accumulation = cfg.accumulation // n  # micro-batches per rank and optimizer step
        self.train_rows, self.val_groups = split_rows(index.labels, cfg.val_fraction, cfg.seed)
        if not len(self.train_rows):
            raise TrainingRunError("no training rows: the runs hold no 'train' split frames outside the held-out trajectories")
        labels = index.labels
        self.prompts = labels.get_column("prompt").to_list()
        self.actions = labels.get_column("action_text").to_list()
        self.is_turn = direction(labels.get_column("bin_dpsi").to_numpy()) != 0
        if cfg.model == "compact":
            tokenizer = build_tokenizer(labels[self.train_rows.tolist()].get_column("prompt").unique().sort().to_list())
            model, preprocess = compact_model(cfg, tokenizer)
            freeze_for_training(model, cfg)
            self.kind = "compact"
        else:
            model, tokenizer, preprocess = base_model(Path(cfg.base), cfg, device=self.device,  # type: ignore[arg-type]
                                                      bf16=self.bf16)
            self.kind = "lora"
        if self.checkpointing:
            enable_gradient_checkpointing(model)
        self.model, self.tokenizer, self.preprocess = model, tokenizer, preprocess
        llava = llava_of(model)
        self.encoder = ExampleEncoder(tokenizer, llava.config.image_token_id, llava.config.image_seq_length)
        self._examples: dict[int, Example] = {}
        if cfg.run_weights and len(cfg.run_weights) != len(index.runs):
            raise TrainingRunError(f"run_weights has {len(cfg.run_weights)} weight(s) for {len(index.runs)} run(s) "
                                   f"({', '.join(index.runs)}): give one per --run, in order")
        self.counts = repeats(labels, self.train_rows, cfg.repeat_turn, cfg.repeat_land, cfg.run_weights,
                              [index.run_rows[r] for r in index.runs], cfg.seed)
        self.samples_per_epoch = int(self.counts.sum())
        self.steps_per_epoch = self.samples_per_epoch // cfg.batch_size
        if self.steps_per_epoch < 1:
            raise TrainingRunError(f"an epoch holds {self.samples_per_epoch} samples, fewer than one batch of {cfg.batch_size}")
        self.features: torch.Tensor | None = None
        self._reader: RowReader | None = None

    # -- data

    def example(self, row: int) -> Example:
        e = self._examples.get(row)
        if e is None:
            e = self._examples[row] = self.encoder.encode(self.prompts[row], self.actions[row])
        return e

    def prepare_features(self) -> None:
        """The cached features; in a parallel run rank 0 computes the missing ones, the others then read them."""
        if self.cfg.cached_features:
            folder = Path(self.cfg.feature_cache) if self.cfg.feature_cache else self.out / "features"

            def read(compute: bool) -> torch.Tensor:
                return cached_features(self.model.model.vision_tower, self.index, self.preprocess, folder,
                                       workers=self.cfg.workers, progress=self.progress, compute=compute)

            features = read(True) if self.world.main else None
            self.peers.barrier("waiting for rank 0's feature extraction")
            self.features = read(False) if features is None else features

    def images(self, rows: np.ndarray, pixel_values: torch.Tensor | None = None) -> dict[str, Any]:
        if self.features is not None:
            picked = self.features[torch.as_tensor(np.array(rows, dtype=np.int64))]
            return image_inputs(self.model, features=picked.to(self.device))
        if pixel_values is None:
            if self._reader is None:
                self._reader = RowReader(self.index.files)
            pixel_values = self.preprocess(self._reader.images(rows))
        return image_inputs(self.model, pixel_values=pixel_values.to(self.device, tower_dtype(self.model)))

    def plan(self, epoch: int) -> np.ndarray:
        """This rank's rows of `epoch`, in order (every row of the epoch with one process)."""
        p = epoch_plan(self.index.labels, self.train_rows, self.counts, seed=self.cfg.seed, epoch=epoch,
                       buffer=self.cfg.shuffle_buffer)
        p = p[: self.steps_per_epoch * self.cfg.batch_size]
        return rank_rows(p, self.cfg.batch_size, self.world.rank, self.world.size) if self.world.parallel else p

    def batch(self, rows: np.ndarray) -> dict[str, torch.Tensor]:
        weights = np.where(self.is_turn[rows], self.cfg.turn_dpsi_weight, 1.0)
        b = collate([self.example(int(r)) for r in rows], self.tokenizer.pad_token_id, weights.tolist())
        return {k: v.to(self.device) for k, v in b.items()}

    def micro_batches(self, epoch: int, start_step: int):
        """(rows, pixel values or None) micro-batches of `epoch` from optimizer step `start_step` on."""
        plan = self.plan(epoch)
        mb = self.cfg.micro_batch_size
        first = start_step * self.accumulation
        if self.features is not None:
            for i in range(first, len(plan) // mb):
                yield plan[i * mb:(i + 1) * mb], None
            return
        loader = image_loader(ImageBatches(self.index.files, plan, mb, self.preprocess), self.cfg.workers, start=first)
        for b in loader:
            yield b["rows"].numpy(), b["pixel_values"]

    # -- one step

    def step(self, optimizer: torch.optim.Optimizer, scheduler: Any,
             micro: list[tuple[np.ndarray, torch.Tensor | None]]) -> tuple[float, int]:
        """One optimizer step over this rank's micro-batches: (summed label-token cross-entropy, label
        tokens), of the whole batch (every rank's part) in a parallel run."""
        batches = [self.batch(rows) for rows, _ in micro]
        total = float(sum(b["weights"][:, 1:].sum().item() for b in batches))
        if self.peers.parallel:  # every rank divides by the whole batch's weight, so the sum is the gradient
            total = self.peers.sum([total])[0]
        ce_sum, tokens = 0.0, 0
        autocast = torch.autocast(self.device.type, dtype=torch.bfloat16) if self.bf16 else nullcontext()
        for (rows, pixels), b in zip(micro, batches):
            with autocast:
                loss, ce = weighted_loss(self.model, b, self.images(rows, pixels), total)
            loss.backward()
            ce_sum += float(ce)
            tokens += int((b["targets"][:, 1:] != -100).sum())
        trained = [p for p in self.model.parameters() if p.requires_grad]
        if self.peers.parallel:
            self.peers.sum_gradients(trained)
            ce_sum, summed_tokens = self.peers.sum([ce_sum, tokens])
            tokens = int(summed_tokens)
        torch.nn.utils.clip_grad_norm_(trained, self.cfg.grad_clip)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad(set_to_none=True)
        return ce_sum, tokens

    @torch.no_grad()
    def val_loss(self, rows: np.ndarray) -> float | None:
        """Mean label-token cross-entropy (teacher forced) over `rows`; in a parallel run each rank
        takes every n-th chunk of VAL_BATCH rows (the chunks one process would form)."""
        if not len(rows):
            return None
        self.model.eval()
        ce_sum, tokens = 0.0, 0
        for k, i in enumerate(range(0, len(rows), VAL_BATCH)):
            if k % self.world.size != self.world.rank:
                continue
            chunk = rows[i:i + VAL_BATCH]
            b = self.batch(chunk)
            _, ce = weighted_loss(self.model, b, self.images(chunk), 1.0)
            ce_sum += float(ce)
            tokens += int((b["targets"][:, 1:] != -100).sum())
        self.model.train()
        if self.peers.parallel:
            ce_sum, summed_tokens = self.peers.sum([ce_sum, tokens])
            tokens = int(summed_tokens)
        return ce_sum / max(tokens, 1)


def _log(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def total_steps(cfg: TrainConfig, steps_per_epoch: int, seconds_per_step: float | None) -> int:
    if cfg.minutes is not None:
        assert seconds_per_step is not None
        return max(1, int(cfg.minutes * 60.0 / seconds_per_step))
    return max(1, math.ceil(cfg.epochs * steps_per_epoch))


def _time_steps(trainer: Trainer) -> float:
    """Seconds per optimizer step, timed on a throw-away copy of the optimizer (the weights are
    restored afterwards, so the run itself does not depend on the timing)."""
    saved = {n: p.detach().clone() for n, p in trainer.model.named_parameters() if p.requires_grad}
    rng = torch.get_rng_state()
    opt = _optimizer(trainer.model, trainer.cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    it = trainer.micro_batches(0, 0)
    acc = trainer.accumulation
    trainer.step(opt, sched, [next(it) for _ in range(acc)])  # warm-up, not timed
    t0 = time.perf_counter()
    for _ in range(TIMING_STEPS):
        trainer.step(opt, sched, [next(it) for _ in range(acc)])
    per_step = (time.perf_counter() - t0) / TIMING_STEPS
    params = dict(trainer.model.named_parameters())
    with torch.no_grad():
        for n, v in saved.items():
            params[n].copy_(v)
    torch.set_rng_state(rng)
    return per_step


@dataclass(frozen=True)
class TrainOptions:
    """The `train` command's options: the runs to train on (none: make train's recipe), the
    command line's overrides of the training config, the output folder."""

    runs: tuple[Path, ...]
    out: Path
    model: str
    base: Path | None
    config: Path | None  # a TOML or JSON file of training config keys
    epochs: float | None
    minutes: float | None
    batch_size: int | None
    seed: int | None
    resume: bool
    force: bool
    rounds: int | None  # make train's recipe only
    beta: float | None  # make train's recipe only
    workers: int
    progress: bool


def training_config(options: TrainOptions) -> TrainConfig:
    """The config the options train with: the config file's keys, then the command line's. A
    --batch-size the preset's micro-batch does not divide is one micro-batch (no accumulation),
    unless the file sets micro_batch_size."""
    overrides = load_config_file(options.config) if options.config else {}
    if options.base is not None:
        overrides["base"] = str(options.base)
    for key, value in (("epochs", options.epochs), ("minutes", options.minutes), ("seed", options.seed)):
        if value is not None:
            overrides[key] = value
    if options.epochs is not None:
        overrides["minutes"] = None
    if options.batch_size is not None:
        overrides["batch_size"] = options.batch_size
        if "micro_batch_size" not in overrides:
            micro = resolve({}, base=bool(overrides.get("base"))).micro_batch_size
            overrides["micro_batch_size"] = micro if options.batch_size % micro == 0 else options.batch_size
    overrides["workers"] = options.workers
    return resolve(overrides, base=bool(overrides.get("base")))


def train(cfg: TrainConfig, runs: list[Path], out: Path, *, resume: bool = False, force: bool = False,
          progress: bool = True, log: Callable[[str], None] | None = None, world: World = World()) -> TrainReport:
    """Train `cfg` on the curated `runs` into `out` (see the module docstring), on `cfg.threads`
    CPU threads (the caller's setting is restored afterwards); as rank `world.rank` of
    `world.size` when parallel (rank 0 alone writes, logs and shows progress)."""
    with torch_threads(cfg.threads), joined(world, training_device(cfg, world)) as peers:
        return _train(cfg, runs, out, resume=resume, force=force, progress=progress and world.main,
                      log=log if world.main else None, peers=peers)


def _train(cfg: TrainConfig, runs: list[Path], out: Path, *, resume: bool, force: bool, progress: bool,
           log: Callable[[str], None] | None, peers: Peers) -> TrainReport:
    say = log or (lambda msg: None)
    world = peers.world
    t_start = time.monotonic()
    out = Path(out)
    index = open_runs(runs)
    if cfg.model == "base":
        read_base_config(Path(cfg.base))  # type: ignore[arg-type]  # before anything is written
    identity = _identity(cfg, index)
    record = peers.decide(lambda: _claim(out, identity, resume=resume, force=force, processes=world.size))
    if record is not None and record.get("complete"):
        return TrainReport(out, up_to_date=True, steps=record["total_steps"], validation=record.get("validation", {}))
    if world.main:
        out.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(out)
    torch.manual_seed(cfg.seed)
    trainer = Trainer(cfg, index, out, progress=progress, peers=peers)
    params = count_parameters(trainer.model)
    say(f"model {trainer.kind}: {params['trainable']:,} trainable of {params['total']:,} parameters; "
        f"{len(trainer.train_rows)} training frames ({trainer.samples_per_epoch} samples per epoch with oversampling), "
        f"validation: " + ", ".join(f"{k} {len(v)}" for k, v in trainer.val_groups.items())
        + (f"; {world.size} processes, {cfg.batch_size // world.size} samples each per step" if world.parallel else ""))
    trainer.prepare_features()
    if record is None:
        per_step = _time_steps(trainer) if cfg.minutes is not None else None  # every rank: the steps are collective

        def fresh_record() -> dict[str, Any]:  # rank 0's timing decides the step count
            r = {"identity": identity, "config": cfg.to_dict(), "runs": index.manifests, "preset": index.preset,
                 "total_steps": total_steps(cfg, trainer.steps_per_epoch, per_step),
                 "steps_per_epoch": trainer.steps_per_epoch, "complete": False, "toolkit": __version__}
            if world.parallel:
                r["processes"] = world.size
            write_json_atomic(out / RUN_FILE, r)
            return r

        record = peers.decide(fresh_record)
    steps = int(record["total_steps"])
    model = trainer.model
    model.train()
    optimizer = _optimizer(model, cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, steps, cfg.warmup))
    if world.rank:  # the ranks built the same model; from here each draws its own dropout masks
        torch.manual_seed(rank_seed(cfg.seed, world.rank))
    progress_state = load_state(out, model, optimizer, scheduler, world, trainer.device) or {"step": 0, "ce": 0.0, "tokens": 0}
    trained = [p for p in model.parameters() if p.requires_grad]
    peers.broadcast_parameters(trained)
    start = int(progress_state["step"])
    metrics = out / "metrics.jsonl"
    if world.main:
        _truncate_metrics(metrics, start)
    if start:
        say(f"resuming at step {start} of {steps}")
    bar = tqdm(total=steps, initial=start, desc="train", unit="step", disable=not progress, file=sys.stderr)
    ce_acc, tok_acc = float(progress_state["ce"]), int(progress_state["tokens"])
    t_log, samples_log = time.perf_counter(), 0
    t_loop, samples_loop = time.perf_counter(), 0
    step = start
    spe = trainer.steps_per_epoch
    while step < steps:
        epoch = step // spe
        it = trainer.micro_batches(epoch, step % spe)
        while step < steps and step // spe == epoch:
            micro = [next(it) for _ in range(trainer.accumulation)]
            ce, tok = trainer.step(optimizer, scheduler, micro)
            step += 1
            ce_acc, tok_acc = ce_acc + ce, tok_acc + tok
            samples_log += cfg.batch_size
            samples_loop += cfg.batch_size
            bar.update(1)
            if step % cfg.log_every == 0 or step == steps:
                now = time.perf_counter()
                rate = samples_log / max(now - t_log, 1e-9)
                if world.main:
                    _log(metrics, {"step": step, "epoch": step / spe, "samples": step * cfg.batch_size,
                                   "loss": ce_acc / max(tok_acc, 1), "lr": scheduler.get_last_lr()[0],
                                   "samples_per_s": rate})
                bar.set_postfix(loss=f"{ce_acc / max(tok_acc, 1):.3f}", rate=f"{rate:.0f}/s")
                ce_acc, tok_acc, t_log, samples_log = 0.0, 0, now, 0
            if step % spe == 0 or step == steps:
                vl = {k: trainer.val_loss(v) for k, v in trainer.val_groups.items()}
                if world.main:
                    _log(metrics, {"step": step, "epoch": step / spe, "val_loss": vl})
            if step % cfg.checkpoint_every == 0 or step == steps:
                ranks_rng = peers.gather(rank_rng(trainer.device)) if world.parallel else None
                if world.main:
                    save_state(out, step, model, optimizer, scheduler, {"ce": ce_acc, "tokens": tok_acc}, ranks_rng)
    bar.close()
    loop_s = time.perf_counter() - t_loop
    rate = samples_loop / loop_s if samples_loop else None
    if not world.main:  # validation, the checkpoint and the card are rank 0's
        return TrainReport(out, up_to_date=False, steps=steps, resumed_from=start, samples_per_s=rate,
                           wall_s=time.monotonic() - t_start)
    validation = final_validation(trainer)
    _log(metrics, {"step": steps, "validation": validation})
    meta = {"kind": trainer.kind, "preset": index.preset, "inputs": index.inputs.record(), "base": cfg.base,
            "runs": index.manifests, "dataset_hash": index.dataset_hash, "training_config": cfg.to_dict(), "steps": steps,
            "parameters": params, "validation": validation, "toolkit": __version__,
            "frames": {"train": int(len(trainer.train_rows)), **{k: int(len(v)) for k, v in trainer.val_groups.items()}}}
    if world.parallel:
        meta["processes"] = world.size
    model.eval()
    save_checkpoint(out / "checkpoint", model, trainer.tokenizer, trainer.preprocess, meta)
    record.update(complete=True, validation=validation, samples_per_s=rate)
    write_json_atomic(out / RUN_FILE, record)
    write_card(out, record, meta)
    return TrainReport(out, up_to_date=False, steps=steps, resumed_from=start, samples_per_s=rate,
                       validation=validation, wall_s=time.monotonic() - t_start)


def final_validation(trainer: Trainer) -> dict[str, Any]:
    """Figures of every validation group (`aerialvla.vla.validation`), decoded with the config's rule
    (the one the checkpoint flies with)."""
    model, cfg = trainer.model, trainer.cfg
    model.eval()
    llava = llava_of(model)
    grammar = ActionGrammar(trainer.tokenizer, llava.config.text_config.vocab_size)
    base = majority(trainer.index.labels[trainer.train_rows.tolist()])
    bar = tqdm(desc="validate", unit="frame", disable=not trainer.progress, file=sys.stderr)

    def predict(prompts: list[str], rows: np.ndarray) -> list[str]:
        out: list[str] = []
        for i in range(0, len(prompts), VAL_BATCH):
            ids = [trainer.encoder.prompt_ids(p) for p in prompts[i:i + VAL_BATCH]]
            out += decode_actions(model, ids, trainer.images(rows[i:i + VAL_BATCH]), grammar,
                                  trainer.tokenizer.pad_token_id, cfg.decode)
            bar.update(len(ids))
        return out

    result: dict[str, Any] = {}
    for name, rows in trainer.val_groups.items():
        if cfg.max_val_frames is not None and len(rows) > cfg.max_val_frames:
            rows = np.sort(np.random.default_rng([cfg.seed, 0x7A2]).choice(rows, cfg.max_val_frames, replace=False))
        result[name] = validate(trainer.index.labels[rows.tolist()], predict, base)
    bar.close()
    return result


