"""Shared fixtures for the curation tests: small TravelUAV-layout datasets written with
tests/factory.py into tmp_path, run through the whole pipeline in-process.

`make_run(build, config=..., workers=..., out=..., src=...)` writes the dataset (`build(src)`) and
runs every stage; it returns a `Run` holding the report, manifest, ledger and trajectory table as
written on disk, plus helpers to reach one stage's part of one trajectory.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pytest
from factory import run_header, test_config

from aerialvla.formats.curation_config import resolve
from aerialvla.tools.validate import validate_run
from pipeline.hashing import sha256_file, task_id
from pipeline.run_pipeline import RunReport, run_pipeline
from pipeline.stage import RunContext
from stages import STAGE_ORDER, all_stages



def run_config(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The factory's small-view config plus `overrides`, resolved as the CLI resolves it."""
    cfg = resolve(test_config(**dict(overrides or {})))
    cfg["name"] = cfg["name"] or "test"
    return cfg


@dataclass
class Run:
    src: Path
    out: Path
    ctx: RunContext
    report: RunReport

    @property
    def manifest(self) -> dict[str, Any]:
        return json.loads((self.out / "manifest.json").read_text())

    @property
    def ledger(self) -> pl.DataFrame:
        return pl.read_parquet(self.out / "ledger.parquet")

    @property
    def trajectories(self) -> pl.DataFrame:
        return pl.read_parquet(self.out / "trajectories.parquet")

    def fates(self, traj_id: str) -> dict[int, tuple[str, str, str | None, str | None]]:
        """frame -> (status, stage, reason, detail) of one trajectory's ledger rows."""
        rows = self.ledger.filter(pl.col("traj_id") == traj_id).sort("frame")
        return {r["frame"]: (r["status"], r["stage"], r["reason"], r["detail"]) for r in rows.iter_rows(named=True)}

    def ledger_row(self, traj_id: str, frame: int) -> dict[str, Any]:
        rows = self.ledger.filter((pl.col("traj_id") == traj_id) & (pl.col("frame") == frame))
        assert rows.height == 1, f"{traj_id} frame {frame}: {rows.height} ledger rows"
        return rows.row(0, named=True)

    def trajectory(self, traj_id: str) -> dict[str, Any]:
        rows = self.trajectories.filter(pl.col("traj_id") == traj_id)
        assert rows.height == 1, f"{traj_id}: {rows.height} trajectories.parquet rows"
        return rows.row(0, named=True)

    def part(self, stage: str, traj_id: str) -> pl.DataFrame:
        return self.ctx.read_part(stage, task_id(traj_id)).sort("frame")

    def counts(self, stage: str) -> dict[str, Any]:
        return self.manifest["stages"][stage]["counts"]

    def shard_hashes(self) -> dict[str, str]:
        """Relative path -> sha256 of every file under shards/ (temporaries included: none may linger)."""
        root = self.out / "shards"
        return {str(p.relative_to(self.out)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}

    def assert_reconciled(self) -> None:
        """Counts add up exactly, per stage and against the ledger, and `validate` finds nothing."""
        m = self.manifest
        ledger = self.ledger
        assert ledger.select(pl.struct("traj_id", "frame").is_unique().all()).item()
        prev_kept = None
        for name in STAGE_ORDER:
            c = m["stages"][name]["counts"]
            assert c["in"] == c["kept"] + sum(c["dropped"].values()) + sum(c["quarantined"].values()), (name, c)
            if prev_kept is not None:
                assert c["in"] == prev_kept, (name, c, prev_kept)
            prev_kept = c["kept"]
            decided = ledger.filter(pl.col("stage") == name)
            for status in ("dropped", "quarantined"):
                got = Counter(decided.filter(pl.col("status") == status).get_column("reason").to_list())
                assert dict(got) == c[status], (name, status, dict(got), c[status])
        status = Counter(ledger.get_column("status").to_list())
        t = m["totals"]
        assert ledger.height == t["in"] == m["stages"]["ingest"]["counts"]["in"]
        assert (status["kept"], status["dropped"], status["quarantined"]) == (t["kept"], t["dropped"], t["quarantined"])
        assert t["kept"] == prev_kept
        assert set(ledger.filter(pl.col("status") == "kept").get_column("stage").to_list()) <= {"shards"}
        problems, _ = validate_run(self.out)
        assert problems == []


def execute(src: Path, out: Path, config: Mapping[str, Any] | None = None, *, workers: int = 1) -> Run:
    """Run every stage on `src` into `out` (a rerun on the same folders resumes)."""
    cfg = run_config(config)
    ctx = RunContext(out, src, cfg)
    report = run_pipeline(all_stages(), ctx, workers=workers, progress=False, header=run_header(src, cfg))
    return Run(src, out, ctx, report)


@pytest.fixture
def make_run(tmp_path: Path) -> Callable[..., Run]:
    def make(build: Callable[[Path], Any] | None = None, *, config: Mapping[str, Any] | None = None,
             workers: int = 1, out: str = "out", src: Path | None = None) -> Run:
        src = src or tmp_path / "src"
        src.mkdir(parents=True, exist_ok=True)
        if build is not None:
            build(src)
        return execute(src, tmp_path / out, config, workers=workers)

    return make


# The training tests' tiny curated run and tiny finished training (tests/vla_factory.py), built
# once per session for every module that asks (a fixture imported into each module would be one
# per module).
from vla_factory import tiny_base, tiny_run, trained  # noqa: E402,F401
# The session's one local Ray (tests/ray_cluster.py), likewise shared by every module that asks.
from ray_cluster import ray_cluster  # noqa: E402,F401
