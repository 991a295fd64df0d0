"""Stable hashes: of files, of JSON-able objects, of task keys, of the code itself."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

_CODE_PACKAGES = ("aerialvla", "pipeline", "stages")


def sha256_file(path: Path, *, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def stable_hash(obj: Any) -> str:
    """sha256 of canonical JSON (sorted keys): equal configs hash equal whatever their key order."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


def task_id(key: str) -> str:
    """Deterministic id from the task's input key: adding an input never shifts another's id."""
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def code_version() -> str:
    """sha256 over the toolkit's own source files: any code change invalidates completed stages."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in _CODE_PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]
