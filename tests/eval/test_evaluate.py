"""Whole evaluations against embedded servers in their own processes: the results layout the
benchmark's script reads, metrics equal to what that script computes, byte-identical output for any
worker count, reuse, refusal of another configuration, and a server dying mid-episode."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from aerialvla.eval import evaluate as runner
from aerialvla.eval.baselines import HintPolicy
from aerialvla.eval.evaluate import EvalOptions, evaluate
from aerialvla.formats.traveluav.reader import list_ticks, read_descriptions, read_log_ticks
from aerialvla.kernel.errors import EvalOutputError
from evalkit import script_metrics, tree

POLICIES = ["random", "fixed", "hint", "expert"]


def run(source: Path, out: Path, specs=POLICIES, **kw):
    return {r.name: r for r in evaluate(EvalOptions(policies=specs, source=source, out=out, progress=False, **kw))}


@pytest.fixture(scope="module")
def w1(tiny_source: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("eval") / "w1"
    return out, run(tiny_source, out)


def test_results_hold_the_benchmark_layout_and_nothing_else(w1, tiny_source: Path):
    out, results = w1
    for name in POLICIES:
        folder = out / name
        rows = pl.read_parquet(folder / "episodes.parquet").to_dicts()
        assert len(rows) == 3 and all(r["termination"] != "error" for r in rows)
        assert sorted(p.name for p in (folder / "results").iterdir()) == sorted(r["folder"] for r in rows)
        for r in rows:
            ep = folder / "results" / r["folder"]
            assert r["folder"] == ("success_" if r["success"] else "oracle_" if r["oracle"] else "") + r["uuid"]
            assert sorted(p.name for p in ep.iterdir()) == ["downcamera", "frontcamera", "log", "object_description.json",
                                                            "ori_info.json"]
            n = len(list((ep / "log").iterdir()))
            assert n == r["log_samples"] == 1 + 5 * (r["steps"] - (1 if r["landing"] else 0))
            images = sorted(list_ticks(ep / "frontcamera", ".png"))
            assert images == sorted(list_ticks(ep / "downcamera", ".png")) == list(range(0, n, 5))
            rec = json.loads((ep / "log" / f"{n - 1:06d}.json").read_text())
            assert rec["frame"] == n - 1 and set(rec["sensors"]) == {"state", "imu"}
            assert list(rec["sensors"]["state"]) == ["position", "orientation", "linear_velocity", "linear_acceleration",
                                                     "angular_velocity", "angular_acceleration", "collision",
                                                     "gps_location", "timestamp"]
            assert json.loads((ep / "log" / "000000.json").read_text())["sensors"]["state"]["timestamp"] == 0
            ori = Path(json.loads((ep / "ori_info.json").read_text())["ori_traj_dir"])
            assert ori.is_absolute() and ori == (folder / "sources" / r["map"] / r["uuid"]).resolve()
            merged = json.loads((ori / "merged_data.json").read_text())
            assert [p["position"] for p in merged["trajectory_raw_detailed"]] == [
                list(t.position) for t in read_log_ticks(tiny_source / r["episode_id"])]
            assert (ep / "object_description.json").read_text() == json.dumps(
                read_descriptions(tiny_source / r["episode_id"]), indent=1) + "\n"
    assert (out / "report.md").is_file() and {p.name for p in (out / "plots").iterdir()} == {
        "sr_spl_by_split.png", "flight_paths.png"}
    # The report names EVAL once, in the benchmark script's command line (as given: here an absolute
    # path); nothing else in it names this machine.
    report = (out / "report.md").read_text()
    command = f"python utils/metric.py --root_dir {out.as_posix()}/<policy> "
    assert report.count(command) == 1
    rest = report.replace(command, "")
    assert str(out) not in rest and str(out.resolve()) not in rest


def test_our_metrics_equal_what_the_benchmarks_script_reads(w1):
    out, _ = w1
    for name in POLICIES:
        metrics = json.loads((out / name / "metrics.json").read_text())
        for part in ("full", "easy", "hard"):
            theirs = script_metrics(out / name / "results", part)
            ours = metrics["overall"][part]
            for key in ("sr", "osr", "ne", "spl"):
                a, b = ours[key], theirs[key]
                assert (a is None and np.isnan(b)) or f"{a:.2f}" == f"{b:.2f}", (name, part, key, a, b)


def test_the_expert_lands_every_episode_and_the_fixed_action_never_lands(w1):
    _, results = w1
    assert [r["termination"] for r in results["expert"].rows] == ["landed"] * 3
    assert all(r["success"] for r in results["expert"].rows)
    assert not any(r["landing"] for r in results["fixed"].rows)


def test_a_second_run_reuses_every_episode_and_changes_nothing(w1, tiny_source: Path):
    out, _ = w1
    before = tree(out)
    again = run(tiny_source, out)
    assert {n: (r.reused, r.flown) for n, r in again.items()} == {n: (3, 0) for n in POLICIES}
    assert tree(out) == before
    assert pl.read_parquet(out / "expert" / "episodes.parquet")["reused"].to_list() == [True] * 3


def test_two_workers_write_the_same_bytes(w1, tiny_source: Path, tmp_path: Path):
    out, _ = w1
    run(tiny_source, tmp_path / "w2", ["hint", "expert"], workers=2)
    one = {k: v for k, v in tree(out).items() if k.split("/")[0] in ("hint", "expert")}
    assert len(one) > 200 and one == tree(tmp_path / "w2")


def test_another_configuration_is_refused_unless_forced(w1, tiny_source: Path, tmp_path: Path):
    out, _ = w1
    copy = tmp_path / "copy"
    shutil.copytree(out / "fixed", copy / "fixed")
    with pytest.raises(EvalOutputError, match="holds results of another configuration"):
        run(tiny_source, copy, ["fixed"], seed=5)
    (copy / "fixed" / "results" / ".DS_Store").write_bytes(b"x")
    with pytest.raises(EvalOutputError, match=r"not episodes of this evaluation \(\.DS_Store\)"):
        run(tiny_source, copy, ["fixed"])
    forced = run(tiny_source, copy, ["fixed"], seed=5, force=True, splits=["test_seen"])["fixed"]
    assert (forced.reused, forced.flown) == (0, 1)
    assert json.loads((copy / "fixed" / "eval.json").read_text())["config"]["seed"] == 5
    assert not (copy / "fixed" / "results" / ".DS_Store").exists()


def test_an_episode_whose_folder_changed_is_flown_again_and_replaced_whole(w1, tiny_source: Path, tmp_path: Path):
    out, results = w1
    copy = tmp_path / "copy"
    shutil.copytree(out / "expert", copy / "expert")
    row = results["expert"].rows[0]
    (copy / "expert" / "results" / row["folder"]).rename(copy / "expert" / "results" / row["uuid"])
    again = run(tiny_source, copy, ["expert"])["expert"]
    assert (again.reused, again.flown) == (2, 1)
    assert sorted(p.name for p in (copy / "expert" / "results").iterdir()) == sorted(r["folder"] for r in results["expert"].rows)


class KillServer(HintPolicy):
    """The hint baseline that kills its embedded server at step 3 (once, or on every attempt)."""

    def __init__(self, always: bool = False) -> None:
        super().__init__(preset="paper")
        self.always, self.kills = always, 0

    def act(self, observation):
        if observation.step == 3 and (self.always or not self.kills):
            server, _ = next(iter(runner._WORKER.links.values()))
            os.kill(server.process.pid, signal.SIGKILL)
            server.process.wait()
            self.kills += 1
        return super().act(observation)


def test_a_server_dying_mid_episode_is_an_error_attempt_retried_on_a_fresh_server(w1, tiny_source: Path, tmp_path: Path):
    out, _ = w1
    [result] = evaluate(EvalOptions(policies=[KillServer()], source=tiny_source, out=tmp_path / "fault",
                                    splits=["test_seen"], progress=False))
    [row] = result.rows
    assert (row["attempts"], row["termination"] == "error") == (2, False)
    assert re.match(r"attempt 1: the AirSim server at 127\.0\.0\.1:\d+ stopped answering", row["errors"])
    # the retry flew the episode from scratch: the same bytes as the undisturbed hint run
    fault = {k: v for k, v in tree(tmp_path / "fault").items()}
    clean = {k: v for k, v in tree(out).items() if k.startswith("hint/") and row["uuid"] in k}
    assert fault == clean and len(fault) > 20


def test_an_episode_failing_twice_is_recorded_as_error_not_scored_and_flown_again_later(tiny_source: Path, tmp_path: Path):
    [result] = evaluate(EvalOptions(policies=[KillServer(always=True)], source=tiny_source, out=tmp_path / "e",
                                    splits=["test_seen"], progress=False))
    [row] = result.rows
    assert (row["termination"], row["attempts"], row["folder"]) == ("error", 2, None)
    assert row["errors"].count("stopped answering") == 2
    assert list((tmp_path / "e" / "hint" / "results").iterdir()) == []
    metrics = json.loads((tmp_path / "e" / "hint" / "metrics.json").read_text())
    assert (metrics["errors"], metrics["scored"], metrics["overall"]["full"]["n"]) == (1, 0, 0)
    assert "Episodes in error" in (tmp_path / "e" / "report.md").read_text()
    [retry] = evaluate(EvalOptions(policies=["hint"], source=tiny_source, out=tmp_path / "e", splits=["test_seen"],
                                   progress=False))
    assert (retry.reused, retry.flown, retry.rows[0]["termination"] != "error") == (0, 1, True)
