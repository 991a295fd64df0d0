"""A SIGKILLed `aerialvla-data eval` takes its servers with it and, rerun, reuses what it finished
and ends with the bytes of an uninterrupted evaluation."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from evalkit import tree

from aerialvla.eval.evaluate import EvalOptions, evaluate


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_sigkill_then_rerun(tiny_source: Path, tmp_path: Path):
    out = tmp_path / "out"
    cmd = [str(Path(sys.executable).parent / "aerialvla-data"), "eval", "--source", str(tiny_source), "--out", str(out),
           "--policy", "hint", "--policy", "expert", "--workers", "1", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(list(out.glob("*/episodes/*/*.json"))) < 2:  # two episodes finished, the third under way
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() is not None else ""
        time.sleep(0.05)
    servers = children(proc.pid)
    assert servers, "the evaluation runs its embedded server in a child process"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 20
    while any(alive(p) for p in servers):
        assert time.monotonic() < deadline, "a server outlived its killed evaluation"
        time.sleep(0.1)
    finished = len(list(out.glob("*/episodes/*/*.json")))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    reused = sum(int(line.split(" reused")[0].rsplit(" ", 1)[1]) for line in again.stdout.splitlines() if " reused" in line)
    assert reused == finished >= 2
    evaluate(EvalOptions(policies=["hint", "expert"], source=tiny_source, out=tmp_path / "clean", progress=False))
    assert tree(out) == tree(tmp_path / "clean")
    assert not list(out.rglob(".staging/*"))
