import numpy as np
import pytest

from aerialvla.geofilter import FilterParams, decide, is_candidate, min_depth_m, region_slice

P = FilterParams(yaw_rate_eps_rad_s=0.1)


def _depth(count: int, shape=(64, 64)) -> np.ndarray:
    return np.full(shape, count, np.uint8)


def test_candidate_needs_strictly_lateral_bearing_and_small_yaw_rate() -> None:
    assert not is_candidate(60.0, 0.0, P) and is_candidate(60.0001, 0.0, P) and is_candidate(-60.0001, 0.0, P)
    assert is_candidate(90.0, 0.1, P) and is_candidate(90.0, -0.1, P) and not is_candidate(90.0, 0.1000001, P)
    assert not is_candidate(None, 0.0, P) and not is_candidate(90.0, None, P)


def test_twenty_metres_is_count_51_and_keeps_the_frame_as_evasion() -> None:
    d = decide(90.0, 0.0, lambda side: _depth(51), P)
    assert d.candidate and not d.drop and d.evasion and d.min_lateral_depth_m == 20.0 and d.side == "right"
    d = decide(-90.0, 0.0, lambda side: _depth(52), P)
    assert d.drop and not d.evasion and d.side == "left" and d.min_lateral_depth_m == pytest.approx(20.392, abs=1e-3)


def test_depth_is_read_only_for_candidates_and_from_the_target_side() -> None:
    asked: list[str] = []

    def depth(side: str) -> np.ndarray:
        asked.append(side)
        return _depth(200)

    assert decide(30.0, 0.0, depth, P).candidate is False and asked == []
    decide(-150.0, 0.0, depth, P)
    assert asked == ["left"]


def test_region_restricts_the_minimum() -> None:
    img = _depth(200)
    img[:8] = 10  # something close in the top eighth only
    assert min_depth_m(img, (0.0, 1.0, 0.0, 1.0)) == pytest.approx(10 * 100 / 255)
    assert min_depth_m(img, (0.25, 0.75, 0.0, 1.0)) == pytest.approx(200 * 100 / 255)
    assert region_slice((64, 64), (0.25, 0.75, 0.5, 1.0)) == (slice(16, 48), slice(32, 64))
    assert region_slice((64, 64), (0.999, 1.0, 0.0, 0.001)) == (slice(63, 64), slice(0, 1))  # never empty
