"""The curation stages. `STAGE_ORDER` is the one definition of their order (the CLI's `stage`
commands, the shards stage's inputs and the run manifest follow it); importing this package
is cheap, `all_stages()` imports the stage modules."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline.stage import Stage

# stage name -> "module:class", in the order the stages run
_REGISTRY = {
    "ingest": "stages.ingest:IngestStage",
    "mosaic": "stages.compose_mosaic:MosaicStage",
    "hints": "stages.derive_hints:HintsStage",
    "geofilter": "stages.filter_geometry:GeofilterStage",
    "binning": "stages.bin_actions:BinningStage",
    "shards": "stages.write_shards:ShardsStage",
}
STAGE_ORDER: tuple[str, ...] = tuple(_REGISTRY)


def get_stage(name: str) -> Stage:
    try:
        module, cls = _REGISTRY[name].split(":")
    except KeyError:
        raise KeyError(f"unknown stage {name!r}; stages are {', '.join(STAGE_ORDER)}") from None
    stage = getattr(importlib.import_module(module), cls)()
    assert stage.name == name, (stage.name, name)
    return stage


def all_stages() -> tuple[Stage, ...]:
    return tuple(get_stage(n) for n in STAGE_ORDER)
