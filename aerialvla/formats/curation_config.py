"""The curation config: defaults, presets, loading from TOML/JSON, validation.

The whole resolved config is written into the run manifest and the data card; each stage hashes
only its own section, so changing e.g. the shard size re-runs only the shards stage.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from aerialvla.formats.traveluav.layout import LOG_PERIOD_S, image_step_s
from aerialvla.kernel.actions import PRESETS, preset
from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.geofilter import YAW_RATE_SOURCES
from aerialvla.kernel.ranges import number_problem

DEFAULTS: dict[str, Any] = {
    "name": None,  # dataset name; None -> the source folder's name
    "preset": "paper",
    "dataset": {"license": "unknown"},  # the card's `license` (a Hugging Face licence id, e.g. "cc-by-4.0")
    "ingest": {
        "image_size": [256, 256],  # width, height every RGB view must have
        "quaternion_tolerance": 1e-3,  # |norm - 1| above this quarantines the frame
        "description_seed": 0,  # seeds the per-trajectory choice among object descriptions
        "easy_max_path_m": 250.0,  # ground-truth path length <= this is "easy"
        "log_period_s": LOG_PERIOD_S,  # an image frame (and one action step) every IMAGE_EVERY = 5 periods
    },
    "mosaic": {"size": 224, "quality": 95, "mode": None},  # mode None -> the preset's
    "hints": {"bearing_noise_deg": 0.0, "noise_seed": 0},
    "geofilter": {
        "bearing_threshold_deg": 60.0,
        # "step": the label's own turn (yaw change to the next image frame / image step); "imu":
        # the IMU's instantaneous yaw rate at the frame
        "yaw_rate_source": "step",
        # None -> one yaw bin per image step of the preset's action space (see `yaw_rate_eps`)
        "yaw_rate_eps_rad_s": None,
        "depth_threshold_m": 20.0,
        "region": [0.0, 1.0, 0.0, 1.0],  # rows y0..y1, columns x0..x1 as fractions; whole map = the paper
    },
    "binning": {},  # everything comes from the preset
    "shards": {"frames_per_shard": 1000, "mcap": True},
}

PRESET_MOSAIC = {"paper": "direct", "aerovla": "aerovla"}
# Every number of the config but the integers: (lowest, highest, whether the lowest itself is
# allowed); the value must be finite, so an infinite highest is excluded too.
NUMBER_RANGES: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("ingest", "quaternion_tolerance"): (0.0, math.inf, True),
    ("ingest", "easy_max_path_m"): (0.0, math.inf, True),
    ("ingest", "log_period_s"): (0.0, math.inf, False),
    ("hints", "bearing_noise_deg"): (0.0, math.inf, True),
    ("geofilter", "bearing_threshold_deg"): (0.0, 180.0, True),  # |bearing| is at most 180
    ("geofilter", "yaw_rate_eps_rad_s"): (0.0, math.inf, True),
    ("geofilter", "depth_threshold_m"): (0.0, 100.0, True),  # depth PNGs hold 0..100 m
}
# Config sections that describe the dataset, not its content: they never change a shard's bytes.
DESCRIPTIVE_KEYS = ("name", "dataset")
_LICENSE = re.compile(r"[a-z0-9][a-z0-9.+-]*")


def _merge(base: dict[str, Any], override: Mapping[str, Any], path: str = "") -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        where = f"{path}{key}"
        if key not in base:
            raise ConfigError(f"unknown config key {where!r}; known: {sorted(base)}")
        if isinstance(base[key], dict):
            if not isinstance(value, Mapping):
                raise ConfigError(f"config key {where!r} must be a table")
            out[key] = _merge(base[key], value, where + ".") if base[key] else dict(value)
        else:
            out[key] = value
    return out


def load_config_file(path: Path) -> dict[str, Any]:
    try:
        text = Path(path).read_bytes()
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
    try:
        if str(path).endswith(".json"):
            return json.loads(text)
        return tomllib.loads(text.decode())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"config {path} does not parse: {e}") from None


def resolve(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults <- overrides, then the preset's choices filled in, then validated."""
    cfg = _merge(DEFAULTS, overrides or {})
    space = preset(cfg["preset"])
    if cfg["mosaic"]["mode"] is None:
        cfg["mosaic"]["mode"] = PRESET_MOSAIC[cfg["preset"]]
    cfg["binning"] = {"preset": space.name, "dx": list(space.dx), "dz": list(space.dz), "dpsi": list(space.dpsi), "land_frames": space.land_frames}
    period = _number(cfg, "ingest", "log_period_s")  # the default yaw_rate_eps is derived from it
    g = cfg["geofilter"]
    if g["yaw_rate_eps_rad_s"] is None:
        step = image_step_s(period)
        g["yaw_rate_eps_rad_s"] = yaw_rate_eps(cfg["preset"], step)
        g["yaw_rate_eps_source"] = f"one yaw bin per image step (bin width / {step:g} s)"
    else:
        g["yaw_rate_eps_source"] = "config"
    _validate(cfg)
    return cfg


