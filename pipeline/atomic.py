"""The one atomic writer: a file appears under its final name complete, or not at all.

Temporary names start with '.' and end with '.tmp', so a reader (or a resumed run) never mistakes
a half-written file for a finished one; they name the host and the process, so two writers of the
same file (a task re-run by a cluster while its first attempt still writes) never share one. A
SIGKILL leaves only a stray temporary file (or a folder being filled, see `publish_folder`) behind,
which `remove_stale_temps` clears.
`durable=True` also fsyncs before the rename, so the rename cannot reach the disk before the data
(power loss); files that can be rebuilt cheaply skip it.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # polars is not imported here: the layout writer uses this module too
    import polars as pl

TEMP_SUFFIX = ".tmp"
_HOST = socket.gethostname()


def temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{_HOST}.{os.getpid()}{TEMP_SUFFIX}")


def write_atomic(path: Path, writer: Callable[[Path], None], *, durable: bool = True) -> None:
    """Call `writer(tmp)`, then rename tmp onto `path` (after an fsync when `durable`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        writer(tmp)
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path: Path, data: bytes, *, durable: bool = True) -> None:
    write_atomic(path, lambda tmp: tmp.write_bytes(data), durable=durable)


def json_bytes(obj: Any) -> bytes:
    """Canonical JSON text of a record: sorted keys, indented, newline-terminated."""
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def write_json_atomic(path: Path, obj: Any, *, durable: bool = True) -> None:
    write_bytes_atomic(path, json_bytes(obj), durable=durable)


def write_parquet_atomic(path: Path, df: pl.DataFrame) -> None:
    write_atomic(path, lambda tmp: df.write_parquet(tmp, compression="zstd", statistics=True))


def publish_folder(tmp: Path, out: Path) -> None:
    """Rename the finished folder `tmp` onto `out`: an earlier `out` is first renamed aside (a hidden
    temporary sibling, which `remove_stale_temps` clears if a kill leaves it) and deleted only once
    `tmp` is in place."""
    tmp, out = Path(tmp), Path(out)
    old = out.parent / f".{out.name}.{os.getpid()}.old{TEMP_SUFFIX}"
    shutil.rmtree(old, ignore_errors=True)  # a killed publish's leftover under the same name
    if not out.exists():
        os.replace(tmp, out)
        return
    os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old)


def remove_stale_temps(folder: Path) -> int:
    """Delete temporaries left by a killed run, files and folders (a checkpoint or training state
    being filled); returns how many."""
    n = 0
    if folder.is_dir():
        removed: list[Path] = []
        for p in sorted(folder.rglob(f".*{TEMP_SUFFIX}")):  # a list: the tree changes below
            if any(r in p.parents for r in removed):
                continue  # inside a temporary folder already gone
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
            else:
                p.unlink(missing_ok=True)
            n += 1
    return n
