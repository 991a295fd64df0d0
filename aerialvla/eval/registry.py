"""The policies a spec names: `load_policy(spec)` builds one from a command-line spec,
`random[:seed]`, `fixed`, `hint`, `expert` (`baselines.py`, `expert.py`) or a checkpoint folder
written by training (`aerialvla.vla.checkpoint`).

Apart from the interface (`aerialvla.policy`) so that the implementations can import the interface
without importing each other through it; they are imported only when a spec asks for them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from aerialvla.policy import CheckpointError, Policy, PolicySpecError

BASELINES = ("random", "fixed", "hint", "expert")


def check_spec(spec: str, preset: str | None = None) -> None:
    """Refuse a spec that names neither a baseline nor an existing folder, or a checkpoint folder
    trained on another action preset than `preset` (when given): cheap, so a command can check its
    specs before it records or flies anything."""
    if spec.partition(":")[0] in BASELINES:
        return
    path = Path(spec)
    if path.is_dir():
        if preset is not None:
            from aerialvla.vla.checkpoint import checkpoint_inputs, read_meta

            checkpoint_inputs(path, read_meta(path), preset)
        return
    if path.exists():
        raise CheckpointError(f"{spec} is a file, not a checkpoint folder")
    if "/" in spec or spec.startswith("."):
        raise CheckpointError(f"checkpoint folder {spec} does not exist")
    raise PolicySpecError(f"unknown policy {spec!r}: give one of {', '.join(BASELINES)} (random:SEED for a seed) "
                          "or a checkpoint folder written by `aerialvla-data train`")


def check_decode(rule: str | None) -> None:
    """A decoding rule override, refused when unknown whatever policies it would reach."""
    if rule is None:
        return
    from aerialvla.vla.decoding import DECODE_RULES

    if rule not in DECODE_RULES:
        raise PolicySpecError(f"unknown decode rule {rule!r}; known: {', '.join(DECODE_RULES)}")


def load_policy(spec: str, *, preset: str | None = None, **options: Any) -> Policy:
    """`random[:seed]`, `fixed`, `hint`, `expert`, or a checkpoint folder.

    `preset`: the action space a baseline writes its text in (default: the curation's default
    preset); a checkpoint flies its own and is refused when `preset` is given and another.
    `options` are passed to the baseline's constructor (for example the random baseline's
    `land_rate`), except `decode`: a checkpoint's decode rule instead of its own (baselines write
    their text directly and ignore it); a checkpoint carries the rest of its configuration."""
    check_spec(spec)
    name, _, arg = spec.partition(":")
    decode = options.pop("decode", None)
    if name in BASELINES:
        from aerialvla.eval.baselines import make_baseline
        from aerialvla.formats.inputs import DEFAULT_PRESET

        return make_baseline(name, arg or None, preset=preset or DEFAULT_PRESET, **options)
    from aerialvla.vla.checkpoint import load_checkpoint_policy

    return load_checkpoint_policy(Path(spec), preset=preset, decode=decode)
