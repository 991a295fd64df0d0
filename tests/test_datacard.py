import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from aerialvla.tools.datacard import size_category, write_data_card
from conftest_audit import EPS, RUN_FINGERPRINT, STAGE_FINGERPRINTS, make_run

yaml = pytest.importorskip("yaml")  # pyyaml comes with huggingface_hub; it parses the card as the Hub does

PLOTS = ("hints.png", "bins.png", "funnel.png", "geofilter.png")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("audit"))


@pytest.fixture(scope="module")
def card(run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_data_card(run, tmp_path_factory.mktemp("card"))


def _text(card: Path) -> str:
    return card.read_text()


def test_front_matter_is_hugging_face_yaml(card: Path, run: Path) -> None:
    text = _text(card)
    assert text.startswith("---\n")
    meta = yaml.safe_load(text.split("---\n")[1])
    assert meta["license"] == "cc-by-4.0"  # dataset.license, from --license or the config
    assert meta["pretty_name"] == "TravelUAV-test curated for AerialVLA (preset paper)"
    assert meta["source_datasets"] == ["TravelUAV-test"]
    assert meta["task_categories"] == ["robotics"]
    assert meta["size_categories"] == ["n<1K"]  # 13 kept frames
    assert "preset-paper" in meta["tags"]
    assert meta["configs"] == [{"config_name": "default", "data_files": [
        {"split": "train", "path": ["shards/parquet/train/shard-00000.parquet"]},
        {"split": "test_seen", "path": ["shards/parquet/test_seen/shard-00000.parquet"]},
    ]}]
    for split in meta["configs"][0]["data_files"]:
        for p in split["path"]:
            assert (run / p).is_file()


def test_datasheet_sections_in_order(card: Path) -> None:
    heads = re.findall(r"^## (.+)$", _text(card), re.M)
    assert heads == ["Motivation", "Composition", "Collection process", "Preprocessing, cleaning and labeling",
                     "Uses", "Distribution", "Maintenance", "Curation"]


def test_exact_counts(card: Path) -> None:
    text = _text(card)
    for line in (
        "| ingest | 18 | 16 | 0 | 2 (log_missing 2) |",
        "| mosaic | 16 | 15 | 0 | 1 (decode_failed 1) |",
        "| geofilter | 15 | 13 | 2 (lateral_clear 2) | 0 |",
        "| shards | 13 | 13 | 0 | 0 |",
        "Of 18 input frames: 13 kept, 2 dropped, 3 quarantined.",
        "| dropped | geofilter | lateral_clear | 2 | 11.11% |",
        "| quarantined | ingest | log_missing | 2 | 11.11% |",
        "| quarantined | mosaic | decode_failed | 1 | 5.56% |",
        "| candidates | 3 | 16.67% of input |",
        "| kept as evasion | 1 | 33.33% of candidates |",
        "The geometry filter removed 2 of 18 input frames (**11.11%**",
        "| train | 1 | 8 | 1 | 0 | 1 | 1 |",
        "| test_seen | 1 | 5 | 0 | 1 | 1 | 1 |",
        "| quarantined | log_missing | 1 |",
        "| straight ahead | 2 | 2 | 15.38% |",
        "| to your right | 3 | 2 | 15.38% |",
        "| to your left | 3 | 2 | 15.38% |",
        "| (empty) | 1 | 1 | 7.69% |",
        "| dx bin histogram total | 13 | 13 | ok |",
        "| dx | 13 | 2 | 0 | 19 | 19 | 0 | 1 |",
        "| dpsi | 13 | 3 | 45 | 52 | 49 | 0 | 0 |",
        "LAND labels: 2 (15.38% of kept; the last 1 pose-valid frame(s) of each trajectory, preset `paper`).",
        "Ground-truth path length: min 180.0 m, median 245.2 m, max 310.5 m.",
        "- Depth (source PNGs): uint8, metres = value * 100 / 255",
    ):
        assert line in text, line
    assert "MISMATCH" not in text


def test_hint_table_follows_the_paper_order(card: Path) -> None:
    text = _text(card)
    section = text[text.index("### Hint distribution"):text.index("### Action bins")]
    hints = re.findall(r"^\| ([a-z() -]+) \| \d+ \| \d+ \|", section, re.M)
    assert hints == ["straight ahead", "forward-right", "to your right", "to your right rear", "forward-left",
                     "to your left", "(empty)"]


def test_epsilon_derivation(card: Path) -> None:
    text = _text(card)
    assert f"eps = {EPS:.6f} rad/s" in text
    assert ('Yaw-rate epsilon: 0.128228 rad/s, derived, "one yaw bin per image step": yaw bin width / image step = '
            "(3.141593 - (-3.141593)) rad / 98 / 0.5 s = 0.064114 rad / 0.5 s = 0.128228 rad/s (preset `paper`; "
            "image step = 5 log periods of 0.1 s)") in text
    assert ("the yaw rate is the label's own turn: the step yaw rate = the yaw change from the frame to the pose one "
            "image step later (the action's dpsi) / 0.5 s (`geofilter.yaw_rate_source = \"step\"`). Terminal frames "
            "(LAND labels) are never candidates.") in text


def test_config_and_versions(card: Path, run: Path) -> None:
    text = _text(card)
    manifest = json.loads((run / "manifest.json").read_text())
    assert "```json\n" + json.dumps(manifest["config"], indent=2, sort_keys=True) + "\n```" in text
    assert f"| code fingerprint | `{RUN_FINGERPRINT}` |" in text
    for stage, fingerprint in STAGE_FINGERPRINTS.items():  # per-stage code fingerprints, each its own
        assert f"| {stage} | `{fingerprint}` |" in text
    assert "| toolkit | aerialvla-data 0.1.0 |" in text
    assert f"| source | `{manifest['dataset']['source']}` |" in text


def test_shard_table_has_every_sha256(card: Path, run: Path) -> None:
    text = _text(card)
    manifest = json.loads((run / "manifest.json").read_text())
    assert len(manifest["shards"]) == 4
    for s in manifest["shards"]:
        row = f"| `{s['path']}` | {s['format']} | {s['split']} | {s['rows']} | {s['bytes']} | `{s['sha256']}` |"
        assert row in text


def test_plots_are_valid_png_without_software_metadata(card: Path) -> None:
    text = _text(card)
    for name in PLOTS:
        assert f"](plots/{name})" in text
        data = (card.parent / "plots" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert b"Software" not in data and b"matplotlib" not in data
    for link in re.findall(r"\]\(([^)]+\.png)\)", text):
        assert (card.parent / link).is_file(), link


def test_regeneration_is_byte_identical(run: Path, card: Path, tmp_path: Path) -> None:
    before = {p.relative_to(card.parent): p.read_bytes() for p in sorted(card.parent.rglob("*")) if p.is_file()}
    write_data_card(run, card.parent)
    write_data_card(run, tmp_path)
    for d in (card.parent, tmp_path):
        after = {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}
        assert after == before  # also: no temporary file left behind
    assert sorted(str(p) for p in before) == ["README.md"] + [f"plots/{n}" for n in sorted(PLOTS)]


def test_disagreeing_manifest_is_flagged(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["totals"]["kept"] = 12
    manifest["geofilter"]["dropped"] = 3
    (run / "manifest.json").write_text(json.dumps(manifest))
    text = write_data_card(run, tmp_path / "card").read_text()
    assert "| kept frames | 12 | 13 | **MISMATCH** |" in text
    assert "| geofilter drops | 3 | 2 | **MISMATCH** |" in text
    assert text.count("**MISMATCH**") == 2


def test_epsilon_from_config(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["config"]["geofilter"] |= {"yaw_rate_eps_rad_s": 0.05, "yaw_rate_eps_source": "config"}
    manifest["geofilter"]["yaw_rate_eps_rad_s"] = 0.05
    (run / "manifest.json").write_text(json.dumps(manifest))
    text = write_data_card(run, tmp_path / "card").read_text()
    assert "Yaw-rate epsilon: 0.050000 rad/s, set in the config (`geofilter.yaw_rate_eps_rad_s = 0.05`)." in text


@pytest.mark.parametrize("n, bucket", [(0, "n<1K"), (999, "n<1K"), (1000, "1K<n<10K"), (99_999, "10K<n<100K"),
                                       (420_000, "100K<n<1M"), (10**9, "n>1B")])
def test_size_category(n: int, bucket: str) -> None:
    assert size_category(n) == bucket
