"""Embedded AirSim servers for the evaluation's workers: one process per (worker, map), on a free
loopback port, stopped afterwards.

A server is `python -m aerialvla.sim.server --map MAP --port 0 --exit-with-stdin`: it prints
"serving MAP on HOST:PORT" once listening, and exits when its stdin closes, so a worker that dies
(even by SIGKILL) takes its servers with it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass

from aerialvla.kernel.errors import SimulatorUnreachable

START_TIMEOUT_S = 60.0


@dataclass
class EmbeddedServer:
    map_name: str
    process: subprocess.Popen
    host: str
    port: int

    @staticmethod
    def start(map_name: str, *, timeout_s: float = START_TIMEOUT_S) -> EmbeddedServer:
        cmd = [sys.executable, "-m", "aerialvla.sim.server", "--map", map_name, "--port", "0", "--exit-with-stdin"]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout_s)
        text = line[0].strip() if line else ""
        if not text.startswith("serving "):
            _kill(proc)
            err = proc.stderr.read().strip().splitlines() if proc.stderr else []
            raise SimulatorUnreachable(f"the embedded server for {map_name} did not start within {timeout_s:g} s"
                                       + (f": {err[-1]}" if err else ""))
        host, _, port = text.rsplit(" ", 1)[-1].rpartition(":")
        return EmbeddedServer(map_name, proc, host, int(port))

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self) -> None:
        _kill(self.process)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()
