"""Stable hashes: of files, of JSON-able objects, of task keys, and of the code a stage runs."""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any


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


def file_record(path: Path, root: Path) -> dict[str, Any]:
    """Path relative to `root`, sha256 and size of one output file."""
    return {"path": Path(path).relative_to(root).as_posix(), "sha256": sha256_file(path), "bytes": path.stat().st_size}


# ---------------------------------------------------------------- code fingerprints

def source_closure(module: str, packages: Sequence[str]) -> dict[str, Path]:
    """Module name -> source file for `module` and every module of `packages` it imports,
    transitively, with the `__init__.py` of each package on the way (they run on import). Imports
    are read from the source (lazy imports inside functions count too), so nothing is imported to
    find them."""
    roots = tuple(packages)
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or not _inside(name, roots):
            continue
        path = _origin(name)
        if path is None:
            continue
        seen[name] = path
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # parent packages
        todo += [m for m in _imports(path, name) if m not in seen]
    return dict(sorted(seen.items()))


def source_fingerprint(module: str, packages: Sequence[str]) -> str:
    """sha256 over the closure's module names and source bytes (not their paths: a clone in another
    folder has the same fingerprint). Editing a module the stage does not import (the simulator,
    the data card) leaves it unchanged."""
    h = hashlib.sha256()
    for name, path in source_closure(module, packages).items():
        h.update(name.encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _inside(name: str, roots: tuple[str, ...]) -> bool:
    return name.split(".", 1)[0] in roots


def _origin(name: str) -> Path | None:
    """The source file of module `name`, found from its top-level package's folder without
    importing anything below it (`from a.b import c` may name a module a.b.c or an attribute of
    a.b: only an existing file decides); None when there is no such module."""
    top, *rest = name.split(".")
    base = _package_dir(top)
    if base is None:
        return None
    if not rest:
        return base / "__init__.py"
    path = base.joinpath(*rest)
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _package_dir(top: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


_parsed: dict[tuple[str, int, int], list[str]] = {}


def _imports(path: Path, module: str) -> list[str]:
    """Absolute names of the modules `path` imports (and the names a `from X import y` could mean:
    X.y when y is a submodule). Cached by (path, mtime, size): cheap to revalidate every run."""
    st = os.stat(path)
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _parsed:
        tree = ast.parse(path.read_bytes(), filename=str(path))
        is_package = path.name == "__init__.py"
        package = module if is_package else module.rpartition(".")[0]
        names: list[str] = []
        for node in _statements(tree):
            if isinstance(node, ast.Import):
                names += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - (node.level - 1)] if node.level > 1 else anchor
                    base = ".".join([*anchor, base] if base else anchor)
                names.append(base)
                names += [f"{base}.{a.name}" for a in node.names if a.name != "*"]
        _parsed[key] = [n for n in names if n]
    return _parsed[key]


def _statements(tree: ast.AST) -> Iterator[ast.stmt]:
    """Every statement, nested ones included (function and class bodies, if/try/with/loop blocks):
    imports are statements, so expressions need no visit (a tenth of the nodes)."""
    todo = list(getattr(tree, "body", []))
    while todo:
        node = todo.pop()
        yield node
        for attr in ("body", "orelse", "finalbody", "handlers", "cases"):
            block = getattr(node, attr, None)
            if isinstance(block, list):
                todo += [n for n in block if isinstance(n, (ast.stmt, ast.excepthandler, ast.match_case))]
