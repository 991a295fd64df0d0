"""The run manifest (RUN/manifest.json), typed: what the data card, the viewer, `validate` and the
CLI read instead of string keys, with a schema-version check.

Written as JSON by the engine (`pipeline.run_pipeline`: stages, stage order, totals, code fingerprint) and
the curation (`header`: toolkit, dataset, preset, config; the stages' summaries: hints, bins,
clips, LAND count, geofilter, shards, splits, trajectories).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aerialvla import __version__
from aerialvla.kernel.errors import ManifestError, RunTableError
from pipeline.run_pipeline import MANIFEST_FILE  # the engine's name (re-exported: readers import it from here)

if TYPE_CHECKING:
    import polars as pl

RUN_MANIFEST_VERSION = 2
TOOLKIT_NAME = "aerialvla-data"


@dataclass(frozen=True)
class Counts:
    """Records in, kept, dropped by reason, quarantined by reason (one stage, or the run)."""

    received: int
    kept: int
    dropped: Mapping[str, int]
    quarantined: Mapping[str, int]

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Counts:
        return cls(int(d["in"]), int(d["kept"]), dict(d["dropped"]), dict(d["quarantined"]))


@dataclass(frozen=True)
class StageRecord:
    counts: Counts
    config_hash: str
    input_hash: str
    code_fingerprint: str


@dataclass(frozen=True)
class Totals:
    received: int
    kept: int
    dropped: int
    quarantined: int
    trajectories: int  # with at least one input frame


@dataclass(frozen=True)
class Dataset:
    name: str
    source: str  # as given on the command line (relative), or the folder's name: never an absolute path
    license: str
    splits: str | None
    spawn_areas: str | None


@dataclass(frozen=True)
class GeofilterSummary:
    candidates: int
    dropped: int
    evasions: int
    drop_percent_of_input: float
    yaw_rate_source: str
    yaw_rate_eps_rad_s: float
    yaw_rate_eps_source: str
    depth_threshold_m: float
    bearing_threshold_deg: float
    region: tuple[float, float, float, float]


@dataclass(frozen=True)
class ShardRecord:
    path: str  # relative to the run folder
    format: str  # "parquet" | "mcap"
    split: str
    rows: int
    bytes: int
    sha256: str


@dataclass(frozen=True)
class SplitCounts:
    trajectories: int
    frames: int


@dataclass(frozen=True)
class TrajectoryCounts:
    found: int
    kept: int
    quarantined: int


@dataclass(frozen=True)
class RunManifest:
    manifest_version: int
    toolkit_name: str
    toolkit_version: str
    code_fingerprint: str
    dataset: Dataset
    preset: str
    config: Mapping[str, Any]
    config_hash: str
    stage_order: tuple[str, ...]
    stages: Mapping[str, StageRecord]
    totals: Totals
    trajectories: TrajectoryCounts
    hints: Mapping[str, int]
    bins: Mapping[str, list[int]]
    clips: Mapping[str, Mapping[str, int]]
    land_count: int
    geofilter: GeofilterSummary
    shards: tuple[ShardRecord, ...]
    splits: Mapping[str, SplitCounts]
    raw: Mapping[str, Any] = field(repr=False, compare=False, default_factory=dict)  # the JSON, for the engine's checks

    @classmethod
    def load(cls, run: Path) -> RunManifest:
        """RUN/manifest.json; ManifestError (one line) when missing, unparsable, of another schema
        version or incomplete."""
        path = Path(run) / MANIFEST_FILE
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ManifestError(f"{path} is missing: {run} is not a completed run") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ManifestError(f"{path} cannot be read: {e}") from None
        return cls.from_json(data, where=str(path))

    @classmethod
    def from_json(cls, d: Any, *, where: str = "manifest") -> RunManifest:
        if not isinstance(d, dict):
            raise ManifestError(f"{where} is not a JSON object")
        version = d.get("manifest_version")
        if version != RUN_MANIFEST_VERSION:
            raise ManifestError(f"{where} has manifest version {version!r}; this toolkit reads version "
                                f"{RUN_MANIFEST_VERSION}: curate the run again")
        try:
            t, g = d["totals"], d["geofilter"]
            return cls(
                manifest_version=version,
                toolkit_name=str(d["toolkit"]["name"]),
                toolkit_version=str(d["toolkit"]["version"]),
                code_fingerprint=str(d["code_fingerprint"]),
                dataset=Dataset(**{k: d["dataset"][k] for k in ("name", "source", "license", "splits", "spawn_areas")}),
                preset=str(d["preset"]),
                config=d["config"],
                config_hash=str(d["config_hash"]),
                stage_order=tuple(d["stage_order"]),
                stages={name: StageRecord(Counts.from_json(s["counts"]), s["config_hash"], s["input_hash"], s["code_fingerprint"])
                        for name, s in d["stages"].items()},
                totals=Totals(int(t["in"]), int(t["kept"]), int(t["dropped"]), int(t["quarantined"]), int(t["trajectories"])),
                trajectories=TrajectoryCounts(**{k: int(d["trajectories"][k]) for k in ("found", "kept", "quarantined")}),
                hints={str(k): int(v) for k, v in d["hints"].items()},
                bins={k: [int(x) for x in v] for k, v in d["bins"].items()},
                clips={k: {"low": int(v["low"]), "high": int(v["high"])} for k, v in d["clips"].items()},
                land_count=int(d["land_count"]),
                geofilter=GeofilterSummary(
                    int(g["candidates"]), int(g["dropped"]), int(g["evasions"]), float(g["drop_percent_of_input"]),
                    str(g["yaw_rate_source"]), float(g["yaw_rate_eps_rad_s"]), str(g["yaw_rate_eps_source"]),
                    float(g["depth_threshold_m"]), float(g["bearing_threshold_deg"]),
                    tuple(float(v) for v in g["region"])),  # type: ignore[arg-type]
                shards=tuple(ShardRecord(s["path"], s["format"], s["split"], int(s["rows"]), int(s["bytes"]), s["sha256"])
                             for s in d["shards"]),
                splits={k: SplitCounts(int(v["trajectories"]), int(v["frames"])) for k, v in d["splits"].items()},
                raw=d,
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ManifestError(f"{where} is incomplete or malformed ({type(e).__name__}: {e})") from None

    def shard_records(self, fmt: str, split: str | None = None) -> list[ShardRecord]:
        """Shards of one format (and split), sorted by path."""
        return sorted((s for s in self.shards if s.format == fmt and (split is None or s.split == split)),
                      key=lambda s: s.path)


def run_file(run: Path, rel: str) -> Path:
    """RUN/`rel` for a path a manifest names (a shard): ManifestError unless it is a relative path
    that stays inside RUN once resolved (no '..' out of it, no absolute path, no symlink out), so
    no reader of a manifest opens a file elsewhere."""
    root = Path(run).resolve()
    try:
        inside = (isinstance(rel, str) and bool(rel) and not Path(rel).is_absolute()
                  and (root / rel).resolve().is_relative_to(root))
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL byte
        inside = False
    if not inside:
        raise ManifestError(f"{Path(run) / MANIFEST_FILE} names {rel!r}, a path outside the run folder")
    return Path(run) / rel


def read_run_table(run: Path, name: str, columns: list[str] | None = None) -> pl.DataFrame:
    """RUN/`name` (the ledger, trajectories.parquet): every reader's one way in, so a missing or
    damaged table is a one-line RunTableError naming the file, not a Parquet reader's traceback."""
    import polars as pl

    path = Path(run) / name
    try:
        return pl.read_parquet(path, columns=columns)
    except FileNotFoundError:
        raise RunTableError(f"{path} is missing: {run} is not a completed run") from None
    except (OSError, pl.exceptions.PolarsError) as e:
        detail = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise RunTableError(f"{path} cannot be read ({detail}): curate the run again") from None


def header(*, name: str, source: str, license: str, splits: str | None, spawn_areas: str | None,
           config: Mapping[str, Any]) -> dict[str, Any]:
    """The curation's part of a run manifest (the engine adds the rest)."""
    from aerialvla.formats.shard_schema import content_config
    from pipeline.hashing import stable_hash

    return {
        "manifest_version": RUN_MANIFEST_VERSION,
        "toolkit": {"name": TOOLKIT_NAME, "version": __version__},
        "dataset": {"name": name, "source": source, "license": license, "splits": splits, "spawn_areas": spawn_areas},
        "preset": config["preset"],
        "config": dict(config),
        "config_hash": stable_hash(content_config(config)),
    }
