"""Exact resume for real: `aerialvla-data train` killed with SIGKILL (during feature extraction,
then during training) and rerun with --resume ends with the same weights as an uninterrupted run."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from safetensors.torch import load_file
from vla_factory import TINY

pytestmark = pytest.mark.slow


def _cmd(run, out, cfg, *extra):
    return [sys.executable, "-m", "aerialvla.cli", "train", "--run", str(run), "--out", str(out), "--config", str(cfg),
            "--quiet", "--workers", "1", *extra]


def _kill_when(cmd, ready, timeout=300.0):
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while not ready():
        assert proc.poll() is None, "the run finished before the kill point"
        assert time.monotonic() - t0 < timeout
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_sigkill_then_resume_gives_the_same_weights(tiny_run, tmp_path):
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({**TINY, "epochs": 3.0, "checkpoint_every": 3}))
    first = subprocess.run(_cmd(tiny_run, tmp_path / "a", cfg), capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    b = tmp_path / "b"
    _kill_when(_cmd(tiny_run, b, cfg), lambda: any((b / "features").glob("*/meta.json")))  # features/<run identity>/
    _kill_when(_cmd(tiny_run, b, cfg, "--resume"), lambda: (b / "state.json").is_file()
               and json.loads((b / "state.json").read_text())["step"] >= 3)
    done = subprocess.run(_cmd(tiny_run, b, cfg, "--resume"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "resuming at step" in done.stderr
    wa = load_file(str(tmp_path / "a" / "checkpoint" / "model.safetensors"))
    wb = load_file(str(b / "checkpoint" / "model.safetensors"))
    assert set(wa) == set(wb) and all((wa[k] == wb[k]).all() for k in wa)
    assert not list(b.glob(".*.tmp")) and len(list(b.glob("state-*"))) == 1
