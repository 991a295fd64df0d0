"""The geometry filter through the whole pipeline: exact boundaries, side choice, region, audit.

Paper rule: candidate = |bearing| > 60 deg and a straight-flight label, |yaw rate| <= eps (by
default the step yaw rate: the label's own turn); a candidate whose target-side depth minimum is
> 20 m is DROPPED (lateral_clear), <= 20 m is KEPT as an evasion. The terminal frame (LAND) is
never a candidate. Depth PNGs hold counts, metres = count * 100 / 255: count 51 is exactly 20.0 m,
count 52 is 20.39 m.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from factory import SIZE, write_trajectory

from aerialvla.formats.curation_config import yaw_rate_eps
from aerialvla.formats.traveluav.reader import read_json

FRAMES = (0, 5, 10, 15, 20, 25)
CANDIDATES = FRAMES[:-1]  # frame 25 is terminal: LAND, never a straight-flight label
TERMINAL = 25
EPS = yaw_rate_eps("paper")  # the default "near zero" yaw rate (one yaw bin per image step)
# Hovering at (0, 0, -20) with yaw 0, the bearing of (10, y, 0) is atan2(y, 10). No float angle in
# radians converts to exactly 60.0 degrees; these are the closest bearings the pipeline can see.
Y_BELOW_60 = 17.320508075688767  # bearing 59.99999999999999 deg
Y_ABOVE_60 = 17.320508075688775  # bearing 60.00000000000001 deg
Y_60_5 = 10 * math.tan(math.radians(60.5))  # bearing 60.5 deg


def metres(count: int) -> float:
    return count * 100 / 255


def write_counts(traj: Path, side: str, tick: int, counts: np.ndarray) -> None:
    assert cv2.imwrite(str(traj / f"{side}camera_depth" / f"{tick:06d}.png"), counts.astype(np.uint8))


def uniform(count: int) -> np.ndarray:
    return np.full((SIZE, SIZE), count, np.uint8)


def hover(root: Path, uuid: str, target: tuple[float, float, float], **kw) -> Path:
    """Six frames at one pose: every frame has the same bearing."""
    return write_trajectory(root, "MapA", uuid, speed=0.0, target=target, **kw)


def fates(run, traj_id: str) -> dict[int, tuple]:
    return {f: (s, r) for f, (s, _, r, _) in run.fates(traj_id).items()}


ALL_KEPT = {f: ("kept", None) for f in FRAMES}
ALL_DROPPED = {f: ("dropped", "lateral_clear") for f in CANDIDATES} | {TERMINAL: ("kept", None)}


def assert_terminal_not_candidate(run, traj_id: str) -> None:
    row = run.ledger_row(traj_id, TERMINAL)
    assert (row["terminal"], row["candidate"], row["status"]) == (True, False, "kept")
    assert row["explanation"] == "not a candidate: terminal frame (LAND label)"


# ------------------------------------------------------------------ depth threshold

def test_side_depth_exactly_20_m_is_kept_as_evasion_and_count_52_is_dropped(make_run) -> None:
    def build(root: Path) -> None:
        for uuid, count in (("at20", 51), ("above20", 52)):
            d = write_trajectory(root, "MapA", uuid, target=(5.0, 80.0, 0.0))
            for tick in FRAMES:
                write_counts(d, "right", tick, uniform(count))

    run = make_run(build)
    assert fates(run, "MapA/at20") == ALL_KEPT
    assert fates(run, "MapA/above20") == ALL_DROPPED
    for f in CANDIDATES:
        at, above = run.ledger_row("MapA/at20", f), run.ledger_row("MapA/above20", f)
        assert (at["candidate"], at["side"], at["evasion"], at["min_lateral_depth_m"]) == (True, "right", True, 20.0)
        assert (above["candidate"], above["side"], above["evasion"]) == (True, "right", False)
        assert above["min_lateral_depth_m"] == metres(52)
        assert above["detail"].endswith("min right depth 20.39 m > 20 m")
        assert above["detail"] == above["explanation"]
    for t in ("MapA/at20", "MapA/above20"):
        assert_terminal_not_candidate(run, t)
    g = run.manifest["geofilter"]
    assert (g["candidates"], g["dropped"], g["evasions"]) == (10, 5, 5)
    assert run.counts("geofilter") == {"in": 12, "kept": 7, "dropped": {"lateral_clear": 5}, "quarantined": {}}
    evasion = run.part("geofilter", "MapA/at20")
    assert evasion.get_column("evasion").to_list() == [True] * 5 + [False]
    run.assert_reconciled()


def test_one_near_pixel_anywhere_makes_an_evasion(make_run) -> None:
    def build(root: Path) -> None:
        d = write_trajectory(root, "MapA", "t", target=(5.0, 80.0, 0.0))
        for tick in FRAMES:
            counts = uniform(200)
            counts[SIZE - 1, SIZE - 1] = 51 if tick < 15 else 52
            write_counts(d, "right", tick, counts)

    run = make_run(build)
    assert fates(run, "MapA/t") == {0: ("kept", None), 5: ("kept", None), 10: ("kept", None),
                                    15: ("dropped", "lateral_clear"), 20: ("dropped", "lateral_clear"),
                                    25: ("kept", None)}
    run.assert_reconciled()


# ------------------------------------------------------------------ bearing threshold

@pytest.mark.parametrize("y, bearing, candidate", [
    (Y_BELOW_60, 59.99999999999999, False),
    (Y_ABOVE_60, 60.00000000000001, True),
    (Y_60_5, 60.5, True),
    (-Y_BELOW_60, -59.99999999999999, False),
    (-Y_ABOVE_60, -60.00000000000001, True),
    (-Y_60_5, -60.5, True),
])
def test_bearing_threshold_is_strict(make_run, y: float, bearing: float, candidate: bool) -> None:
    run = make_run(lambda root: hover(root, "t", (10.0, y, 0.0)))  # both sides clear (60 m)
    assert fates(run, "MapA/t") == (ALL_DROPPED if candidate else ALL_KEPT)
    for f in CANDIDATES:
        row = run.ledger_row("MapA/t", f)
        assert row["bearing_deg"] == pytest.approx(bearing, abs=1e-12)
        assert row["candidate"] is candidate
        assert row["side"] == (("right" if y > 0 else "left") if candidate else None)
        assert row["min_lateral_depth_m"] == (60.0 if candidate else None)
    run.assert_reconciled()


def test_bearing_equal_to_the_threshold_is_not_a_candidate(make_run) -> None:
    """|bearing| > threshold, strictly: the threshold set to the very bearing the frames have."""
    run = make_run(lambda root: hover(root, "t", (10.0, Y_BELOW_60, 0.0)),
                   config={"geofilter": {"bearing_threshold_deg": 59.99999999999999}})
    assert run.ledger_row("MapA/t", 0)["bearing_deg"] == 59.99999999999999
    assert fates(run, "MapA/t") == ALL_KEPT
    assert run.manifest["geofilter"]["candidates"] == 0
    run.assert_reconciled()


@pytest.mark.parametrize("mcap", [False, True])
def test_target_overhead_has_no_bearing_and_is_not_a_candidate(make_run, mcap: bool) -> None:
    """The released code gives no hint under 0.01 m horizontal distance; the bearing is null."""
    run = make_run(lambda root: hover(root, "t", (0.0, 0.0, 0.0)), config={"shards": {"mcap": mcap}})
    for f in FRAMES:
        row = run.ledger_row("MapA/t", f)
        assert (row["bearing_deg"], row["hint"], row["candidate"], row["status"]) == (None, "", False, "kept")
    run.assert_reconciled()


# ------------------------------------------------------------------ yaw rate threshold

@pytest.mark.parametrize("rate, candidate", [
    (EPS, True), (-EPS, True), (math.nextafter(EPS, math.inf), False), (-math.nextafter(EPS, math.inf), False), (0.0, True),
])
def test_imu_yaw_rate_equal_to_eps_is_a_candidate_and_just_above_is_not(make_run, rate: float, candidate: bool) -> None:
    """With `yaw_rate_source = "imu"` the IMU's value (written as is) decides, to the last bit."""
    # target at ~86 deg right; turning at eps for 2.5 s moves it by 18 deg at most: still > 60
    run = make_run(lambda root: hover(root, "t", (5.0, 80.0, 0.0), yaw_rate=rate),
                   config={"geofilter": {"yaw_rate_source": "imu"}})
    assert run.manifest["geofilter"]["yaw_rate_eps_rad_s"] == EPS
    assert run.manifest["geofilter"]["yaw_rate_source"] == "imu"
    assert fates(run, "MapA/t") == (ALL_DROPPED if candidate else ALL_KEPT)
    for f in CANDIDATES:
        row = run.ledger_row("MapA/t", f)
        assert row["yaw_rate"] == row["yaw_rate_imu"] == rate
        assert abs(row["bearing_deg"]) > 60.0
        assert row["candidate"] is candidate
    run.assert_reconciled()


