"""The feature cache is extracted once per run even when two trainings start side by side: the
extraction holds the run's lock file, a second process waits for it and then only reads."""

from __future__ import annotations

import fcntl
from pathlib import Path

import pytest
from vla_factory import tiny_config

from aerialvla.vla import features as feature_cache
from aerialvla.vla.data import open_runs
from aerialvla.vla.model import compact_model
from aerialvla.vla.tokenizer import build_tokenizer


def _locked_elsewhere(lock: Path) -> bool:
    """Whether another open file description holds `lock` (a non-blocking flock attempt fails)."""
    with open(lock, "a+b") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False


def test_the_extraction_holds_the_runs_lock_and_a_second_call_only_reads(tiny_run: Path, tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    index = open_runs([tiny_run])
    model, pre = compact_model(tiny_config(), build_tokenizer(["x"]))
    tower = model.model.vision_tower
    saves: list[tuple[str, bool]] = []
    save = feature_cache._save_npy

    def save_and_check(path: Path, array) -> None:  # every chunk is written under the run's lock
        saves.append((path.name, _locked_elsewhere(path.parent.with_name(path.parent.name + ".lock"))))
        save(path, array)

    monkeypatch.setattr(feature_cache, "_save_npy", save_and_check)
    cache = tmp_path / "features"
    first = feature_cache.cached_features(tower, index, pre, cache, workers=0, progress=False)
    n_chunks = -(-index.labels.height // feature_cache.CHUNK)
    assert saves == [(f"chunk-{c:05d}.npy", True) for c in range(n_chunks)]
    [lock] = cache.glob("*.lock")
    assert not _locked_elsewhere(lock)  # released once the features are read
    again = feature_cache.cached_features(tower, index, pre, cache, workers=0, progress=False)
    assert len(saves) == n_chunks and bool((again == first).all())  # the second call computed nothing
