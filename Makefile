# Every target sets up its own environment: the first command on a fresh clone just works.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: setup curate train test test-all bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned: an unpinned torch (asked by peft) pulls a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

curate: $(STAMP)
	$(BIN)/aerialvla-data curate

# Records the benchmark's training set once (data/benchmark/train/), curates it
# (runs/benchmark-train/), trains the compact model into runs/train/ (checkpoint in
# runs/train/checkpoint/); an interrupted run resumes, a finished one is reported.
train: $(STAMP)
	$(BIN)/aerialvla-data train --resume

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python scripts/bench.py
	$(BIN)/python scripts/bench_sim_render.py
	$(BIN)/python scripts/bench_sim_rpc.py
	$(BIN)/python scripts/bench_train.py

clean:
	rm -rf runs/ data/embedded/
