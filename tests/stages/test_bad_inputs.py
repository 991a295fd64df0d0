"""Broken inputs through the whole pipeline: one good trajectory beside one broken one.

Each case asserts that the run completes, that every frame of the broken trajectory has exactly
the fate (status, deciding stage, reason code, detail naming the file/problem) the code promises,
that the good trajectory loses nothing, and that every count reconciles (`validate` included).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from factory import SIZE, view, write_trajectory

from aerialvla.formats.traveluav.layout import CAMERAS
from aerialvla.formats.traveluav.recording import TrajectoryWriter, write_split_files

GOOD, BAD = "MapA/good", "MapB/bad"
FRAMES = (0, 5, 10, 15, 20, 25)
KEPT = ("kept", "shards", None, None)
RIGHT_TARGET = (5.0, 80.0, 0.0)  # bearing 86-90 deg for the whole flight: every frame is a geofilter candidate


def q(stage: str, reason: str, detail: str) -> tuple[str, str, str, str]:
    return ("quarantined", stage, reason, detail)


def gap(tick: int, why: str) -> tuple[str, str, str, str]:
    """The frame before a tick without a usable pose: its action has nothing to span to."""
    return ("dropped", "ingest", "next_frame_gap", f"no pose one image step later (tick {tick}) to measure the action to: {why}")


def bad_dir(root: Path) -> Path:
    return root / "MapB" / "bad"


def write_bad(root: Path, **kw: Any) -> Path:
    return write_trajectory(root, "MapB", "bad", **kw)


def edit_log(root: Path, tick: int, edit: Callable[[dict[str, Any]], None]) -> None:
    path = bad_dir(root) / "log" / f"{tick:06d}.json"
    rec = json.loads(path.read_text())
    edit(rec)
    path.write_text(json.dumps(rec))  # json.dumps writes NaN / Infinity for non-finite floats


def state(rec: dict[str, Any]) -> dict[str, Any]:
    return rec["sensors"]["state"]


def outside_png(root: Path) -> Path:
    path = root.parent / "outside" / "image.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), view(99))
    return path


# ------------------------------------------------------------------ the broken trajectories

def truncated_front(root: Path) -> None:
    p = write_bad(root) / "frontcamera" / "000010.png"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def truncated_down(root: Path) -> None:
    p = write_bad(root) / "downcamera" / "000015.png"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def zero_byte_front(root: Path) -> None:
    (write_bad(root) / "frontcamera" / "000010.png").write_bytes(b"")


def not_a_png(root: Path) -> None:
    (write_bad(root) / "frontcamera" / "000010.png").write_bytes(b"GIF89a" + bytes(100))


def missing_down_folder(root: Path) -> None:
    shutil.rmtree(write_bad(root) / "downcamera")


def small_front(root: Path) -> None:
    cv2.imwrite(str(write_bad(root) / "frontcamera" / "000010.png"), view(1, 32))


def gray_front(root: Path) -> None:
    cv2.imwrite(str(write_bad(root) / "frontcamera" / "000010.png"), view(1)[..., 0])


def rgb_right_depth(root: Path) -> None:
    d = write_bad(root, target=RIGHT_TARGET, right_depth_m=10.0)
    cv2.imwrite(str(d / "rightcamera_depth" / "000010.png"), np.full((SIZE, SIZE, 3), 25, np.uint8))


def missing_right_depth(root: Path) -> None:
    d = write_bad(root, target=RIGHT_TARGET, right_depth_m=10.0)
    (d / "rightcamera_depth" / "000015.png").unlink()


def missing_log(root: Path) -> None:
    (write_bad(root) / "log" / "000010.json").unlink()


def unparsable_log(root: Path) -> None:
    (write_bad(root) / "log" / "000010.json").write_text('{"frame": 10, "sensors": ')


def log_without_orientation(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r).pop("orientation"))


def nan_position(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r)["position"].__setitem__(0, math.nan))


def inf_position(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r)["position"].__setitem__(2, math.inf))


def long_quaternion(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r).__setitem__("orientation", [0.0, 0.0, 0.0, 2.0]))


def zero_quaternion(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r).__setitem__("orientation", [0.0, 0.0, 0.0, 0.0]))


def duplicate_front(root: Path) -> None:
    d = write_bad(root) / "frontcamera"
    shutil.copy(d / "000005.png", d / "5.png")


def duplicate_log(root: Path) -> None:
    d = write_bad(root) / "log"
    shutil.copy(d / "000005.json", d / "5.json")


def missing_front_image(root: Path) -> None:
    (write_bad(root) / "frontcamera" / "000010.png").unlink()


def decreasing_timestamp(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: state(r).__setitem__("timestamp", 500_000_000))  # tick 9 says 900 ms


def wrong_frame_field(root: Path) -> None:
    write_bad(root)
    edit_log(root, 10, lambda r: r.__setitem__("frame", 11))


def one_frame(root: Path) -> None:
    write_bad(root, n_frames=1)


def no_image_frames(root: Path) -> None:
    d = write_bad(root)
    for cam in CAMERAS:
        shutil.rmtree(d / cam)


def two_frames_one_broken(root: Path) -> None:
    (write_bad(root, n_frames=2) / "frontcamera" / "000005.png").write_bytes(b"")


def missing_mark(root: Path) -> None:
    (write_bad(root) / "mark.json").unlink()


def mark_without_target(root: Path) -> None:
    (write_bad(root) / "mark.json").write_text(json.dumps({"object_name": "target_truck", "start": None}))


def empty_descriptions(root: Path) -> None:
    write_bad(root)
    TrajectoryWriter(root, "MapB", "bad").write_descriptions([])


def split_names_ghost(root: Path) -> None:
    write_bad(root)
    write_split_files(root, {"train": [(GOOD, 6), (BAD, 6), ("MapC/ghost", 3)]})


def symlinked_trajectory(root: Path) -> None:
    real = write_trajectory(root.parent / "outside", "MapB", "bad")
    (root / "MapB").mkdir()
    os.symlink(real, bad_dir(root))


def split_with_dotdot(root: Path) -> None:
    write_bad(root)
    write_trajectory(root.parent / "outside", "x", "y")  # a real trajectory the '..' entry points at
    write_split_files(root, {"train": [(GOOD, 6), (BAD, 6), ("../outside/x", 2)]})


def symlinked_front(root: Path) -> None:
    p = write_bad(root) / "frontcamera" / "000010.png"
    p.unlink()
    os.symlink(outside_png(root), p)


def symlinked_log(root: Path) -> None:
    p = write_bad(root) / "log" / "000010.json"
    target = root.parent / "outside" / "000010.json"
    target.parent.mkdir(parents=True, exist_ok=True)
    p.rename(target)
    os.symlink(target, p)


def symlinked_right_depth(root: Path) -> None:
    p = write_bad(root, target=RIGHT_TARGET, right_depth_m=10.0) / "rightcamera_depth" / "000010.png"
    target = root.parent / "outside" / "depth.png"
    target.parent.mkdir(parents=True, exist_ok=True)
    p.rename(target)
    os.symlink(target, p)


# ------------------------------------------------------------------ expectations

FEWER = "fewer than 2 usable image frames"
LACKS = "log/000010.json: log record lacks sensors.state.position/orientation"
LONG_Q = "orientation norm 2.000000 differs from 1 by more than 0.001"
DUP_LOG = "log tick 5 has 2 files: ['000005.json', '5.json']"
NON_MONOTONIC = "log tick 10 timestamp 500000000 <= previous 900000000"


@dataclass(frozen=True)
class Case:
    build: Callable[[Path], None]
    fates: dict[int, tuple[str, str, str | None, str | None]]  # frames of BAD not kept; the rest must be kept
    frames: tuple[int, ...] = FRAMES  # BAD's image frames
    traj: tuple[str, str | None, str | None] = ("kept", None, None)  # BAD's trajectories.parquet status, reason, detail
    extra_traj: dict[str, tuple[str, str, str]] = field(default_factory=dict)  # other named trajectories' rows (no frames)
    detail_prefix: bool = False  # the detail ends in a library message: match its start only


def all_frames(stage: str, reason: str, detail: str, frames: tuple[int, ...] = FRAMES) -> dict[int, tuple[str, str, str, str]]:
    return {f: q(stage, reason, detail) for f in frames}


CASES: dict[str, Case] = {
    "truncated_png": Case(truncated_front, {10: q("mosaic", "decode_failed", "frontcamera/000010.png: PNG cannot be decoded (truncated or corrupt)")}),
    "truncated_down_png": Case(truncated_down, {15: q("mosaic", "decode_failed", "downcamera/000015.png: PNG cannot be decoded (truncated or corrupt)")}),
    "zero_byte_png": Case(zero_byte_front, {10: q("ingest", "bad_image", "frontcamera/000010.png: zero-byte PNG")}),
    "not_a_png": Case(not_a_png, {10: q("ingest", "bad_image", "frontcamera/000010.png: not a PNG (bad signature or truncated header)")}),
    "missing_camera": Case(missing_down_folder, all_frames("ingest", "missing_camera", "downcamera/ folder is missing"),
                           traj=("quarantined", "missing_camera", "every image frame is quarantined or dropped: missing_camera 6")),
    "image_size": Case(small_front, {10: q("ingest", "image_size", "frontcamera/000010.png is 32x32, expected 64x64")}),
    "image_channels": Case(gray_front, {10: q("ingest", "image_channels", "frontcamera/000010.png has 1 channel(s) at 8 bit, expected 3 at 8")}),
    "depth_channels": Case(rgb_right_depth, {10: q("geofilter", "depth_channels",
                                                   "rightcamera_depth/000010.png has 3 channel(s) at 8 bit, expected 1 at 8")}),
    "missing_depth": Case(missing_right_depth, {15: q("geofilter", "missing_depth", "rightcamera_depth/000015.png is missing")}),
    "log_missing": Case(missing_log, {10: q("ingest", "log_missing", "log/000010.json is missing"),
                                      5: gap(10, "log/000010.json is missing")}),
    "log_unparsable": Case(unparsable_log, {10: q("ingest", "log_unparsable", "log/000010.json: "),
                                            5: gap(10, "log/000010.json: ")}, detail_prefix=True),
    "log_fields": Case(log_without_orientation, {10: q("ingest", "log_fields", LACKS), 5: gap(10, LACKS)}),
    "nan_position": Case(nan_position, {10: q("ingest", "invalid_position", "position [nan, 0.0, -20.0] is not finite"),
                                        5: gap(10, "position [nan, 0.0, -20.0] is not finite")}),
    "inf_position": Case(inf_position, {10: q("ingest", "invalid_position", "position [2.0, 0.0, inf] is not finite"),
                                        5: gap(10, "position [2.0, 0.0, inf] is not finite")}),
    "non_unit_quaternion": Case(long_quaternion, {10: q("ingest", "non_unit_quaternion", LONG_Q), 5: gap(10, LONG_Q)}),
    "zero_quaternion": Case(zero_quaternion, {10: q("ingest", "zero_quaternion", "orientation quaternion is all zeros"),
                                              5: gap(10, "orientation quaternion is all zeros")}),
    "duplicate_frame": Case(duplicate_front, {5: q("ingest", "duplicate_frame", "frontcamera/ has 2 files for tick 5: ['000005.png', '5.png']")}),
    "duplicate_log": Case(duplicate_log, {5: q("ingest", "duplicate_frame", DUP_LOG), 0: gap(5, DUP_LOG)}),
    "missing_image": Case(missing_front_image, {10: q("ingest", "missing_image", "frontcamera/000010.png is missing")}),
    "non_monotonic": Case(decreasing_timestamp, {10: q("ingest", "non_monotonic", NON_MONOTONIC), 5: gap(10, NON_MONOTONIC)}),
    "frame_mismatch": Case(wrong_frame_field, {10: q("ingest", "frame_mismatch", "log/000010.json says frame 11"),
                                               5: gap(10, "log/000010.json says frame 11")}),
    "too_few_frames_one": Case(one_frame, {0: q("ingest", "too_few_frames", "only 1 usable image frame(s); at least 2 are needed")},
                               frames=(0,), traj=("quarantined", "too_few_frames", FEWER)),
    "too_few_frames_none": Case(no_image_frames, {}, frames=(),
                                traj=("quarantined", "too_few_frames", "no image frames found in any camera folder")),
    "too_few_frames_after_quarantine": Case(
        two_frames_one_broken,
        {0: q("ingest", "too_few_frames", "only 1 usable image frame(s); at least 2 are needed"),
         5: q("ingest", "bad_image", "frontcamera/000005.png: zero-byte PNG")},
        frames=(0, 5), traj=("quarantined", "too_few_frames", FEWER)),
    "missing_target": Case(missing_mark, all_frames("ingest", "missing_target", "mark.json is missing"),
                           traj=("quarantined", "missing_target", "mark.json is missing")),
    "mark_without_target": Case(mark_without_target, all_frames("ingest", "missing_target", "mark.json has no target.position"),
                                traj=("quarantined", "missing_target", "mark.json has no target.position")),
    "no_description": Case(empty_descriptions, all_frames("ingest", "no_description", "object_description.json holds no description"),
                           traj=("quarantined", "no_description", "object_description.json holds no description")),
    "split_names_missing_trajectory": Case(split_names_ghost, {}, extra_traj={
        "MapC/ghost": ("quarantined", "split_names_missing_trajectory", "split train names MapC/ghost, which is not in the source")}),
    "symlinked_trajectory": Case(symlinked_trajectory, all_frames("ingest", "path_escapes_root", "MapB/bad resolves outside the source root"),
                                 traj=("quarantined", "path_escapes_root", "MapB/bad resolves outside the source root")),
    "split_entry_dotdot": Case(split_with_dotdot, {}, extra_traj={
        "../outside/x": ("quarantined", "path_escapes_root", "split train names '../outside/x', a path outside the source root")}),
    "symlinked_image": Case(symlinked_front, {10: q("ingest", "path_escapes_root", "000010.png in frontcamera/ resolves outside the source root")}),
    "symlinked_log": Case(symlinked_log, {10: q("ingest", "path_escapes_root", "log/000010.json resolves outside the source root"),
                                          5: gap(10, "log/000010.json resolves outside the source root")}),
    "symlinked_depth": Case(symlinked_right_depth, {10: q("geofilter", "path_escapes_root",
                                                          "rightcamera_depth/000010.png resolves outside the source root")}),
}


def build(case: Case) -> Callable[[Path], None]:
    def write(root: Path) -> None:
        write_trajectory(root, "MapA", "good")
        case.build(root)

    return write


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_quarantined_and_counts_reconcile(make_run, name: str) -> None:
    case = CASES[name]
    run = make_run(build(case))

    assert run.fates(GOOD) == {f: KEPT for f in FRAMES}
    got = run.fates(BAD)
    assert sorted(got) == list(case.frames)
    expected = {f: case.fates.get(f, KEPT) for f in case.frames}
    if case.detail_prefix:
        for f, (status, stage, reason, detail) in case.fates.items():
            assert got[f][:3] == (status, stage, reason)
            assert got[f][3].startswith(detail) and len(got[f][3]) > len(detail), got[f][3]
            got[f] = expected[f]
    assert got == expected

    t = run.trajectory(BAD)
    assert (t["status"], t["reason"], t["detail"]) == case.traj
    assert t["n_frames"] == len(case.frames)
    assert run.trajectory(GOOD)["status"] == "kept"
    for traj_id, (status, reason, detail) in case.extra_traj.items():
        t = run.trajectory(traj_id)
        assert (t["status"], t["reason"], t["detail"], t["n_frames"]) == (status, reason, detail, 0)
        assert run.ledger.filter(run.ledger["traj_id"] == traj_id).height == 0
    assert run.trajectories.height == 2 + len(case.extra_traj)

    n_bad_kept = sum(1 for f in case.frames if f not in case.fates)
    n_dropped = sum(1 for fate in case.fates.values() if fate[0] == "dropped")
    frame_totals = {k: v for k, v in run.manifest["totals"].items() if k != "trajectories"}
    assert frame_totals == {"in": len(FRAMES) + len(case.frames), "kept": len(FRAMES) + n_bad_kept,
                            "dropped": n_dropped, "quarantined": len(case.fates) - n_dropped}
    run.assert_reconciled()


def test_dotdot_split_entry_reads_nothing_outside(make_run) -> None:
    run = make_run(build(CASES["split_entry_dotdot"]))
    assert set(run.ledger.get_column("traj_id").to_list()) == {GOOD, BAD}
    assert run.manifest["stages"]["mosaic"]["counts"]["in"] == 12


def test_split_file_assigns_splits(make_run) -> None:
    run = make_run(build(CASES["split_names_missing_trajectory"]))
    assert run.trajectory(GOOD)["split"] == run.trajectory(BAD)["split"] == "train"
    assert run.trajectory("MapC/ghost")["split"] == "train"
    assert set(run.ledger.get_column("split").to_list()) == {"train"}


# ------------------------------------------------------------------ one action step is one image step

# 2 m/s north: 1 m between image frames, bin int(1 / 5 * 98) = 19.
@pytest.mark.parametrize("name", ["truncated_png", "zero_byte_png", "image_size", "symlinked_image"])
def test_frame_with_broken_image_still_anchors_the_previous_action(make_run, name: str) -> None:
    run = make_run(build(CASES[name]))
    ingest = {r["frame"]: r for r in run.part("ingest", BAD).iter_rows(named=True)}
    assert ingest[10]["pose_ok"] is True
    assert [ingest[f]["next_frame"] for f in FRAMES] == [5, 10, 15, 20, 25, None]
    assert [ingest[f]["frames_after"] for f in FRAMES] == [5, 4, 3, 2, 1, 0]
    assert [ingest[f]["terminal"] for f in FRAMES] == [False] * 5 + [True]
    binning = {r["frame"]: r for r in run.part("binning", BAD).iter_rows(named=True)}
    assert sorted(binning) == [0, 5, 15, 20, 25]
    assert binning[5]["action_dx"] == pytest.approx(1.0, abs=1e-12)
    assert binning[5]["bin_dx"] == 19
    assert binning[5]["action_text"] == "19 49 49"
    assert binning[25]["action_text"] == "00 49 49 LAND"


def test_a_missing_next_pose_drops_the_frame_instead_of_spanning_two_steps(make_run) -> None:
    run = make_run(build(CASES["log_missing"]))
    ingest = {r["frame"]: r for r in run.part("ingest", BAD).iter_rows(named=True)}
    assert ingest[10]["pose_ok"] is False
    assert [ingest[f]["next_frame"] for f in (0, 5, 15, 20, 25)] == [5, None, 20, 25, None]
    binning = {r["frame"]: r for r in run.part("binning", BAD).iter_rows(named=True)}
    assert sorted(binning) == [0, 15, 20, 25]  # no 2 m action from 5 to 15
    assert binning[0]["bin_dx"] == binning[15]["bin_dx"] == 19


def test_a_missing_image_frame_is_spanned_by_the_logs_own_pose(make_run) -> None:
    """Frame 10's images are gone (no image frame at tick 10 at all) but the log still has tick 10:
    frame 5's action is measured to that log pose, one image step, not to frame 15."""
    def build_it(root: Path) -> None:
        write_trajectory(root, "MapA", "good")
        d = write_bad(root)
        for cam in CAMERAS:
            (d / cam / "000010.png").unlink()

    run = make_run(build_it)
    assert run.fates(BAD) == {f: KEPT for f in (0, 5, 15, 20, 25)}
    ingest = {r["frame"]: r for r in run.part("ingest", BAD).iter_rows(named=True)}
    assert ingest[5]["next_frame"] == 10 and ingest[5]["next_px"] == pytest.approx(2.0, abs=1e-12)
    binning = {r["frame"]: r for r in run.part("binning", BAD).iter_rows(named=True)}
    assert binning[5]["action_dx"] == pytest.approx(1.0, abs=1e-12) and binning[5]["bin_dx"] == 19
    run.assert_reconciled()
