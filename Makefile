# Every target sets up its own environment: the first command on a fresh clone just works.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: setup curate train flywheel eval test test-all test-lerobot bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned: an unpinned torch (asked by peft) pulls a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	# The ray extra too: `make test` then covers `--executor ray` (about 20 s on one local Ray shared by
	# the session); without it those tests skip.
	$(BIN)/pip install --quiet -e '.[test,ray]'
	touch $(STAMP)

curate: $(STAMP)
	$(BIN)/aerialvla-data curate

# Records the benchmark's training set once (data/benchmark/train/), curates it
# (runs/benchmark-train/), lets the expert fly and label the same episodes (DAgger round 0:
# data/dagger/round0/ -> runs/dagger-round0/), trains the compact model on both into runs/train/
# (checkpoint in runs/train/checkpoint/); an interrupted run resumes, a finished one is reported.
train: $(STAMP)
	$(BIN)/aerialvla-data train --resume

# make train's recipe with ROUNDS DAgger rounds after the expert's own flights (round 0): each round's
# checkpoint flies the training episodes, the expert labels what it reaches, the next trains on all.
ROUNDS ?= 1
flywheel: $(STAMP)
	$(BIN)/aerialvla-data train --resume --rounds $(ROUNDS)

# Records the embedded evaluation set once (data/benchmark/eval/), flies every baseline and, when
# `make train` wrote runs/train/checkpoint/, that checkpoint; writes runs/eval/report.md. Unchanged
# episodes are reused; a policy whose configuration changed (a new checkpoint) is flown again.
eval: $(STAMP)
	$(BIN)/aerialvla-data eval --out runs/eval --force

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

# LeRobot 0.4.4 (the last release for Python 3.11) requires torch < 2.11 and the project pins 2.13.0,
# so its loading check runs in an environment of its own (about 8 GB: torch 2.10 with CUDA libraries),
# opt-in, never in `make test`: the project's environment simulates, curates and exports, then
# .venv-lerobot loads the export with LeRobotDataset and compares it with the source shards.
LEROBOT_VENV  := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
LEROBOT_CHECK := build/lerobot-check

$(LEROBOT_STAMP):
	$(PY) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/pip install --quiet lerobot==0.4.4 datasets==4.8.5 pytest pytest-timeout
	touch $(LEROBOT_STAMP)

test-lerobot: $(STAMP) $(LEROBOT_STAMP)
	rm -rf $(LEROBOT_CHECK)
	$(BIN)/aerialvla-data simulate --out $(LEROBOT_CHECK)/source --maps CityBlocks --episodes 4 --profile quick --quiet
	$(BIN)/aerialvla-data curate --source $(LEROBOT_CHECK)/source --out $(LEROBOT_CHECK)/run --card-dir $(LEROBOT_CHECK)/cards --quiet
	$(BIN)/aerialvla-data export lerobot $(LEROBOT_CHECK)/run --out $(LEROBOT_CHECK)/lerobot --repo-id aerialvla/check --quiet
	AERIALVLA_LEROBOT_CHECK=$(LEROBOT_CHECK) HF_DATASETS_CACHE=$(LEROBOT_CHECK)/hf-cache \
		$(LEROBOT_VENV)/bin/python -m pytest -q --noconftest -p no:cacheprovider tests/export/test_lerobot_load.py

bench: $(STAMP)
	$(BIN)/python scripts/bench.py
	$(BIN)/python scripts/bench_sim_render.py
	$(BIN)/python scripts/bench_sim_rpc.py
	$(BIN)/python scripts/bench_export.py
	$(BIN)/python scripts/bench_eval_step.py
	$(BIN)/python scripts/bench_ray.py
	$(BIN)/python scripts/bench_train.py

clean:
	rm -rf runs/ data/embedded/ data/benchmark/ build/
