"""Data-parallel training over several processes (launched by torchrun): which rank this process
is, the process group, and the few collectives training needs.

A process is a rank of a parallel run when torchrun's environment says so (WORLD_SIZE > 1, RANK,
LOCAL_RANK). With one process (no torchrun, or torchrun with one) nothing here talks to anyone:
no process group is made and every collective is the identity, so the single-process run is the
one it always was, byte for byte.

Every rank holds the same weights and optimizer state: each computes its part of the batch's loss
divided by the whole batch's label weight, the gradients are summed (not averaged) across ranks,
and every rank then takes the same optimizer step on the same sum: the gradient one process would
have computed, up to the order of float additions.

Failures never hang: every collective waits at most `World.timeout_s`; a rank that gives up
reports one line through torchrun's error file (`report_failure`) and exits with
`LOST_PEERS_EXIT` when it lost the others, 2 for bad input.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, TypeVar

import orjson
import torch
import torch.distributed as dist

from aerialvla.kernel.errors import AerialVLAError
from pipeline.atomic import write_bytes_atomic

DEFAULT_TIMEOUT_S = 1800.0  # torch's own default for gloo; long enough for rank 0's feature extraction
LOST_PEERS_EXIT = 3  # a rank that stopped because another one did: never the root cause
BUCKET_ELEMENTS = 1 << 24  # per all-reduce (64 MiB of float32): bounds the memory the flat copies take
T = TypeVar("T")


class DistributedError(AerialVLAError, RuntimeError):
    """A parallel run cannot go on: the environment is not a usable torchrun launch, or a collective
    failed (another rank died, or did not answer within the timeout)."""


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0
    timeout_s: float = DEFAULT_TIMEOUT_S

    @property
    def main(self) -> bool:
        """Rank 0: the only one that writes (run record, metrics, states, checkpoint, card)."""
        return self.rank == 0

    @property
    def parallel(self) -> bool:
        return self.size > 1


def world_from_env(timeout_s: float | None = None) -> World:
    """This process's place in a torchrun launch (a single process when there is none); collectives
    wait `timeout_s` (None: DEFAULT_TIMEOUT_S)."""
    timeout_s = DEFAULT_TIMEOUT_S if timeout_s is None else float(timeout_s)
    env = os.environ
    try:
        size = int(env.get("WORLD_SIZE", "1"))
        if size <= 1:
            return World(timeout_s=timeout_s)
        rank, local = int(env["RANK"]), int(env["LOCAL_RANK"])
    except (KeyError, ValueError) as e:
        raise DistributedError(f"WORLD_SIZE, RANK and LOCAL_RANK must be integers set by torchrun ({e})") from None
    if not 0 <= rank < size:
        raise DistributedError(f"RANK {rank} is outside WORLD_SIZE {size}")
    if not (timeout_s > 0 and timeout_s < float("inf")):
        raise DistributedError(f"the collective timeout must be a positive number of seconds, got {timeout_s}")
    return World(rank, size, local, timeout_s)


def rank_seed(seed: int, rank: int) -> int:
    """The torch seed of rank `rank` > 0 once the (identical) model is built, so dropout draws
    differ between ranks; rank 0 keeps the single-process stream."""
    return int.from_bytes(hashlib.sha256(f"aerialvla-rank/{seed}/{rank}".encode()).digest()[:8], "little")


def _detail(e: BaseException) -> str:
    """The first sentence of a backend error, without gloo's source-location prefix."""
    line = (str(e).strip().splitlines() or [type(e).__name__])[0]
    line = re.sub(r"^\[[^\]]*\]\s*", "", line)
    return line.split(". ")[0].rstrip(".")


