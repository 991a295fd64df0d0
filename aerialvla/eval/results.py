"""One policy's evaluation folder, `EVAL/<policy>/`, and resuming it.

    results/<prefix><uuid>/      the benchmark's layout, nothing else (its metric script reads every
                                 entry): prefix success_ / oracle_ / none, log/, frontcamera/,
                                 downcamera/ (the views the policy saw), ori_info.json,
                                 object_description.json
    sources/<Map>/<uuid>/merged_data.json   the ground truth the metric script reads (the source
                                 trajectory itself is never written to)
    episodes/<Map>/<uuid>.json   this toolkit's record of a finished episode: its row and the
                                 fingerprint (config, source content, code) it was flown with
    episodes.parquet, metrics.json, eval.json (the configuration), rrd/ (with --rrd)
    .staging/                    an episode being written; renamed into results/ when complete

An episode whose record carries the same fingerprint and whose folder exists is reused; any other
is flown again and its old folder (whatever its prefix) removed. A folder holding results of
another configuration is refused unless `force` (then replaced whole).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from aerialvla.eval.episodes import EpisodeSource
from aerialvla.formats.traveluav.benchmark_results import EvalEpisodeWriter, write_merged_data
from aerialvla.formats.traveluav.reader import LogTick
from aerialvla.kernel.errors import EvalOutputError
from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.prompt import ACTION_PREFIX, build_prompt
from pipeline.atomic import write_json_atomic
from pipeline.hashing import stable_hash

PREFIXES = ("success_", "oracle_", "")
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def folder_name(uuid: str, success: bool, oracle: bool) -> str:
    """The benchmark's naming: success_<uuid>, oracle_<uuid> (oracle without success), <uuid>."""
    return ("success_" if success else "oracle_" if oracle else "") + uuid


def safe_name(name: str) -> str:
    """A policy name as a folder name."""
    cleaned = _SAFE.sub("_", name).strip("._")
    return cleaned or "policy"


class PolicyOutput:
    def __init__(self, eval_dir: Path, policy_name: str) -> None:
        self.root = Path(eval_dir) / safe_name(policy_name)
        self.results = self.root / "results"
        self.sources = self.root / "sources"
        self.records = self.root / "episodes"
        self.staging = self.root / ".staging"
        self.rrd = self.root / "rrd"

    # ------------------------------------------------------------------ configuration

    def check_folder(self) -> None:
        """EvalOutputError when something other than a folder holds this policy's place in OUT."""
        if self.root.exists() and not self.root.is_dir():
            raise EvalOutputError(f"{self.root} is a file, not a folder: the evaluation writes policy "
                                  f"{self.root.name}'s results there; move it away")

    def prepare(self, config: Mapping[str, Any], episodes: list[EpisodeSource], *, force: bool) -> str:
        """Check (or with `force` replace) what the folder holds, record `config`, write the
        sources' merged_data.json. Returns the config hash."""
        config_hash = stable_hash(config)
        path = self.root / "eval.json"
        if path.is_file():
            try:
                held = json.loads(path.read_text()).get("config_hash")
            except (OSError, json.JSONDecodeError):
                held = None
            if held != config_hash:
                if not force:
                    raise EvalOutputError(f"{self.root} holds results of another configuration (policy, control, "
                                          "preset, seed, source or episode selection differ); pass --force to replace them")
                shutil.rmtree(self.root)
        elif self.root.exists() and any(self.root.iterdir()):
            if not force:
                raise EvalOutputError(f"{self.root} exists and is not an evaluation folder; pass --force to replace it")
            shutil.rmtree(self.root)
        write_json_atomic(path, {"config": config, "config_hash": config_hash})  # first: a kill after it resumes
        ids = {e.uuid for e in episodes}
        if self.results.is_dir():
            stray = [p.name for p in self.results.iterdir() if not (p.is_dir() and _uuid_of(p.name) in ids)]
            if stray and not force:
                raise EvalOutputError(f"{self.results} holds {len(stray)} entr{'y' if len(stray) == 1 else 'ies'} that "
                                      f"are not episodes of this evaluation ({', '.join(sorted(stray)[:3])}); the "
                                      "benchmark's metric script would read them: remove them or pass --force")
            for name in stray:
                _remove(self.results / name)
        if self.staging.exists():
            shutil.rmtree(self.staging)  # left by a killed run
        self.results.mkdir(parents=True, exist_ok=True)
        for e in episodes:
            write_merged_data(self.source_dir(e), _ticks(e), e.image_ticks, _instruction(e))
        return config_hash

    def source_dir(self, episode: EpisodeSource) -> Path:
        return self.sources / episode.map_name / episode.uuid

    # ------------------------------------------------------------------ episodes

    def record_path(self, episode: EpisodeSource) -> Path:
        return self.records / episode.map_name / f"{episode.uuid}.json"

    def reusable(self, episode: EpisodeSource, fingerprint: str) -> dict[str, Any] | None:
        """The row of a complete episode flown with `fingerprint`, or None."""
        path = self.record_path(episode)
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        row = record.get("row") or {}
        if (record.get("fingerprint") != fingerprint or row.get("termination") == "error"
                or not (self.results / str(row.get("folder"))).is_dir()):
            return None
        return row

    def episode_writer(self, episode: EpisodeSource) -> EvalEpisodeWriter:
        folder = self.staging / episode.uuid
        if folder.exists():
            shutil.rmtree(folder)
        return EvalEpisodeWriter(folder)

    def commit(self, episode: EpisodeSource, writer: EvalEpisodeWriter | None, row: Mapping[str, Any],
               fingerprint: str) -> None:
        """Replace every old folder of the episode by the staged one (none for an errored episode),
        then write its record: a kill in between leaves a folder without a record, flown again."""
        self.record_path(episode).unlink(missing_ok=True)
        for prefix in PREFIXES:
            _remove(self.results / f"{prefix}{episode.uuid}")
        if writer is not None:
            os.replace(writer.dir, self.results / str(row["folder"]))
        write_json_atomic(self.record_path(episode), {"fingerprint": fingerprint, "row": dict(row)})


def _uuid_of(name: str) -> str:
    for prefix in PREFIXES[:2]:
        if name.startswith(prefix):
            return name[len(prefix):]
    return name


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _ticks(e: EpisodeSource) -> list[LogTick]:
    return [LogTick(t, None, p, q, None, None) for t, p, q in zip(e.gt_ticks, e.gt_positions, e.gt_orientations)]


def _instruction(e: EpisodeSource) -> str:
    """The episode's first prompt without its "Action: " tail (the benchmark's conversations[0])."""
    _, _, hint = hint_at(e.start_position, e.start_orientation, e.target.position)
    return build_prompt(hint, e.description).removesuffix(ACTION_PREFIX).rstrip("\n")
