import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from shard_rows import SHARD_METADATA, make_rows, write_parquet

from aerialvla.formats.mcap_io import McapShardWriter
from aerialvla.tools.inspect import inspect_file

# Expected content of make_rows(), counted by hand from its table (not by the code under test).
HINTS = {"straight ahead": 5, "forward-left": 2, "": 1, "forward-right": 1, "to your right": 1}
SPLITS = {"test_seen": {"trajectories": 1, "frames": 4}, "train": {"trajectories": 1, "frames": 6}}
ZERO_BUCKETS = {f"{lo}-{min(lo + 9, 98)}": 0 for lo in range(0, 99, 10)}
BINS = {
    "dx": {"buckets": {**ZERO_BUCKETS, "0-9": 6, "10-19": 2, "20-29": 1, "30-39": 1},
           "min": 0, "max": 35, "mode": 0, "mode_count": 4, "out_of_range": 0},
    "dz": {"buckets": {**ZERO_BUCKETS, "40-49": 6, "50-59": 4},
           "min": 49, "max": 52, "mode": 49, "mode_count": 6, "out_of_range": 0},
    "dpsi": {"buckets": {**ZERO_BUCKETS, "40-49": 9, "50-59": 1},
             "min": 45, "max": 51, "mode": 49, "mode_count": 5, "out_of_range": 0},
}


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return make_rows()


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, rows: list[dict]) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("shards")
    mcap = d / "shard-00000.mcap"
    with McapShardWriter(mcap, metadata=SHARD_METADATA) as writer:
        for row in rows:
            writer.write_row(row)
    parquet = d / "shard-00000.parquet"
    write_parquet(parquet, rows, row_group_size=4)
    return {"mcap": mcap, "parquet": parquet}


def _run(capsys: pytest.CaptureFixture, path: Path, *, frame: int | None = None, export: Path | None = None,
         as_json: bool = False) -> tuple[int, str, str]:
    code = inspect_file(path, frame=frame, export=export, as_json=as_json)
    out, err = capsys.readouterr()
    return code, out, err


def _assert_content(content: dict) -> None:
    assert content["trajectories"] == 2
    assert content["frames"] == 10
    assert content["land"] == 4
    assert content["evasion"] == 1
    assert content["hints"] == HINTS and list(content["hints"]) == list(HINTS)  # most common first
    assert content["splits"] == SPLITS
    assert content["difficulty"] == {"easy": 6, "hard": 4}
    assert content["bins"] == BINS


def test_mcap_json(capsys: pytest.CaptureFixture, files: dict[str, Path]) -> None:
    code, out, err = _run(capsys, files["mcap"], as_json=True)
    assert (code, err) == (0, "")
    report = json.loads(out)
    summary = report["summary"]
    assert report["format"] == "mcap"
    assert summary["message_count"] == 30
    assert summary["chunk_count"] == 1 and summary["compression"] == {"zstd": 1}
    assert summary["start_ns"] == 0 and summary["end_ns"] == 5_000_000_000
    assert [(c["topic"], c["message_count"], c["schema"], c["message_encoding"]) for c in summary["channels"]] == [
        ("/camera/mosaic", 10, "foxglove.CompressedImage", "protobuf"),
        ("/uav/pose", 10, "foxglove.PoseInFrame", "protobuf"),
        ("/labels", 10, "aerialvla.FrameLabels", "json"),
    ]
    assert summary["compression_ratio"] == summary["uncompressed_bytes"] / summary["compressed_bytes"]
    _assert_content(report["content"])


def test_parquet_json_matches_mcap_content(capsys: pytest.CaptureFixture, files: dict[str, Path]) -> None:
    code, out, _ = _run(capsys, files["parquet"], as_json=True)
    assert code == 0
    report = json.loads(out)
    summary = report["summary"]
    assert (summary["rows"], summary["row_groups"]) == (10, 3)
    assert summary["metadata"]["aerialvla"] == SHARD_METADATA
    types = {f["name"]: f["type"] for f in summary["schema"]}
    assert len(types) == 26
    assert (types["image"], types["bin_dx"], types["land"], types["frame_index"]) == ("binary", "int16", "bool", "int32")
    _assert_content(report["content"])
    _, mcap_out, _ = _run(capsys, files["mcap"], as_json=True)
    assert json.loads(mcap_out)["content"] == report["content"]


def test_text_output(capsys: pytest.CaptureFixture, files: dict[str, Path]) -> None:
    code, out, _ = _run(capsys, files["mcap"])
    assert code == 0
    lines = out.splitlines()
    assert "messages:     30" in lines
    assert "duration:     5.000000000s" in lines
    assert any(line.startswith("    zstd: [1/1 chunks]") for line in lines)
    assert "    (1) /camera/mosaic       10 msgs (2.00 Hz)  : foxglove.CompressedImage [protobuf/protobuf]" in lines
    assert "    (3) /labels              10 msgs (2.00 Hz)  : aerialvla.FrameLabels [jsonschema/json]" in lines
    assert "    trajectories: 2   frames: 10   LAND: 4   evasion: 1" in lines
    assert "    hints:        straight ahead: 5, forward-left: 2, (empty): 1, forward-right: 1, to your right: 1" in lines
    code, out, _ = _run(capsys, files["parquet"])
    lines = out.splitlines()
    assert code == 0
    assert "rows:         10" in lines and "    image: binary" in lines
    assert "    bins dz     0-9:0 10-19:0 20-29:0 30-39:0 40-49:6 50-59:4 60-69:0 70-79:0 80-89:0 90-98:0" \
           "   min 49 max 52 mode 49 (x6)" in lines


