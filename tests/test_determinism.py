"""The same input and config give byte-identical outputs whatever the worker count and wherever
the source folder lives."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from factory import write_trajectory

from aerialvla.formats.traveluav.recording import write_split_files

# Seeded randomness on: the bearing noise and the description choice must not depend on workers.
CONFIG = {"hints": {"bearing_noise_deg": 5.0, "noise_seed": 7}, "ingest": {"description_seed": 3}}
DESCRIPTIONS = ("a red pickup truck", "the red truck by the tree", "a pickup", "the truck")


def dataset(root: Path) -> None:
    for i in range(6):
        kind = i % 3
        target = [(100.0, 50.0, 0.0), (5.0, 80.0, 0.0), (5.0, -80.0, 0.0)][kind]
        write_trajectory(root, ["MapA", "MapB"][i % 2], f"traj-{i:04d}", n_frames=5 + i, target=target,
                         left_depth_m=10.0 if kind == 2 else 60.0, descriptions=DESCRIPTIONS, speed=1.0 + i / 2)
    (root / "MapA" / "traj-0000" / "downcamera" / "000010.png").write_bytes(b"\x89PNG\r\n")  # quarantined at ingest
    write_split_files(root, {"train": [(f"MapA/traj-{i:04d}", 5 + i) for i in (0, 2, 4)] + [("MapB/traj-0001", 6)],
                                "test_seen": [("MapB/traj-0003", 8), ("MapB/traj-0005", 10)]})


def outputs(run) -> dict[str, bytes]:
    files = {str(p.relative_to(run.out)): p.read_bytes() for p in sorted((run.out / "shards").rglob("*")) if p.is_file()}
    for name in ("ledger.parquet", "trajectories.parquet"):
        files[name] = (run.out / name).read_bytes()
    return files


def test_dataset_exercises_every_fate(make_run) -> None:
    run = make_run(dataset, config=CONFIG)
    t = run.manifest["totals"]
    assert t["dropped"] > 0 and t["quarantined"] == 1 and run.manifest["geofilter"]["evasions"] > 0
    assert sorted(run.manifest["splits"]) == ["test_seen", "train"]
    assert len({d for d in run.ledger.get_column("hint").to_list()}) >= 3
    assert len(set(run.trajectories.get_column("description").to_list())) >= 2
    run.assert_reconciled()


@pytest.mark.slow
def test_worker_count_does_not_change_any_byte(make_run) -> None:
    one = make_run(dataset, config=CONFIG, workers=1, out="w1")
    two = make_run(config=CONFIG, workers=2, out="w2")
    assert outputs(two) == outputs(one)
    assert len([k for k in outputs(one) if k.endswith((".parquet", ".mcap"))]) >= 6
    assert two.manifest["shards"] == one.manifest["shards"]
    assert two.manifest == one.manifest
    two.assert_reconciled()


def test_source_location_does_not_change_any_byte(make_run, tmp_path: Path) -> None:
    """The same source in another folder (moved or copied with its timestamps): identical shards,
    ledger, manifest and data card, and a rerun on the moved source re-runs nothing."""
    from aerialvla.tools.datacard import write_data_card

    here = make_run(dataset, config=CONFIG, out="here")
    elsewhere = tmp_path / "somewhere" / "else" / "src"  # same folder name, another place
    shutil.copytree(here.src, elsewhere)
    there = make_run(config=CONFIG, src=elsewhere, out="there")
    assert outputs(there) == outputs(here)
    assert (there.out / "manifest.json").read_bytes() == (here.out / "manifest.json").read_bytes()
    cards = [write_data_card(r.out, tmp_path / f"card-{name}") for name, r in (("a", here), ("b", there))]
    assert cards[0].read_bytes() == cards[1].read_bytes()
    for plot in sorted((tmp_path / "card-a" / "plots").iterdir()):
        assert plot.read_bytes() == (tmp_path / "card-b" / "plots" / plot.name).read_bytes(), plot.name
    assert str(tmp_path) not in cards[0].read_text()

    shutil.rmtree(here.src)
    shutil.move(elsewhere, here.src)  # the source moved back under the first run: nothing to redo
    again = make_run(config=CONFIG, out="here")
    assert [r.tasks_run for r in again.report.stages] == [0] * 6
