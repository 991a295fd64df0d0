import numpy as np
import pytest

from aerialvla.kernel.errors import ConfigError
from aerialvla.kernel.geofilter import LATERAL_CLEAR, FilterParams, decide, min_depth_m, not_candidate_because, region_slice

P = FilterParams(yaw_rate_eps_rad_s=0.1)


def _depth(count: int, shape=(64, 64)) -> np.ndarray:
    return np.full(shape, count, np.uint8)


def _never(side: str) -> np.ndarray:
    raise AssertionError(f"the {side} depth map was read for a non-candidate")


def test_candidate_needs_strictly_lateral_bearing_and_small_yaw_rate() -> None:
    assert not_candidate_because(60.0, 0.0, False, P) == "|bearing| 60.0 <= 60 deg"
    assert not_candidate_because(60.0001, 0.0, False, P) is None and not_candidate_because(-60.0001, 0.0, False, P) is None
    assert not_candidate_because(90.0, 0.1, False, P) is None and not_candidate_because(90.0, -0.1, False, P) is None
    assert not_candidate_because(90.0, 0.1000001, False, P) == "|step yaw rate| 0.1000 > eps 0.1000 rad/s"
    assert not_candidate_because(None, 0.0, False, P) == "no bearing (target overhead)"
    assert not_candidate_because(90.0, None, False, P) == "no step yaw rate"


def test_terminal_frames_are_never_candidates() -> None:
    d = decide(90.0, 0.0, _never, P, terminal=True)
    assert (d.candidate, d.drop, d.reason, d.evasion) == (False, False, None, False)
    assert d.explanation == "not a candidate: terminal frame (LAND label)"


def test_twenty_metres_is_count_51_and_keeps_the_frame_as_evasion() -> None:
    d = decide(90.0, 0.0, lambda side: _depth(51), P)
    assert d.candidate and not d.drop and d.evasion and d.min_lateral_depth_m == 20.0 and d.side == "right"
    assert d.reason is None
    assert d.explanation == ("KEEP evasion: |bearing| 90.0 > 60 deg, |step yaw rate| 0.0000 <= 0.1000 rad/s, "
                             "min right depth 20.00 m <= 20 m")
    d = decide(-90.0, 0.05, lambda side: _depth(52), P)
    assert d.drop and not d.evasion and d.side == "left" and d.min_lateral_depth_m == pytest.approx(20.392, abs=1e-3)
    assert d.reason == LATERAL_CLEAR
    assert d.explanation == ("DROP lateral_clear: |bearing| 90.0 > 60 deg, |step yaw rate| 0.0500 <= 0.1000 rad/s, "
                             "min left depth 20.39 m > 20 m")


def test_the_rate_source_names_itself_in_the_explanation() -> None:
    imu = FilterParams(yaw_rate_eps_rad_s=0.1, yaw_rate_source="imu")
    assert decide(90.0, 0.2, _never, imu).explanation == "not a candidate: |IMU yaw rate| 0.2000 > eps 0.1000 rad/s"


def test_depth_is_read_only_for_candidates_and_from_the_target_side() -> None:
    asked: list[str] = []

    def depth(side: str) -> np.ndarray:
        asked.append(side)
        return _depth(200)

    assert decide(30.0, 0.0, depth, P).candidate is False and asked == []
    decide(-150.0, 0.0, depth, P)
    assert asked == ["left"]


def test_params_from_a_resolved_config_section() -> None:
    section = {"bearing_threshold_deg": 45, "yaw_rate_source": "imu", "yaw_rate_eps_rad_s": 0.2,
               "depth_threshold_m": 15, "region": [0.25, 0.75, 0, 1], "yaw_rate_eps_source": "config"}
    assert FilterParams.from_config(section) == FilterParams(45.0, 0.2, 15.0, (0.25, 0.75, 0.0, 1.0), "imu")
    with pytest.raises(ConfigError, match="yaw_rate_source"):
        FilterParams.from_config(section | {"yaw_rate_source": "gyro"})


def test_region_restricts_the_minimum() -> None:
    img = _depth(200)
    img[:8] = 10  # something close in the top eighth only
    assert min_depth_m(img, (0.0, 1.0, 0.0, 1.0)) == pytest.approx(10 * 100 / 255)
    assert min_depth_m(img, (0.25, 0.75, 0.0, 1.0)) == pytest.approx(200 * 100 / 255)
    assert region_slice((64, 64), (0.25, 0.75, 0.5, 1.0)) == (slice(16, 48), slice(32, 64))
    assert region_slice((64, 64), (0.999, 1.0, 0.0, 0.001)) == (slice(63, 64), slice(0, 1))  # never empty
