"""Atomic writes: a file appears under its final name complete, or not at all.

Temporary names start with '.' and end with '.tmp', so a reader (or a resumed run) never mistakes
a half-written file for a finished one; a SIGKILL leaves only a stray temporary file behind.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


def temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_atomic(path: Path, writer: Callable[[Path], None]) -> None:
    """Call `writer(tmp)` then rename tmp onto `path` (fsync first: the rename must not outrun the data)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        writer(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    write_atomic(path, lambda tmp: tmp.write_bytes(data))


def write_json_atomic(path: Path, obj: Any) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def remove_stale_temps(folder: Path) -> int:
    """Delete temporaries left by a killed run; returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.rglob(".*.tmp"):
            p.unlink(missing_ok=True)
            n += 1
    return n
