"""The input settings a policy's steps are built with, named by their curation config keys.

The curation fixes them in a run's config: the mosaic (`mosaic.size`, `mosaic.mode`,
`mosaic.quality`), which object description a trajectory's prompt names (`ingest.description_seed`)
and the action space of the labels (`preset`). Training reads them from its runs' manifests (the
runs must agree) and records them in the checkpoint; the closed loop builds each step of that
checkpoint with them, through the curation's own functions (`mosaic.mosaic_jpeg`,
`trajectory.choose_description`). A policy that records none (a baseline) flies with the default
curation config of the evaluation's preset.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from aerialvla.formats.curation_config import DEFAULTS, resolve
from aerialvla.kernel.errors import ConfigError

DEFAULT_PRESET: str = DEFAULTS["preset"]
SETTINGS = ("preset", "mosaic.size", "mosaic.mode", "mosaic.quality", "ingest.description_seed")


@dataclass(frozen=True)
class InputSettings:
    preset: str
    mosaic_size: int
    mosaic_mode: str
    mosaic_quality: int
    description_seed: int

    @classmethod
    def of_config(cls, cfg: Mapping[str, Any]) -> InputSettings:
        """Those of a resolved curation config (a run manifest's `config`)."""
        m = cfg["mosaic"]
        return cls(cfg["preset"], m["size"], m["mode"], m["quality"], cfg["ingest"]["description_seed"])

    @classmethod
    def defaults(cls, preset: str) -> InputSettings:
        """The default curation config's for `preset` (ConfigError for an unknown preset)."""
        return cls.of_config(resolve({"preset": preset}))

    @classmethod
    def from_record(cls, record: Any) -> InputSettings:
        """The settings `record()` wrote; ConfigError unless it names exactly SETTINGS, with values the
        curation config accepts (checked by the curation's own `resolve`)."""
        if not (isinstance(record, dict) and sorted(record) == sorted(SETTINGS) and isinstance(record["preset"], str)):
            raise ConfigError(f"the input settings {record!r} do not name exactly {', '.join(SETTINGS)}, "
                              "the preset by its name")
        overrides: dict[str, Any] = {}
        for key, value in record.items():
            section, _, name = key.rpartition(".")
            (overrides.setdefault(section, {}) if section else overrides)[name] = value
        return cls.of_config(resolve(overrides))

    def record(self) -> dict[str, Any]:
        """Curation config key -> value: what a checkpoint records and what a disagreement names."""
        return {"preset": self.preset, "mosaic.size": self.mosaic_size, "mosaic.mode": self.mosaic_mode,
                "mosaic.quality": self.mosaic_quality, "ingest.description_seed": self.description_seed}
