"""The rooms import downward only (docs/architecture.md): the engine knows no drone, the kernel
knows nothing but itself, formats know the kernel, tools know formats, and so on up to the CLI.
Read from the source as code fingerprints read it (`source_closure`: lazy imports count too),
so nothing is imported."""

from __future__ import annotations

from pathlib import Path

from pipeline.hashing import source_closure

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("aerialvla", "pipeline", "stages")
KERNEL, FORMATS, TOOLS, POLICY = "aerialvla.kernel", "aerialvla.formats", "aerialvla.tools", "aerialvla.policy"
# room -> the rooms its modules may reach, itself included; the CLI (aerialvla.cli) may reach them all
MAY_REACH = {
    "pipeline": {"pipeline"},
    KERNEL: {KERNEL},
    FORMATS: {KERNEL, FORMATS, "pipeline"},
    TOOLS: {KERNEL, FORMATS, TOOLS, "pipeline"},
    POLICY: {KERNEL, FORMATS, POLICY},
    "aerialvla.sim": {KERNEL, FORMATS, "aerialvla.sim", "pipeline"},
    "stages": {KERNEL, FORMATS, "stages", "pipeline"},
    "aerialvla.vla": {KERNEL, FORMATS, TOOLS, POLICY, "aerialvla.vla", "pipeline"},
    "aerialvla.export": {KERNEL, FORMATS, TOOLS, "aerialvla.export", "pipeline"},
    "aerialvla.eval": {KERNEL, FORMATS, TOOLS, POLICY, "aerialvla.sim", "aerialvla.vla", "aerialvla.eval", "pipeline"},
}


def _room(module: str) -> str:
    """The room a module stands in: the longest entry of MAY_REACH it falls under, or itself."""
    rooms = [r for r in MAY_REACH if module == r or module.startswith(r + ".")]
    return max(rooms, key=len) if rooms else module


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_every_room_imports_only_downward() -> None:
    modules = _modules()
    assert set(map(_room, modules)) >= set(MAY_REACH)  # every room exists (a moved room fails here)
    wrong = {}
    for module in modules:
        allowed = MAY_REACH.get(_room(module))
        if allowed is None:  # the CLI and the top package's face
            continue
        outside = [m for m in source_closure(module, PACKAGES) if m != "aerialvla" and _room(m) not in allowed]
        if outside:
            wrong[module] = outside
    assert not wrong, wrong