@pytest.mark.parametrize("factor, candidate", [(0.99, True), (1.01, False), (-0.99, True), (-1.01, False)])
def test_step_yaw_rate_decides_by_default(make_run, factor: float, candidate: bool) -> None:
    """The default rate is the label's own turn: yaw change to the pose one image step later / 0.5 s."""
    rate = factor * EPS
    run = make_run(lambda root: hover(root, "t", (5.0, 80.0, 0.0), yaw_rate=rate))
    assert fates(run, "MapA/t") == (ALL_DROPPED if candidate else ALL_KEPT)
    for f in CANDIDATES:
        row = run.ledger_row("MapA/t", f)
        # 5 ticks of 0.1 s at `rate`: the yaw changes by rate * 0.5 rad, so the step rate is `rate`
        assert row["yaw_rate"] == row["yaw_rate_step"] == pytest.approx(rate, abs=1e-12)
        assert row["candidate"] is candidate
    assert run.ledger_row("MapA/t", TERMINAL)["yaw_rate_step"] is None  # nothing one step after the last frame


def test_a_turning_label_is_no_straight_flight_even_when_the_imu_reads_zero(make_run) -> None:
    """The expert's IMU reads 0 at every tick, but the yaw turns left 0.15 rad per image step (the
    target on the right drifts further right, from 86 to 120 deg): the labels turn (dpsi -0.15 rad),
    so under the default no frame pairs the lateral hint with straight flight."""
    def build(root: Path) -> None:
        d = hover(root, "t", (5.0, 80.0, 0.0), yaw_rate=-0.3)
        for log in sorted((d / "log").glob("*.json")):
            rec = read_json(log)
            rec["sensors"]["imu"]["angular_velocity"] = [0.0, 0.0, 0.0]
            log.write_text(json.dumps(rec))

    step = make_run(build)
    imu = make_run(config={"geofilter": {"yaw_rate_source": "imu"}}, out="imu")
    for f in CANDIDATES:
        row = step.ledger_row("MapA/t", f)
        assert (row["yaw_rate_imu"], row["candidate"]) == (0.0, False)
        assert row["yaw_rate_step"] == pytest.approx(-0.3, abs=1e-12)
        assert row["explanation"] == f"not a candidate: |step yaw rate| 0.3000 > eps {EPS:.4f} rad/s"
    assert step.manifest["geofilter"]["candidates"] == 0
    assert imu.manifest["geofilter"]["candidates"] > 0  # the instantaneous rate saw straight flight


