"""The binning stage through the pipeline: hand-computed bins, the dz sign of a climb, LAND frames,
clip counts, for both presets.

Bins: bin = int((clip(v) - min) / (max - min) * 98). paper: dx [0, 5], dz [-5, 5], dpsi [-pi, pi];
aerovla: dpsi [-1.1, 1.1] and LAND on the last two frames.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from factory import write_trajectory

from aerialvla.formats.traveluav.layout import IMAGE_EVERY
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.formats.traveluav.recording import TrajectoryWriter, make_log_record
from aerialvla.kernel.geometry import quat_from_euler

FRAMES = (0, 5, 10, 15, 20, 25)


def flight(root: Path, uuid: str, *, step: tuple[float, float, float], yaw_rate: float = 0.0, n_frames: int = 6) -> None:
    """Start at (0, 0, -30) heading north, each log tick moving `step`/5 (NED) and turning
    yaw_rate * 0.1 rad: per image step the world offset is `step` and the yaw change yaw_rate * 0.5."""
    write_trajectory(root, "MapA", uuid, n_frames=n_frames, target=(0.0, 0.0, 0.0))  # images, depths, mark
    for tick in range((n_frames - 1) * IMAGE_EVERY + 1):
        k = tick / IMAGE_EVERY
        pos = (step[0] * k, step[1] * k, -30.0 + step[2] * k)
        rec = make_log_record(tick, pos, quat_from_euler(0.0, 0.0, yaw_rate * tick * 0.1),
                                 imu_angular_velocity=(0.0, 0.0, yaw_rate))
        TrajectoryWriter(root, "MapA", uuid).write_log(tick, rec)


def binning(run, uuid: str) -> dict[int, dict]:
    return {r["frame"]: r for r in run.part("binning", f"MapA/{uuid}").iter_rows(named=True)}


def test_a_climb_is_negative_dz_and_a_descent_positive(make_run) -> None:
    def build(root: Path) -> None:
        flight(root, "climb", step=(0.0, 0.0, -1.0))  # 1 m up per image step: NED z decreases
        flight(root, "descend", step=(0.0, 0.0, 1.5))

    run = make_run(build)
    climb, descend = binning(run, "climb"), binning(run, "descend")
    for f in FRAMES[:-1]:
        assert climb[f]["action_dz"] == pytest.approx(-1.0, abs=1e-12)
        assert climb[f]["bin_dz"] == 39  # int(4 / 10 * 98) = int(39.2)
        assert climb[f]["action_text"] == "00 39 49"
        assert descend[f]["action_dz"] == pytest.approx(1.5, abs=1e-12)
        assert descend[f]["bin_dz"] == 63  # int(6.5 / 10 * 98) = int(63.7)
    assert climb[25]["action_text"] == descend[25]["action_text"] == "00 49 49 LAND"
    run.assert_reconciled()


def test_forward_and_turn_bins_are_hand_computed(make_run) -> None:
    """2 m north per step while turning right at 0.2 rad/s from north: in the heading frame of the
    earlier frame dx = 2 cos(psi0), and dpsi = 0.1 rad per step."""
    run = make_run(lambda root: flight(root, "turn", step=(2.0, 0.0, 0.0), yaw_rate=0.2))
    rows = binning(run, "turn")
    for i, f in enumerate(FRAMES[:-1]):
        psi0 = 0.2 * f * 0.1
        assert rows[f]["action_dx"] == pytest.approx(2.0 * math.cos(psi0), abs=1e-12)
        assert rows[f]["action_dpsi"] == pytest.approx(0.1, abs=1e-12)
        assert rows[f]["bin_dpsi"] == 50  # int((0.1 + pi) / (2 pi) * 98) = int(50.56)
    assert rows[0]["bin_dx"] == 39  # int(2 / 5 * 98) = int(39.2)
    assert rows[20]["bin_dx"] == 36  # psi0 = 0.4 rad: 2 cos(0.4) = 1.8421 m, int(36.11)
    run.assert_reconciled()


@pytest.mark.parametrize("preset, land_frames, mode", [("paper", 1, "direct"), ("aerovla", 2, "aerovla")])
def test_presets_set_land_frames_the_yaw_range_and_the_mosaic_mode(make_run, preset: str, land_frames: int,
                                                                   mode: str) -> None:
    """A hard right turn at 2.4 rad/s, 1.2 rad per image step: inside the paper's +-pi, beyond
    aerovla's +-1.1, so aerovla clips dpsi high on every frame that is not LAND and paper never."""
    run = make_run(lambda root: flight(root, "hard", step=(1.0, 0.0, 0.0), yaw_rate=2.4), config={"preset": preset})
    rows = binning(run, "hard")
    land = [f for f in FRAMES if rows[f]["land"]]
    assert land == list(FRAMES[-land_frames:])
    assert all(rows[f]["action_text"] == "00 49 49 LAND" for f in land)
    moving = [f for f in FRAMES if f not in land]
    clips = run.manifest["clips"]["dpsi"]
    if preset == "aerovla":
        assert clips == {"low": 0, "high": len(moving)} and all(rows[f]["bin_dpsi"] == 98 for f in moving)
        assert all(rows[f]["clip_high"] == ["dpsi"] for f in moving)
    else:
        assert clips == {"low": 0, "high": 0}
        assert all(rows[f]["bin_dpsi"] == 67 for f in moving)  # int((1.2 + pi) / (2 pi) * 98) = int(67.7)
    assert run.manifest["land_count"] == land_frames
    assert run.manifest["config"]["mosaic"]["mode"] == mode
    run.assert_reconciled()


def test_the_aerovla_mosaic_reaches_the_shards(make_run) -> None:
    """The shard image is the aerovla mode's mosaic of the stored views (not the direct mode's)."""
    from aerialvla.kernel.mosaic import compose, encode_jpeg

    run = make_run(lambda root: flight(root, "m", step=(1.0, 0.0, 0.0)), config={"preset": "aerovla"})
    front = decode_png((run.src / "MapA" / "m" / "frontcamera" / "000005.png").read_bytes())
    down = decode_png((run.src / "MapA" / "m" / "downcamera" / "000005.png").read_bytes())
    image = run.part("mosaic", "MapA/m").filter(run.part("mosaic", "MapA/m")["frame"] == 5)["mosaic"][0]
    size, quality = run.manifest["config"]["mosaic"]["size"], run.manifest["config"]["mosaic"]["quality"]
    assert image == encode_jpeg(compose(front, down, size=size, mode="aerovla"), quality=quality)
    assert image != encode_jpeg(compose(front, down, size=size, mode="direct"), quality=quality)
    assert np.frombuffer(image, np.uint8)[:2].tolist() == [0xFF, 0xD8]