class Peers:
    """The collectives training uses, on `device` tensors (NCCL on GPUs, gloo on CPU). With one
    process every method returns its input untouched."""

    def __init__(self, world: World, device: torch.device) -> None:
        self.world, self.device = world, device

    @property
    def parallel(self) -> bool:
        return self.world.parallel

    def _collective(self, what: str, op: Callable[[], Any]) -> Any:
        try:
            return op()
        except RuntimeError as e:  # DistBackendError and the store's errors are RuntimeErrors
            raise DistributedError(f"lost the other ranks while {what}: another rank stopped, or did not answer "
                                   f"within {self.world.timeout_s:g} s ({_detail(e)})") from None

    def sum(self, values: Sequence[float]) -> list[float]:
        """`values` summed over the ranks (float64)."""
        if not self.parallel:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        self._collective("summing the batch figures", lambda: dist.all_reduce(t))
        return t.tolist()

    def sum_gradients(self, params: Sequence[torch.Tensor]) -> None:
        """Each parameter's gradient replaced by its sum over the ranks. A parameter without a
        gradient on this rank takes part as zeros (another rank may have one)."""
        if not self.parallel:
            return
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        self._flat("summing the gradients", [p.grad for p in params], lambda flat: dist.all_reduce(flat))

    def broadcast_parameters(self, params: Sequence[torch.Tensor]) -> None:
        """Rank 0's values of `params` on every rank: one start, whatever each machine's kernels
        made of the seeded initialisation."""
        if not self.parallel:
            return
        with torch.no_grad():
            self._flat("sharing rank 0's weights", list(params), lambda flat: dist.broadcast(flat, src=0))

    def _flat(self, what: str, tensors: list[torch.Tensor], op: Callable[[torch.Tensor], Any]) -> None:
        """`op` on flat copies of `tensors`, bucket by bucket (one dtype per bucket), then copied back."""
        bucket: list[torch.Tensor] = []
        size = 0

        def flush() -> None:
            flat = torch.cat([t.reshape(-1) for t in bucket])
            self._collective(what, lambda: op(flat))
            offset = 0
            for t in bucket:
                t.copy_(flat[offset:offset + t.numel()].view_as(t))
                offset += t.numel()

        for t in tensors:
            if bucket and (t.dtype != bucket[0].dtype or size + t.numel() > BUCKET_ELEMENTS):
                flush()
                bucket, size = [], 0
            bucket.append(t)
            size += t.numel()
        if bucket:
            flush()

    def decide(self, fn: Callable[[], T]) -> T:
        """`fn()` run on rank 0 alone, its result given to every rank. An AerialVLAError it raises
        is raised on every rank, so no rank waits for one that gave up."""
        if not self.parallel:
            return fn()
        box: list[Any] = [None]
        if self.world.main:
            try:
                box[0] = ("ok", fn())
            except AerialVLAError as e:
                box[0] = ("error", e)
        self._collective("waiting for rank 0", lambda: dist.broadcast_object_list(box, src=0))
        kind, value = box[0]
        if kind == "error":
            raise value
        return value

    def gather(self, obj: T) -> list[T]:
        """Every rank's `obj`, in rank order, on every rank."""
        if not self.parallel:
            return [obj]
        out: list[Any] = [None] * self.world.size
        self._collective("gathering the ranks' states", lambda: dist.all_gather_object(out, obj))
        return out

    def barrier(self, what: str) -> None:
        """Wait until every rank got here (an all-reduce on `device`: a barrier either backend runs)."""
        if self.parallel:
            self._collective(what, lambda: dist.all_reduce(torch.zeros(1, device=self.device)))


@contextmanager
def joined(world: World, device: torch.device) -> Iterator[Peers]:
    """The process group for the duration: NCCL when `device` is a GPU, else gloo, with
    `world.timeout_s` on every collective. Left without a teardown when the body fails (a broken
    group's teardown can wait on the rank that broke it; the process exits anyway)."""
    if not world.parallel:
        yield Peers(world, device)
        return
    if device.type == "cuda":
        torch.cuda.set_device(device)
    try:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=timedelta(seconds=world.timeout_s))
    except (RuntimeError, ValueError) as e:
        raise DistributedError(f"cannot join the other {world.size - 1} rank(s) ({_detail(e)})") from None
    yield Peers(world, device)
    dist.destroy_process_group()


def die_with_parent() -> None:
    """Have Linux SIGKILL this process when the launcher that started it dies: a launcher killed
    with SIGKILL cannot stop its ranks, and a rank left running would go on training and writing."""
    if sys.platform != "linux":
        return
    parent = os.getppid()
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the launcher died before the request was in place
        os._exit(LOST_PEERS_EXIT)


def report_failure(world: World, message: str) -> None:
    """A rank's one-line failure for its launcher: written to torchrun's error file (torchrun's
    report and `aerialvla-data torchrun`'s one line show it); on stderr, naming the rank, when no
    torchrun agent started this process."""
    path = os.environ.get("TORCHELASTIC_ERROR_FILE")
    if not path:
        print(f"error: rank {world.rank}: {message}", file=sys.stderr)
        return
    # the layout torch's ErrorHandler writes; the "traceback" torchrun prints is this one line
    record = {"message": {"message": message, "extraInfo": {"py_callstack": message, "timestamp": str(int(time.time()))}}}
    write_bytes_atomic(Path(path), orjson.dumps(record), durable=False)
