"""How the layout's writers put a file down."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.atomic import write_bytes_atomic


def write_file(path: Path, data: bytes) -> None:
    # No fsync: a recording, like a results episode, is written into a staging folder renamed
    # whole when complete.
    write_bytes_atomic(path, data, durable=False)


def json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()
