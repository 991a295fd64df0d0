"""Data-parallel training for real: `aerialvla-data torchrun --nproc-per-node 2 train ...` (gloo, two
CPU processes) against the same training in one process, the files only rank 0 may write, the
process-count rule of a resume, and a rank that dies or stops answering.

Which process writes is recorded by an audit hook (a sitecustomize.py put first on each launched
process's path): every open for writing, mkdir, rename, removal, by rank.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from vla_factory import TINY, tiny_base_config, tiny_config

from aerialvla.vla import training
from aerialvla.vla.data import open_runs, rank_rows
from aerialvla.vla.distributed import Peers, World
from aerialvla.vla.training import Trainer, TrainingRunError, train
from aerialvla.vla.training_config import resolve

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="reads /proc; ranks die with their launcher via prctl")

AUDIT = '''
import os, sys
_dir = os.environ.get("AERIALVLA_WRITE_AUDIT")
if _dir:
    _fd = os.open(os.path.join(_dir, f"rank-{os.environ.get('RANK', 'launcher')}-{os.getpid()}.txt"),
                  os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    _WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
    _PATHS = {"os.mkdir": 1, "os.rename": 2, "os.remove": 1, "os.rmdir": 1, "shutil.rmtree": 1, "os.truncate": 1}

    def _hook(event, args):
        if event == "open":
            path, mode, flags = args
            paths = [path] if (isinstance(mode, str) and set(mode) & set("wax+")) or (flags or 0) & _WRITE else []
        else:
            paths = list(args[:_PATHS.get(event, 0)])
        for p in paths:
            if isinstance(p, (str, bytes, os.PathLike)):
                os.write(_fd, f"{event} {os.path.abspath(os.fsdecode(p))}\\n".encode())

    sys.addaudithook(_hook)
'''


@pytest.fixture
def audit(tmp_path):
    """(environment for a launch, function: rank -> the paths it wrote)."""
    hook, log = tmp_path / "hook", tmp_path / "writes"
    hook.mkdir()
    log.mkdir()
    (hook / "sitecustomize.py").write_text(AUDIT)
    env = {**os.environ, "AERIALVLA_WRITE_AUDIT": str(log), "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(hook), *filter(None, [os.environ.get("PYTHONPATH")])])}

    def written(rank: int | str) -> list[str]:
        return [line.split(" ", 1)[1] for f in sorted(log.glob(f"rank-{rank}-*.txt")) for line in f.read_text().splitlines()]

    return env, written


def torchrun(*args, env):
    """`aerialvla-data torchrun --nproc-per-node 2 train ARGS --quiet`, to its end."""
    cmd = [sys.executable, "-m", "aerialvla.cli", "torchrun", "--nproc-per-node", "2", "train", *map(str, args), "--quiet"]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)


def config_file(tmp_path, name, **values):
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(values))
    return path


def weights(out: Path) -> dict[str, torch.Tensor]:
    ckpt = out / "checkpoint"
    return load_file(str(ckpt / ("model.safetensors" if (ckpt / "model.safetensors").exists() else "adapter_model.safetensors")))


def losses(out: Path) -> list[float]:
    return [m["loss"] for m in map(json.loads, (out / "metrics.jsonl").read_text().splitlines()) if "loss" in m]


def test_each_rank_gets_its_own_contiguous_part_of_every_batch():
    plan = np.random.default_rng(3).permutation(24)
    parts = [rank_rows(plan, 8, r, 2) for r in range(2)]
    assert parts[0].tolist() == [*plan[0:4], *plan[8:12], *plan[16:20]]
    assert parts[1].tolist() == [*plan[4:8], *plan[12:16], *plan[20:24]]
    four = [rank_rows(plan, 8, r, 4) for r in range(4)]
    for step in range(3):  # together, each step's rows are the step's batch of one process, in order
        assert np.concatenate([p[step * 2:(step + 1) * 2] for p in four]).tolist() == plan[step * 8:(step + 1) * 8].tolist()
    assert rank_rows(plan, 8, 0, 1).tolist() == plan.tolist()
    with pytest.raises(ValueError, match="cannot be split over 3 ranks"):
        rank_rows(plan, 8, 0, 3)


def test_a_batch_that_does_not_split_over_the_ranks_is_refused_before_any_work(tiny_run, tmp_path):
    index = open_runs([tiny_run])
    peers = Peers(World(rank=0, size=4), torch.device("cpu"))
    with pytest.raises(TrainingRunError, match="batch_size 8 cannot be split over 4 processes in micro-batches of 4: "
                                               "set micro_batch_size to a divisor of 2"):
        Trainer(tiny_config(), index, tmp_path, progress=False, peers=peers)
    with pytest.raises(TrainingRunError, match="batch_size 8 cannot be split over 3 processes: make it a multiple of 3"):
        Trainer(tiny_config(), index, tmp_path, progress=False, peers=Peers(World(rank=0, size=3), torch.device("cpu")))


def test_a_rank_reads_the_features_rank_0_cached_and_never_computes_them(tiny_run, trained, tmp_path):
    from aerialvla.vla.features import FeatureCacheError, cached_features
    from aerialvla.vla.model import compact_model
    from aerialvla.vla.tokenizer import build_tokenizer

    index = open_runs([tiny_run])
    model, pre = compact_model(tiny_config(), build_tokenizer(["x"]))
    tower = model.model.vision_tower
    cache = trained / "features"
    before = sorted((p, p.stat().st_mtime_ns) for p in cache.rglob("*"))
    read = cached_features(tower, index, pre, cache, workers=0, progress=False, compute=False)
    assert read.shape[0] == index.labels.height and sorted((p, p.stat().st_mtime_ns) for p in cache.rglob("*")) == before
    with pytest.raises(FeatureCacheError, match="are not all there: every rank must see the same OUT"):
        cached_features(tower, index, pre, tmp_path / "elsewhere", workers=0, progress=False, compute=False)
    assert not (tmp_path / "elsewhere").exists()


# Same global batch (8), the same optimizer steps. compact: micro-batches of 2, so one process adds
# four micro-batch gradients in turn and each rank two, the ranks' sums then summed: another order
# of float additions. lora: micro-batches of 4, one per rank, the same additions as one process.
# No clipping (grad_clip 1e3), so the optimizer's moments show the gradients' scale (AdamW's steps
# would not: they are the same for any constant multiple of the gradient).
CASES = {
    "compact": lambda base, features: dict(TINY, epochs=2.0, micro_batch_size=2, grad_clip=1e3,
                                           feature_cache=str(features)),
    "lora": lambda base, features: dict(tiny_base_config(base).to_dict(), lora_dropout=0.0, grad_clip=1e3,
                                        checkpoint_every=2, log_every=1),
}


def moments(out: Path) -> list[torch.Tensor]:
    state = torch.load(next(out.glob("state-*")) / "optim.pt", weights_only=True)["optimizer"]["state"]
    return [t for k in sorted(state) for t in (state[k]["exp_avg"], state[k]["exp_avg_sq"])]


@pytest.mark.parametrize("kind", sorted(CASES))
def test_two_processes_train_the_weights_one_process_trains(kind, tiny_run, tiny_base, trained, tmp_path, audit):
    env, written = audit
    values = CASES[kind](tiny_base, trained / "features")  # the features cached once for the session
    one = tmp_path / "one"
    train(resolve(values, base=kind == "lora"), [tiny_run], one, progress=False)
    two = tmp_path / "two"
    r = torchrun("--run", tiny_run, "--out", two, "--config", config_file(tmp_path, kind, **values), "--workers", 1, env=env)
    assert r.returncode == 0, r.stderr
    assert "2 processes, 4 samples each per step" in r.stderr and f"checkpoint {two / 'checkpoint'}" in r.stderr
    a, b = weights(one), weights(two)
    assert set(a) == set(b)
    # float32 sums in another order differ in the last bit (observed: 1.2e-7 here); 1e-5 is 1/300 of
    # one AdamW step (lr 3e-3): a real difference (a row seen twice or not at all, a lost micro-batch)
    # moves weights by about a step
    worst = max(float((a[k] - b[k]).abs().max()) for k in a)
    assert worst <= 1e-5, worst
    if kind == "lora":  # the same additions in the same order: the same bits
        assert worst == 0.0
    # summed, not averaged, over the ranks: the moments of one process's gradients, to 1e-4 of each
    # tensor's scale (observed: 3e-7; an average over 2 ranks would be off by half)
    pairs = list(zip(moments(one), moments(two), strict=True))
    assert pairs and all(float((x - y).abs().max()) <= 1e-4 * float(x.abs().max()) for x, y in pairs)
    assert losses(two) == pytest.approx(losses(one), rel=1e-5)  # rank 0 logs the whole batch's loss
    record = json.loads((two / "run.json").read_text())
    assert record["processes"] == 2 and "processes" not in json.loads((one / "run.json").read_text())
    assert json.loads((two / "checkpoint" / "aerialvla.json").read_text())["processes"] == 2
    listing = {p.relative_to(two).as_posix() for p in two.rglob("*")}
    assert listing == {p.relative_to(one).as_posix() for p in one.rglob("*")}
    ours = str(tmp_path.parent)  # every test folder of this session, the shared curated run's too
    assert [p for p in written(1) if p.startswith(ours)] == []  # rank 1 wrote nothing
    assert any(p.startswith(str(two / "checkpoint")) for p in written(0)) and any(
        p == str(two / "metrics.jsonl") for p in written(0))


def _crash_after(step: int):
    real = training.save_state

    def crash(out_dir, at, *args, **kwargs):
        real(out_dir, at, *args, **kwargs)
        if at == step:
            raise KeyboardInterrupt  # what a Ctrl-C between two steps leaves behind

    return crash


def test_resume_with_another_process_count_is_one_line_and_changes_nothing(tiny_run, trained, tmp_path, monkeypatch,
                                                                           audit):
    env, _ = audit
    out = tmp_path / "out"
    values = {**TINY, "feature_cache": str(trained / "features")}
    monkeypatch.setattr(training, "save_state", _crash_after(2))
    with pytest.raises(KeyboardInterrupt):
        train(resolve(values), [tiny_run], out, progress=False)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    r = torchrun("--run", tiny_run, "--out", out, "--config", config_file(tmp_path, "tiny", **values), "--workers", 1,
                 "--resume", env=env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: rank "), r.stderr
    assert f"--resume: the run in {out} trains on 1 process, this launch has 2: resume it with 1" in lines[0]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def _ranks(launcher: int) -> dict[int, int]:
    """rank -> pid of the training processes under `launcher` (read from /proc)."""
    found: dict[int, int] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            parent = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            environ = dict(kv.split("=", 1) for kv in (proc / "environ").read_text().split("\0") if "=" in kv)
        except (OSError, ValueError, IndexError):
            continue
        if parent == launcher and "RANK" in environ:
            found[int(environ["RANK"])] = int(proc.name)
    return found


def _start(tmp_path, env, run, *launcher, train_args=(), config=None, features=None):
    """A 2-process launch in a session of its own (the test can kill the launcher's group alone)."""
    config = config or config_file(tmp_path, "long", **{**TINY, "epochs": 40.0, "feature_cache": str(features)})
    cmd = [sys.executable, "-m", "aerialvla.cli", "torchrun", "--nproc-per-node", "2", *launcher, "train", "--run",
           str(run), "--out", str(tmp_path / "out"), "--config", str(config), "--workers", "1", "--quiet",
           *map(str, train_args)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _when_training(proc, out: Path, at_step: int = 2, limit: float = 120.0) -> dict[int, int]:
    t0 = time.monotonic()
    while not ((out / "state.json").is_file() and json.loads((out / "state.json").read_text())["step"] >= at_step):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < limit
        time.sleep(0.05)
    return _ranks(proc.pid)


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_rank_that_dies_stops_the_job_with_one_line_naming_it(tiny_run, trained, tmp_path, audit):
    proc = _start(tmp_path, audit[0], tiny_run, features=trained / "features")
    ranks = _when_training(proc, tmp_path / "out")
    assert sorted(ranks) == [0, 1]
    t0 = time.monotonic()
    os.kill(ranks[1], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 60
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    errors = [x for x in stderr.splitlines() if x.startswith("error:")]
    assert len(errors) == 1, stderr
    assert errors[0].startswith("error: rank 1 (local rank 1 on ") and " ended by SIGKILL;" in errors[0], errors[0]
    assert not _alive(ranks[0])  # no rank left behind


def _pending(pid: int, sig: int) -> bool:
    """Whether `sig` waits for delivery to the (stopped) process `pid`."""
    masks = [int(line.split()[1], 16) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
             if line.startswith(("SigPnd:", "ShdPnd:"))]
    return any(m >> (sig - 1) & 1 for m in masks)


def test_a_rank_that_stops_answering_fails_the_job_within_the_timeout(tiny_run, trained, tmp_path, audit):
    proc = _start(tmp_path, audit[0], tiny_run, train_args=["--collective-timeout", 3], features=trained / "features")
    ranks = _when_training(proc, tmp_path / "out")
    t0 = time.monotonic()
    os.kill(ranks[1], signal.SIGSTOP)  # alive, but answers nothing
    try:
        while _alive(ranks[0]):  # rank 0 gives up at its next collective
            assert time.monotonic() - t0 < 30, "rank 0 waited past its timeout"
            time.sleep(0.05)
        gave_up = time.monotonic() - t0
        while not _pending(ranks[1], signal.SIGTERM):  # torchrun then stops the rest
            assert time.monotonic() - t0 < 30
            time.sleep(0.05)
    finally:
        os.kill(ranks[1], signal.SIGCONT)  # a hung rank that still takes signals
    _, stderr = proc.communicate(timeout=60)
    assert 3 <= gave_up < 20, gave_up  # the 3 s timeout, plus the step it was in
    assert proc.returncode == 1, stderr
    errors = [x for x in stderr.splitlines() if x.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in stderr, stderr
    # rank 1 named either way: ended by torchrun's SIGTERM, or still running when torchrun collected
    # the failures (which of the two is torchrun's race, not ours)
    assert errors[0].startswith("error: rank 1 (local rank 1 on ") and "rank 0 lost the other ranks while " \
        in errors[0] and "did not answer within 3 s (Timed out" in errors[0], errors[0]
    assert (" ended by SIGTERM; rank 0 " in errors[0]
            or " had not ended when torchrun collected the failures (it did not answer); rank 0 " in errors[0]), errors[0]


@pytest.mark.slow
def test_a_two_process_run_killed_with_sigkill_resumes_to_the_same_weights(tiny_run, tmp_path, audit):
    env, _ = audit
    cfg = config_file(tmp_path, "tiny", **{**TINY, "epochs": 3.0, "checkpoint_every": 3})
    args = ["--run", tiny_run, "--config", cfg, "--workers", 1]
    whole = torchrun(*args, "--out", tmp_path / "a", env=env)
    assert whole.returncode == 0, whole.stderr
    b = tmp_path / "out"
    proc = _start(tmp_path, env, tiny_run, config=cfg)
    ranks = _when_training(proc, b, at_step=3)
    os.killpg(proc.pid, signal.SIGKILL)  # the launcher alone: its ranks run in sessions of their own ...
    proc.communicate()
    t0 = time.monotonic()
    while any(_alive(pid) for pid in ranks.values()):  # ... and die with it (PR_SET_PDEATHSIG)
        assert time.monotonic() - t0 < 10, "a rank outlived its launcher"
        time.sleep(0.05)
    done = torchrun(*args, "--out", b, "--resume", env=env)
    assert done.returncode == 0, done.stderr
    assert "resuming at step" in done.stderr
    wa, wb = weights(tmp_path / "a"), weights(b)
    assert set(wa) == set(wb) and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not list(b.glob(".*.tmp")) and len(list(b.glob("state-*"))) == 1


@pytest.mark.slow
def test_two_nodes_meeting_by_c10d_rendezvous_train_the_weights_one_process_trains(tiny_run, trained, tmp_path, audit):
    """Multi-node as a cluster runs it, both "nodes" on this machine: one launcher per node, each with
    one rank, meeting at a c10d rendezvous endpoint."""
    import socket

    env, written = audit
    values = {**TINY, "feature_cache": str(trained / "features")}
    train(resolve(values), [tiny_run], tmp_path / "one", progress=False)
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "aerialvla.cli", "torchrun", "--nnodes", "2", "--nproc-per-node", "1",
           "--rdzv-backend", "c10d", "--rdzv-endpoint", f"localhost:{port}", "--rdzv-id", "test", "train",
           "--run", str(tiny_run), "--out", str(tmp_path / "two"), "--config", str(config_file(tmp_path, "tiny", **values)),
           "--workers", "1", "--quiet"]
    nodes = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(n.communicate(timeout=400), n.returncode) for n in nodes]
    assert [code for _, code in results] == [0, 0], results
    a, b = weights(tmp_path / "one"), weights(tmp_path / "two")
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)  # one micro-batch per rank: the same sums
    assert json.loads((tmp_path / "two" / "run.json").read_text())["processes"] == 2
    assert [p for p in written(1) if p.startswith(str(tmp_path.parent))] == []
