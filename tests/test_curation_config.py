import json
import math

import pytest

from aerialvla.formats.curation_config import load_config_file, resolve, yaw_rate_eps
from aerialvla.kernel.errors import ConfigError


def test_defaults_follow_the_paper() -> None:
    cfg = resolve()
    assert cfg["preset"] == "paper" and cfg["mosaic"]["mode"] == "direct"
    assert cfg["binning"] == {"preset": "paper", "dx": [0.0, 5.0], "dz": [-5.0, 5.0], "dpsi": [-math.pi, math.pi], "land_frames": 1}
    # one yaw bin (2 pi / 98 rad) per 0.5 s image step
    assert cfg["geofilter"]["yaw_rate_eps_rad_s"] == pytest.approx(2 * math.pi / 98 / 0.5)
    assert cfg["geofilter"]["region"] == [0.0, 1.0, 0.0, 1.0]
    assert cfg["geofilter"]["yaw_rate_source"] == "step" and cfg["dataset"] == {"license": "unknown"}


def test_the_image_step_follows_the_log_period() -> None:
    # 5 log periods of 0.2 s: one yaw bin (2 pi / 98 rad) per 1.0 s
    cfg = resolve({"ingest": {"log_period_s": 0.2}})
    assert cfg["geofilter"]["yaw_rate_eps_rad_s"] == pytest.approx(2 * math.pi / 98 / 1.0)
    assert cfg["geofilter"]["yaw_rate_eps_source"] == "one yaw bin per image step (bin width / 1 s)"


def test_aerovla_preset_switches_its_conventions() -> None:
    cfg = resolve({"preset": "aerovla"})
    assert cfg["mosaic"]["mode"] == "aerovla" and cfg["binning"]["land_frames"] == 2
    assert cfg["binning"]["dpsi"] == [-1.1, 1.1]
    assert cfg["geofilter"]["yaw_rate_eps_rad_s"] == pytest.approx(yaw_rate_eps("aerovla")) == pytest.approx(2.2 / 98 / 0.5)
    assert resolve({"preset": "aerovla", "mosaic": {"mode": "direct"}})["mosaic"]["mode"] == "direct"


@pytest.mark.parametrize("bad", [
    {"presett": "paper"}, {"preset": "fast"}, {"mosaic": {"size": 225}}, {"mosaic": {"quality": 101}},
    {"geofilter": {"region": [0.5, 0.2, 0, 1]}}, {"shards": {"frames_per_shard": 0}}, {"hints": {"bearing_noise_deg": -1}},
    {"mosaic": 3}, {"geofilter": {"yaw_rate_source": "gyro"}}, {"ingest": {"log_period_s": 0}},
    {"dataset": {"license": "CC BY 4.0"}}, {"dataset": {"license": ""}}, {"dataset": {"licence": "mit"}},
])
def test_bad_config_is_a_named_error(bad) -> None:
    with pytest.raises(ConfigError):
        resolve(bad)


@pytest.mark.parametrize("section, key, value, wanted", [
    ("geofilter", "bearing_threshold_deg", math.nan, "in [0, 180]"),
    ("geofilter", "bearing_threshold_deg", 181.0, "in [0, 180]"),
    ("geofilter", "depth_threshold_m", math.nan, "in [0, 100]"),
    ("geofilter", "depth_threshold_m", 100.5, "in [0, 100]"),
    ("geofilter", "yaw_rate_eps_rad_s", math.inf, ">= 0"),
    ("geofilter", "yaw_rate_eps_rad_s", "0.1", ">= 0"),
    ("ingest", "log_period_s", math.inf, "> 0"),
    ("ingest", "log_period_s", 0, "> 0"),
    ("ingest", "quaternion_tolerance", math.nan, ">= 0"),
    ("ingest", "easy_max_path_m", -1.0, ">= 0"),
    ("hints", "bearing_noise_deg", math.nan, ">= 0"),
    ("hints", "bearing_noise_deg", True, ">= 0"),
])
def test_every_number_is_finite_and_in_range(section, key, value, wanted) -> None:
    with pytest.raises(ConfigError) as e:
        resolve({section: {key: value}})
    assert str(e.value) == f"{section}.{key} must be a finite number {wanted}, got {value!r}"


def test_a_region_of_text_is_a_named_error() -> None:
    with pytest.raises(ConfigError, match="geofilter.region"):
        resolve({"geofilter": {"region": ["a", 1.0, 0.0, 1.0]}})


def test_license_reaches_the_resolved_config() -> None:
    assert resolve({"dataset": {"license": "cc-by-4.0"}})["dataset"]["license"] == "cc-by-4.0"


def test_config_files(tmp_path) -> None:
    (tmp_path / "c.toml").write_text('preset = "aerovla"\n[shards]\nframes_per_shard = 10\n')
    (tmp_path / "c.json").write_text(json.dumps({"hints": {"bearing_noise_deg": 5.0}}))
    (tmp_path / "bad.toml").write_text("preset = ")
    assert resolve(load_config_file(tmp_path / "c.toml"))["shards"]["frames_per_shard"] == 10
    assert resolve(load_config_file(tmp_path / "c.json"))["hints"]["bearing_noise_deg"] == 5.0
    with pytest.raises(ConfigError, match="does not parse"):
        load_config_file(tmp_path / "bad.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config_file(tmp_path / "missing.toml")


@pytest.mark.parametrize("size", [5, [1, 2, 3], [256], "256x256", [256, 0], [256.0, 256], [True, 256]])
def test_an_image_size_of_another_shape_is_a_named_error(size) -> None:
    with pytest.raises(ConfigError) as e:  # a number or a list of three once raised TypeError / ValueError
        resolve({"ingest": {"image_size": size}})
    assert str(e.value) == f"ingest.image_size must be [width, height] positive integers, got {size!r}"