def config_image_step_s(cfg: Mapping[str, Any]) -> float:
    """The image step of a resolved config: IMAGE_EVERY (5) log periods."""
    return image_step_s(float(cfg["ingest"]["log_period_s"]))


def yaw_rate_eps(preset_name: str, step_s: float = image_step_s()) -> float:
    """Default 'near zero' yaw rate: a turn smaller than one yaw bin over one image step cannot
    show in the label at all, so such a frame is labelled as straight flight."""
    return PRESETS[preset_name].yaw_bin_width() / step_s


def _number(cfg: Mapping[str, Any], section: str, key: str) -> float:
    """cfg[section][key], a finite number in its NUMBER_RANGES range, or a ConfigError naming it."""
    low, high, low_ok = NUMBER_RANGES[section, key]
    value = cfg[section][key]
    if wanted := number_problem(value, low, high, low_ok=low_ok):
        raise ConfigError(f"{section}.{key} must be {wanted}, got {value!r}")
    return float(value)


def check_dataset_name(name: object) -> str:
    """`name` when it is one folder name (the data card goes to CARD_DIR/NAME/), else ConfigError:
    a config's `name` and a run manifest's dataset name both pass here before a card is written."""
    if not (isinstance(name, str) and name not in ("", ".", "..") and not set(name) & set("/\\\0")):
        raise ConfigError(f"dataset name {name!r} must be one folder name (no '/', '\\', or '..'): "
                          "its data card goes to CARD_DIR/NAME")
    return name


def _validate(cfg: Mapping[str, Any]) -> None:
    if cfg["name"] is not None:
        check_dataset_name(cfg["name"])
    for section, key in NUMBER_RANGES:
        _number(cfg, section, key)
    m = cfg["mosaic"]
    if not (isinstance(m["size"], int) and m["size"] >= 28 and m["size"] % 2 == 0):
        raise ConfigError(f"mosaic.size must be an even integer >= 28, got {m['size']!r}")
    if not (isinstance(m["quality"], int) and 1 <= m["quality"] <= 100):
        raise ConfigError(f"mosaic.quality must be an integer in 1..100, got {m['quality']!r}")
    if m["mode"] not in PRESET_MOSAIC.values():
        raise ConfigError(f"mosaic.mode must be one of {sorted(PRESET_MOSAIC.values())}, got {m['mode']!r}")
    region = cfg["geofilter"]["region"]
    if not (isinstance(region, (list, tuple)) and len(region) == 4
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in region)
            and 0 <= region[0] < region[1] <= 1 and 0 <= region[2] < region[3] <= 1):
        raise ConfigError(f"geofilter.region must be [y0, y1, x0, x1] fractions with y0 < y1 and x0 < x1, got {region!r}")
    if cfg["geofilter"]["yaw_rate_source"] not in YAW_RATE_SOURCES:
        raise ConfigError(f"geofilter.yaw_rate_source must be one of {list(YAW_RATE_SOURCES)}, "
                          f"got {cfg['geofilter']['yaw_rate_source']!r}")
    lic = cfg["dataset"]["license"]
    if not (isinstance(lic, str) and _LICENSE.fullmatch(lic)):
        raise ConfigError(f"dataset.license must be a licence id such as \"cc-by-4.0\" or \"apache-2.0\", got {lic!r}")
    n = cfg["shards"]["frames_per_shard"]
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"shards.frames_per_shard must be a positive integer, got {n!r}")
    size = cfg["ingest"]["image_size"]
    if not (isinstance(size, (list, tuple)) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise ConfigError(f"ingest.image_size must be [width, height] positive integers, got {size!r}")
