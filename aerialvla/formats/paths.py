"""The toolkit's own folders, relative to the current folder (what the `make` targets write and
read back), and the check every output path passes before a command does any work."""

from __future__ import annotations

from pathlib import Path

from aerialvla.kernel.errors import OutPathError

RUNS = Path("runs")  # a curation's run folder: RUNS/NAME
DATA_CARDS = Path("data_cards")  # a dataset's card: DATA_CARDS/NAME
EMBEDDED = Path("data/embedded")  # `curate`'s default source, simulated on first use
TRAIN_DATA = Path("data/benchmark/train")  # `make train`'s recording
TRAIN_RUN = RUNS / "benchmark-train"  # ... curated
TRAIN_OUT = RUNS / "train"  # `make train`'s last training
CHECKPOINT = TRAIN_OUT / "checkpoint"  # what `make eval` flies beside the baselines
EVAL_DATA = Path("data/benchmark/eval")  # `make eval`'s recording
EVAL_OUT = RUNS / "eval"


def check_out_path(path: Path, option: str, *, folder: bool = True) -> None:
    """Before any work: `path` can be written as a folder (`folder`) or a file, so a run is not
    left half-made by an existing file where a folder goes, a folder where a file goes, or a path
    under a file."""
    if path.exists() and path.is_dir() != folder:
        raise OutPathError(f"{option} {path} is {'a file, not a folder' if folder else 'a folder, not a file'}")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise OutPathError(f"{option} {path} cannot be made: {parent} is not a folder")