def test_yaw_rate_eps_from_config(make_run) -> None:
    run = make_run(lambda root: hover(root, "t", (5.0, 80.0, 0.0), yaw_rate=0.05),
                   config={"geofilter": {"yaw_rate_eps_rad_s": 0.0501}})
    assert run.manifest["geofilter"]["yaw_rate_eps_rad_s"] == 0.0501
    assert run.manifest["geofilter"]["yaw_rate_eps_source"] == "config"
    assert fates(run, "MapA/t") == ALL_DROPPED


# ------------------------------------------------------------------ side

@pytest.mark.parametrize("target_y, left, right, side, fate", [
    (80.0, 60.0, 10.0, "right", ("kept", None)),  # right target, right near: evasion
    (80.0, 10.0, 60.0, "right", ("dropped", "lateral_clear")),  # right target, only the LEFT is near: clear
    (-80.0, 10.0, 60.0, "left", ("kept", None)),
    (-80.0, 60.0, 10.0, "left", ("dropped", "lateral_clear")),
])
def test_side_is_chosen_by_bearing_sign(make_run, target_y: float, left: float, right: float, side: str, fate: tuple) -> None:
    run = make_run(lambda root: write_trajectory(root, "MapA", "t", target=(5.0, target_y, 0.0),
                                                 left_depth_m=left, right_depth_m=right))
    near = metres(int(np.rint(10.0 * 2.55)))
    for f in CANDIDATES:
        row = run.ledger_row("MapA/t", f)
        assert (row["status"], row["reason"]) == fate
        assert (row["candidate"], row["side"]) == (True, side)
        assert row["min_lateral_depth_m"] == (near if fate[0] == "kept" else 60.0)
        assert row["evasion"] is (fate[0] == "kept")
        assert (row["bearing_deg"] > 0) is (side == "right")
    run.assert_reconciled()


