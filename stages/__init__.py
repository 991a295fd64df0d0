"""The curation stages, in the order they run. Each module is a thin job applying `aerialvla`
functions to trajectories through the `pipeline` contract."""

from __future__ import annotations

from pipeline.stage import Stage
from stages.binning import BinningStage
from stages.geofilter import GeofilterStage
from stages.hints import HintsStage
from stages.ingest import IngestStage
from stages.mosaic import MosaicStage
from stages.shards import ShardsStage

STAGES: tuple[Stage, ...] = (IngestStage(), MosaicStage(), HintsStage(), GeofilterStage(), BinningStage(), ShardsStage())
STAGE_NAMES = tuple(s.name for s in STAGES)


def get_stage(name: str) -> Stage:
    for s in STAGES:
        if s.name == name:
            return s
    raise KeyError(f"unknown stage {name!r}; stages are {', '.join(STAGE_NAMES)}")
