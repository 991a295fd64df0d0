import json
import math
import shutil

import pyarrow.parquet as pq
import pytest
from safetensors.torch import load_file
from vla_factory import recoded, rewrite_action_text, tiny_config

from aerialvla.vla import training
from aerialvla.vla.training import TrainingRunError, lr_factor, train
from pipeline.hashing import sha256_file


def test_lr_schedule_warms_up_linearly_then_follows_a_cosine_to_zero():
    assert [lr_factor(s, 100, 0.05) for s in range(5)] == [0.2, 0.4, 0.6, 0.8, 1.0]
    assert lr_factor(5, 100, 0.05) == 1.0
    assert lr_factor(5 + 95 // 2, 100, 0.05) == pytest.approx(0.5 + 0.5 * math.cos(math.pi * 47 / 95))
    assert lr_factor(99, 100, 0.05) == pytest.approx(0.5 * (1 + math.cos(math.pi * 94 / 95)))
    assert lr_factor(0, 10, 0.0) == 1.0


def test_a_finished_run_holds_checkpoint_card_metrics_and_its_data(trained, tiny_run):
    record = json.loads((trained / "run.json").read_text())
    assert record["complete"] and record["total_steps"] == 2 * record["steps_per_epoch"]
    assert record["runs"] == {str(tiny_run): sha256_file(tiny_run / "manifest.json")}
    meta = json.loads((trained / "checkpoint" / "aerialvla.json").read_text())
    assert meta["kind"] == "compact" and meta["preset"] == "paper" and meta["steps"] == record["total_steps"]
    assert meta["runs"] == record["runs"] and meta["training_config"]["lm_hidden"] == 32
    assert set(meta["validation"]) == {"val", "test_seen"}
    assert meta["validation"]["test_seen"]["frames"] == 6 and meta["validation"]["val"]["trajectories"] == 2
    for name in ("config.json", "model.safetensors", "tokenizer.json", "preprocessor_config.json", "README.md"):
        assert (trained / "checkpoint" / name).is_file(), name
    lines = [json.loads(x) for x in (trained / "metrics.jsonl").read_text().splitlines()]
    losses = [m["loss"] for m in lines if "loss" in m]
    assert len(losses) == record["total_steps"]  # log_every 1
    assert losses[-1] < losses[0]  # it learns something
    assert [m["step"] for m in lines if "val_loss" in m] == [record["steps_per_epoch"], 2 * record["steps_per_epoch"]]
    assert "validation" in lines[-1]
    card = (trained / "README.md").read_text()
    assert "### val: " in card and "### test_seen: 6 frames, 1 trajectories" in card and "majority exact" in card
    assert (trained / "plots/loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in trained.glob("state-*")) == [f"state-{record['total_steps']:07d}"]


class _Crash(Exception):
    pass


def test_a_run_interrupted_after_a_state_resumes_to_the_same_weights(trained, tiny_run, tmp_path, monkeypatch):
    out = tmp_path / "out"
    shutil.copytree(trained / "features", out / "features")  # the same cache a rerun would compute
    real = training.save_state

    def crash_after_step_4(out_dir, step, *args, **kwargs):
        real(out_dir, step, *args, **kwargs)
        if step == 4:
            raise _Crash

    monkeypatch.setattr(training, "save_state", crash_after_step_4)
    with pytest.raises(_Crash):
        train(tiny_config(epochs=2.0), [tiny_run], out, progress=False)
    monkeypatch.setattr(training, "save_state", real)
    with pytest.raises(TrainingRunError, match="unfinished run of this config; pass --resume"):
        train(tiny_config(epochs=2.0), [tiny_run], out, progress=False)
    with pytest.raises(TrainingRunError, match="--resume: the run in .* different config"):
        train(tiny_config(epochs=2.0, lr=1e-2), [tiny_run], out, progress=False, resume=True)
    report = train(tiny_config(epochs=2.0, workers=1), [tiny_run], out, progress=False, resume=True)
    assert report.resumed_from == 4 and not report.up_to_date
    a = load_file(str(trained / "checkpoint" / "model.safetensors"))
    b = load_file(str(out / "checkpoint" / "model.safetensors"))
    assert set(a) == set(b) and all((a[k] == b[k]).all() for k in a)
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines() if "loss" in json.loads(x)]
    assert steps == list(range(1, report.steps + 1))  # each step logged once, none lost, none twice


def test_out_folder_rules(trained, tiny_run, tmp_path):
    done = train(tiny_config(epochs=2.0), [tiny_run], trained, progress=False)
    assert done.up_to_date and done.steps == json.loads((trained / "run.json").read_text())["total_steps"]
    with pytest.raises(TrainingRunError, match="holds another training run \\(different config\\)"):
        train(tiny_config(epochs=3.0), [tiny_run], trained, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(TrainingRunError, match="holds files that are not a training run"):
        train(tiny_config(), [tiny_run], other, progress=False)
    assert (other / "notes.txt").read_text() == "mine"  # nothing lost
    with pytest.raises(TrainingRunError, match="is a file, not a folder"):
        train(tiny_config(), [tiny_run], other / "notes.txt", progress=False, force=True)
    assert (other / "notes.txt").read_text() == "mine"


def test_a_finished_run_is_current_while_its_shards_are(trained, tiny_run, tmp_path):
    again = tmp_path / "again"  # curated again by other code, every shard byte the same
    shutil.copytree(tiny_run, again)
    (again / "manifest.json").write_text(json.dumps(recoded(json.loads((again / "manifest.json").read_text()))))
    assert train(tiny_config(epochs=2.0), [again], trained, progress=False).up_to_date
    changed = tmp_path / "changed"
    shutil.copytree(tiny_run, changed)
    shard = "shards/parquet/train/shard-00000.parquet"
    texts = pq.read_table(changed / shard, columns=["action_text"]).column("action_text").to_pylist()
    rewrite_action_text(changed, shard, 0, next(x for x in texts if x != texts[0]))
    with pytest.raises(TrainingRunError) as refused:
        train(tiny_config(epochs=2.0), [changed], trained, progress=False)
    assert str(refused.value) == (f"{trained} holds another training run (different dataset: other shard bytes or "
                                  "curation config); choose another --out or pass --force")


def test_minutes_become_a_recorded_step_count(tiny_run, tmp_path, monkeypatch):
    real = training._time_steps
    timed = []

    def one_second_per_step(trainer):
        timed.append(real(trainer))  # the real timing runs (and must leave the run alone) ...
        return 1.0  # ... but the conversion is pinned: 1 s per optimizer step

    monkeypatch.setattr(training, "_time_steps", one_second_per_step)
    out = tmp_path / "out"
    # 0.0625 min = 3.75 s at 1 s per step: 3 steps (whole steps only), not the 1 epoch's count
    report = train(tiny_config(minutes=0.0625, val_fraction=0.0), [tiny_run], out, progress=False)
    record = json.loads((out / "run.json").read_text())
    assert len(timed) == 1 and timed[0] > 0
    assert record["steps_per_epoch"] not in (3, 4)  # epochs, or a rounded-up budget, would not give 3
    assert report.steps == record["total_steps"] == 3 and record["config"]["minutes"] == 0.0625
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in lines if "loss" in m] == [1, 2, 3]  # log_every 1: the run trained 3 steps
    assert set(report.validation) == {"test_seen"}