# ------------------------------------------------------------------ region

def _obstacle_rows(rows: slice) -> np.ndarray:
    counts = uniform(200)  # 78 m: clear
    counts[rows, :] = 13  # 5 m: an obstacle
    return counts


@pytest.mark.parametrize("rows, region, fate", [
    (slice(0, 16), [0.0, 1.0, 0.0, 1.0], ("kept", None)),  # the paper: whole map
    (slice(0, 16), [0.25, 1.0, 0.0, 1.0], ("dropped", "lateral_clear")),  # rows 16.. only: obstacle unseen
    (slice(0, 17), [0.25, 1.0, 0.0, 1.0], ("kept", None)),  # row 16 is the region's first row
    (slice(48, 64), [0.0, 0.75, 0.0, 1.0], ("dropped", "lateral_clear")),  # rows ..47 only
    (slice(47, 64), [0.0, 0.75, 0.0, 1.0], ("kept", None)),
])
def test_region_restricts_the_depth_rows(make_run, rows: slice, region: list[float], fate: tuple) -> None:
    def build(root: Path) -> None:
        d = write_trajectory(root, "MapA", "t", target=(5.0, 80.0, 0.0))
        for tick in FRAMES:
            write_counts(d, "right", tick, _obstacle_rows(rows))

    run = make_run(build, config={"geofilter": {"region": region}})
    assert run.manifest["geofilter"]["region"] == region
    for f in CANDIDATES:
        row = run.ledger_row("MapA/t", f)
        assert (row["status"], row["reason"]) == fate
        assert row["min_lateral_depth_m"] == metres(13 if fate[0] == "kept" else 200)
    run.assert_reconciled()


def test_region_restricts_the_depth_columns(make_run) -> None:
    def build(root: Path) -> None:
        d = write_trajectory(root, "MapA", "t", target=(5.0, 80.0, 0.0))
        for tick in FRAMES:
            counts = uniform(200)
            counts[:, :32] = 13
            write_counts(d, "right", tick, counts)

    run = make_run(build, config={"geofilter": {"region": [0.0, 1.0, 0.5, 1.0]}})
    assert fates(run, "MapA/t") == ALL_DROPPED


# ------------------------------------------------------------------ manifest and ledger audit

