"""scripts/labeller_agreement.py on a tiny curated recording: every kept train frame is compared,
the figures are fractions, and on the demonstrations' LAND frames (the landed terminal state) the
expert answers LAND with the zero bins."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pyarrow.parquet as pq
import pytest
from evalkit import TINY
from typer.testing import CliRunner

import aerialvla.cli
from aerialvla.eval.episodes import select_episodes
from aerialvla.sim.simulate import simulate

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "labeller_agreement.py"


def load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("labeller_agreement", SCRIPT)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules[spec.name] = module  # its dataclass looks its module up while it is built
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.fixture(scope="module")
def curated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("labeller")
    src, run, cards = base / "src", base / "run", base / "cards"
    report = simulate(src, ["LowTown"], 2, 41, 1, progress=False, profile=TINY, splits=("train",))
    assert len(report.written) == 2
    r = CliRunner().invoke(aerialvla.cli.app, ["curate", "--source", str(src), "--out", str(run), "--card-dir",
                                               str(cards), "--quiet", "--workers", "1"])
    assert r.exit_code == 0, r.output
    return src, run


def test_every_kept_train_frame_is_compared_and_the_figures_are_fractions(curated, tmp_path: Path) -> None:
    src, run = curated
    out = tmp_path / "figures.json"
    f = load_script().main(["--source", str(src), "--run", str(run), "--json", str(out)])
    splits = [s for p in sorted((run / "shards" / "parquet").glob("**/*.parquet"))
              for s in pq.read_table(p, columns=["split"]).column("split").to_pylist()]
    assert splits and f["frames_compared"] == splits.count("train") == len(splits)
    assert f["trajectories"] == 2 and f["no_path"] == [] and f["not_in_source"] == [] and f["unmatched_frames"] == 0
    # the expert is asked about every image tick, kept by the curation or not
    assert f["labels_asked"] == sum(len(e.image_ticks) for e in select_episodes(src, splits=["train"]))
    phases = f["phases"]
    assert phases["all"]["frames"] == f["frames_compared"]
    assert sum(phases[k]["frames"] for k in ("demo dx bin 0 (no LAND)", "demo dx bin > 0", "demo LAND")) \
        == f["frames_compared"]
    for p in phases.values():
        for axis in ("dx", "dz", "dpsi"):
            assert 0.0 <= p[axis]["exact"] <= p[axis]["within1"] <= 1.0
    assert all(0.0 < m["share"] <= 1.0 for m in f["majority_baseline"].values())
    land = f["land"]
    assert land["demo"] == 2 and 0.0 <= land["precision"] <= 1.0 and land["recall"] == 1.0 and land["never"] == []
    # the expert's LAND leads the demonstration's by the extra frames it says LAND on
    assert sum(land["lead_steps"]) == land["expert"] - land["both"] and min(land["lead_steps"]) >= 0
    assert json.loads(out.read_text()) == f


def test_on_the_demonstrations_land_frames_the_expert_answers_land(curated) -> None:
    src, run = curated
    c = load_script().compare(src, run)
    land = [i for i, d in enumerate(c.demo_land) if d]
    assert [c.traj_id[i] for i in land] == sorted(set(c.traj_id))  # one LAND frame each, the last one
    assert all(c.frame[i] == max(fr for t, fr in zip(c.traj_id, c.frame) if t == c.traj_id[i]) for i in land)
    for i in land:
        assert c.demo_bins[i] == (0, 49, 49)
        assert c.expert_land[i] and c.expert_bins[i] == (0, 49, 49)  # LAND with the zero action, as the shards
    # once the expert says LAND it keeps saying it (its plan is used up), and never before the
    # descent: every expert LAND frame of a trajectory is at its end
    for traj in set(c.traj_id):
        says = [e for t, e in zip(c.traj_id, c.expert_land) if t == traj]
        first = says.index(True)
        assert all(says[first:]) and not any(says[:first]) and first > len(says) // 2
