import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
from rerun.chunk import RrdReader

from aerialvla.kernel.errors import LayoutError
from aerialvla.tools.viz import reason_text, write_recording
from conftest_audit import EXPLANATIONS, TRAJ_A, TRAJ_B, make_run

A, B = "/world/TestMap/aaaa-1111", "/world/TestMap/bbbb-2222"
DROP_A20, KEEP_A25, DROP_B10 = EXPLANATIONS[(TRAJ_A, 20)], EXPLANATIONS[(TRAJ_A, 25)], EXPLANATIONS[(TRAJ_B, 10)]


def rgba(r: int, g: int, b: int) -> int:
    return (r << 24) | (g << 16) | (b << 8) | 255


def read_rrd(path: Path) -> dict[tuple[str, str], list[tuple[int | None, Any]]]:
    """(entity path, component column) -> [(frame or None when static, value)], sorted by frame."""
    out: dict[tuple[str, str], list[tuple[int | None, Any]]] = {}
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        frames = rb.column("frame").to_pylist() if "frame" in rb.schema.names else [None] * rb.num_rows
        for name in rb.schema.names:
            if name in ("frame", "rerun.controls.RowId"):
                continue
            for f, v in zip(frames, rb.column(name).to_pylist()):
                out.setdefault((str(chunk.entity_path), name), []).append((f, v))
    for rows in out.values():
        rows.sort(key=lambda fv: -1 if fv[0] is None else fv[0])
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("audit"))


@pytest.fixture(scope="module")
def rrd(run: Path) -> Path:
    return write_recording(run, run.parent / "geo.rrd", source_root=run.parent / "source")


def test_rrd_verifies(rrd: Path) -> None:
    assert rrd.stat().st_size > 10_000
    assert not list(rrd.parent.glob(".*.tmp"))
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun command is not installed")
    if subprocess.run([exe, "rrd", "verify", "--help"], capture_output=True).returncode != 0:
        pytest.skip("this rerun has no `rrd verify`")
    res = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_reason_texts_carry_the_measured_values(rrd: Path) -> None:
    data = read_rrd(rrd)
    assert data[(f"{A}/reason", "TextLog:text")] == [(20, [DROP_A20]), (25, [KEEP_A25])]
    assert data[(f"{A}/reason", "TextLog:level")] == [(20, ["WARN"]), (25, ["INFO"])]
    assert data[(f"{B}/reason", "TextLog:text")] == [(10, [DROP_B10])]
    assert len(RrdReader(rrd).blueprints()) == 1


def test_frames_coloured_by_fate(rrd: Path) -> None:
    data = read_rrd(rrd)
    [(frame, labels)] = data[(f"{A}/frames", "Points3D:labels")]
    [(_, colours)] = data[(f"{A}/frames", "Points3D:colors")]
    assert frame is None  # static
    green, red, orange, grey = rgba(40, 170, 40), rgba(220, 40, 40), rgba(255, 140, 0), rgba(140, 140, 140)
    assert dict(zip(labels, colours)) == {"0": green, "5": green, "10": green, "15": green, "20": red, "25": orange,
                                          "30": green, "35": grey, "40": green, "45": green}
    [(_, strips)] = data[(f"{A}/path", "LineStrips3D:strips")]
    assert np.allclose(strips[0], [[4.0 * k, 0.0, -30.0] for k in range(10)])
    [(_, target)] = data[(f"{A}/target", "Points3D:positions")]
    assert target == [[20.0, 40.0, -30.0]]


def test_bearing_arrow_points_along_the_bearing_in_the_horizontal_plane(rrd: Path) -> None:
    data = read_rrd(rrd)
    arrows = dict(data[(f"{A}/bearing", "Arrows3D:vectors")])
    origins = dict(data[(f"{A}/bearing", "Arrows3D:origins")])
    assert 35 not in arrows  # no bearing for the quarantined frame
    assert origins[20] == [[16.0, 0.0, -30.0]]
    length = math.hypot(20.0 - 16.0, 40.0)  # horizontal distance to the target
    t = math.radians(74.2)
    assert np.allclose(arrows[20], [[math.cos(t) * length, math.sin(t) * length, 0.0]])