def _mixed(root: Path) -> None:
    write_trajectory(root, "MapA", "ahead")  # bearing ~27 deg: no candidate
    write_trajectory(root, "MapA", "clear", target=(5.0, 80.0, 0.0))  # 5 dropped, the terminal frame kept
    write_trajectory(root, "MapA", "near", target=(5.0, -80.0, 0.0), left_depth_m=10.0)  # 5 evasions
    broken = write_trajectory(root, "MapB", "broken")
    (broken / "frontcamera" / "000010.png").write_bytes(b"")  # quarantined at ingest: geofilter never sees it


def test_drop_percent_uses_the_ingest_input(make_run) -> None:
    run = make_run(_mixed)
    t, g = run.manifest["totals"], run.manifest["geofilter"]
    assert (t["in"], run.counts("geofilter")["in"]) == (24, 23)
    assert (g["candidates"], g["dropped"], g["evasions"]) == (10, 5, 5)
    assert g["drop_percent_of_input"] == 5 * 100 / 24  # 20.833..., not / 23 (the geofilter's own input)
    run.assert_reconciled()


def test_drop_percent_is_exact(make_run) -> None:
    def build(root: Path) -> None:
        _mixed(root)
        write_trajectory(root, "MapC", "more", n_frames=3)

    run = make_run(build)
    t, g = run.manifest["totals"], run.manifest["geofilter"]
    assert (t["in"], g["dropped"]) == (27, 5)
    assert g["drop_percent_of_input"] == 5 * 100 / 27  # 18.51851851851852, not a rounded 18.5185


def test_ledger_carries_the_measurements_of_dropped_frames(make_run) -> None:
    run = make_run(_mixed)
    dropped = run.ledger.filter(run.ledger["status"] == "dropped").sort("frame")
    assert dropped.get_column("traj_id").to_list() == ["MapA/clear"] * 5
    assert set(dropped.get_column("stage").to_list()) == {"geofilter"}
    for row in dropped.iter_rows(named=True):
        log = read_json(run.src / "MapA" / "clear" / "log" / f"{row['frame']:06d}.json")
        x, y, _ = log["sensors"]["state"]["position"]
        assert row["bearing_deg"] == pytest.approx(math.degrees(math.atan2(80.0 - y, 5.0 - x)), abs=1e-9)
        assert row["hint"] == "to your right"
        assert row["yaw_rate"] == row["yaw_rate_step"] == 0.0
        assert (row["candidate"], row["side"], row["min_lateral_depth_m"], row["evasion"]) == (True, "right", 60.0, False)
        assert row["detail"] == (f"DROP lateral_clear: |bearing| {abs(row['bearing_deg']):.1f} > 60 deg, |step yaw rate| "
                                 f"0.0000 <= {EPS:.4f} rad/s, min right depth 60.00 m > 20 m")
        assert row["shard"] is None
    near = run.ledger.filter(run.ledger["traj_id"] == "MapA/near")
    assert near.get_column("evasion").to_list() == [True] * 5 + [False]
    assert near.get_column("side").to_list() == ["left"] * 5 + [None]
    ahead = run.ledger.filter(run.ledger["traj_id"] == "MapA/ahead")
    assert ahead.get_column("candidate").to_list() == [False] * 6
    assert ahead.get_column("min_lateral_depth_m").to_list() == [None] * 6
    run.assert_reconciled()


def test_evasion_flag_reaches_the_shards(make_run) -> None:
    import pyarrow.parquet as pq

    run = make_run(_mixed)
    rows = []
    for rec in run.manifest["shards"]:
        if rec["format"] == "parquet":
            rows += pq.read_table(run.out / rec["path"], columns=["traj_id", "evasion"]).to_pylist()
    evasions = sorted({r["traj_id"] for r in rows if r["evasion"]})
    assert evasions == ["MapA/near"]
    assert sum(r["evasion"] for r in rows) == 5
    assert [r for r in rows if r["traj_id"] == "MapA/clear"] == [{"traj_id": "MapA/clear", "evasion": False}]  # its LAND frame