def test_frame_labels(capsys: pytest.CaptureFixture, files: dict[str, Path], rows: list[dict]) -> None:
    for kind in ("mcap", "parquet"):
        code, out, _ = _run(capsys, files[kind], frame=4)
        assert code == 0
        assert '    action_text  "00 49 49 LAND"' in out.splitlines()
        code, out, _ = _run(capsys, files[kind], frame=9, as_json=True)
        report = json.loads(out)
        assert (report["frame"], report["frames"], report["image_bytes"]) == (9, 10, len(rows[9]["image"]))
        assert report["labels"]["bins"] == [0, 49, 49] and report["labels"]["traj_id"] == "NewYorkCity/9f8e"


def test_export_png(capsys: pytest.CaptureFixture, files: dict[str, Path], rows: list[dict], tmp_path: Path) -> None:
    pngs = {}
    for kind in ("mcap", "parquet"):
        png = tmp_path / f"{kind}.png"
        code, out, err = _run(capsys, files[kind], frame=3, export=png)
        assert (code, err) == (0, "")
        pngs[kind] = png.read_bytes()
    assert pngs["mcap"] == pngs["parquet"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mcap.png", "parquet.png"]  # no temp file left
    image = cv2.imread(str(tmp_path / "mcap.png"))
    assert image.shape == (672, 672, 3)
    assert tuple(image[336, 400]) == (0, 255, 255)  # the seam line, row 112 x 3
    mosaic = cv2.imdecode(np.frombuffer(rows[3]["image"], np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(image[200:300:3, 600:660:3], mosaic[66:100, 200:220])  # untouched: nearest x3


def test_parquet_without_shard_columns(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    path = tmp_path / "ledger.parquet"
    pq.write_table(pa.table({"traj_id": ["a/b"], "status": ["kept"]}), path)
    code, out, _ = _run(capsys, path, as_json=True)
    report = json.loads(out)
    assert code == 0 and report["content"] is None and report["summary"]["metadata"] == {"aerialvla": None}
    assert report["content_missing_columns"] == ["hint", "bin_dx", "bin_dz", "bin_dpsi", "land", "evasion", "split", "difficulty"]


def _damaged(files: dict[str, Path], tmp_path: Path) -> dict[str, Path]:
    mcap, parquet = files["mcap"].read_bytes(), files["parquet"].read_bytes()
    flipped = bytearray(mcap)
    flipped[5000:5100] = bytes(b ^ 0xFF for b in flipped[5000:5100])  # inside the zstd chunk
    out = {
        "truncated.mcap": mcap[: len(mcap) // 2],
        "flipped.mcap": bytes(flipped),
        "empty.mcap": b"",
        "text.mcap": b"hello\n",
        "truncated.parquet": parquet[:-100],
    }
    for name, data in out.items():
        (tmp_path / name).write_bytes(data)
    return {name: tmp_path / name for name in out}


def test_bad_input_exits_2_with_one_line(capsys: pytest.CaptureFixture, files: dict[str, Path], tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("x")
    cases = [
        (tmp_path / "missing.mcap", {}, "no such file"),
        (tmp_path / "notes.txt", {}, "unknown file type '.txt'"),
        (tmp_path, {}, "not a regular file"),
        (files["mcap"], {"frame": 10}, "frame 10 out of range (the shard has 10 frames: 0..9)"),
        (files["parquet"], {"frame": -1}, "frame -1 out of range (the file has 10 rows: 0..9)"),
        (files["mcap"], {"export": tmp_path / "x.png"}, "--export needs --frame N"),
        (files["mcap"], {"frame": 0, "export": tmp_path / "x.jpg"}, "must end in .png"),
        (files["mcap"], {"frame": 0, "export": tmp_path / "no" / "x.png"}, "No such file or directory"),
    ]
    for name, path in _damaged(files, tmp_path).items():
        kind = "Parquet" if name.endswith(".parquet") else "MCAP"
        cases.append((path, {}, f"corrupt or truncated {kind} file"))
        cases.append((path, {"frame": 0, "as_json": True}, f"corrupt or truncated {kind} file"))
    for path, kwargs, message in cases:
        code, out, err = _run(capsys, path, **kwargs)
        assert code == 2, (path, kwargs)
        assert out == ""
        assert err.startswith("error: ") and err.endswith("\n") and err.count("\n") == 1, err
        assert message in err, (message, err)