def test_depth_image_and_region(rrd: Path) -> None:
    data = read_rrd(rrd)
    [(frame, buf), (frame2, _)] = data[(f"{A}/depth", "DepthImage:buffer")]
    assert (frame, frame2) == (20, 25)
    depth = np.frombuffer(bytes(buf[0]), np.float32).reshape(16, 16)
    assert depth[8, 3] == pytest.approx(90 * 100 / 255)  # 35.3 m encoded as count 90
    assert depth[0, 0] == pytest.approx(3 * 100 / 255)
    assert data[(f"{A}/depth", "DepthImage:meter")][0] == (20, [1.0])
    # region [0.25, 0.75, 0, 1] of 16x16: rows 4..12, all columns
    assert data[(f"{A}/depth/region", "Boxes2D:centers")] == [(20, [[8.0, 8.0]]), (25, [[8.0, 8.0]])]
    assert data[(f"{A}/depth/region", "Boxes2D:half_sizes")][0] == (20, [[8.0, 4.0]])
    cleared = [f for f, _ in data[(f"{A}/depth", "Clear:is_recursive")]]
    assert cleared == [0, 5, 10, 15, 30, 35, 40, 45]


def test_mosaics_from_the_stage_parts(run: Path, rrd: Path) -> None:
    data = read_rrd(rrd)
    mosaics = dict(data[(f"{A}/mosaic", "EncodedImage:blob")])
    parts = pl.concat([pl.read_ipc(p.read_bytes()) for p in sorted((run / "stages" / "mosaic" / "parts").glob("*.arrow"))])
    want = parts.filter((pl.col("traj_id") == TRAJ_A) & (pl.col("frame") == 20))["mosaic"][0]
    assert bytes(mosaics[20][0]) == want
    assert sorted(mosaics) == [0, 5, 10, 15, 20, 25, 30, 40, 45]  # frame 35 failed the mosaic stage
    assert [f for f, _ in data[(f"{A}/mosaic", "Clear:is_recursive")]] == [35]
    assert data[(f"{A}/mosaic", "EncodedImage:media_type")][0] == (0, ["image/jpeg"])


def test_mosaics_fall_back_to_the_shards(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    shutil.rmtree(run / "stages" / "mosaic")
    data = read_rrd(write_recording(run, tmp_path / "geo.rrd", source_root=tmp_path / "source"))
    # only kept frames are in the shards: the dropped frame 20 has no mosaic now
    assert sorted(dict(data[(f"{A}/mosaic", "EncodedImage:blob")])) == [0, 5, 10, 15, 25, 30, 40, 45]


def test_max_frames_and_a_missing_depth_image(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    (tmp_path / "source" / TRAJ_A / "rightcamera_depth" / "000020.png").unlink()
    out = write_recording(run, tmp_path / "one.rrd", source_root=tmp_path / "source", max_frames=1)
    data = read_rrd(out)
    assert not any(path.startswith(B) for path, _ in data)
    [(frame, [text])] = data[(f"{A}/reason", "TextLog:text")]
    assert frame == 20
    assert text.startswith(DROP_A20 + " [depth image unavailable: ")
    assert (f"{A}/depth", "DepthImage:buffer") not in data


def test_the_source_must_be_found(tmp_path: Path, monkeypatch) -> None:
    run = make_run(tmp_path)
    with pytest.raises(LayoutError, match="--source"):
        write_recording(run, tmp_path / "x.rrd", source_root=tmp_path / "nowhere")
    monkeypatch.chdir(tmp_path)  # the manifest records the source as given: "source", relative to where curate ran
    assert write_recording(run, tmp_path / "y.rrd").is_file()


def test_reason_text_is_the_filters_explanation_and_the_final_fate() -> None:
    row = {"explanation": "QUARANTINE missing_depth: leftcamera_depth/000015.png is missing",
           "status": "quarantined", "stage": "geofilter", "reason": "missing_depth"}
    assert reason_text(row) == "QUARANTINE missing_depth: leftcamera_depth/000015.png is missing"
    row = {"explanation": "KEEP evasion: ...", "status": "quarantined", "stage": "mosaic", "reason": "decode_failed"}
    assert reason_text(row) == "KEEP evasion: ...; then quarantined at mosaic (decode_failed)"


def test_run_without_candidates(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    ledger = pl.read_parquet(run / "ledger.parquet").with_columns(pl.col("candidate").fill_null(False) & False)
    ledger.write_parquet(run / "ledger.parquet")
    data = read_rrd(write_recording(run, tmp_path / "none.rrd", source_root=tmp_path / "source"))
    assert data[("/world/summary", "TextDocument:text")] == [
        (None, ["The geometry filter found no candidate frames in this run."])]
    assert not any(path.startswith(A) or path.startswith(B) for path, _ in data)
