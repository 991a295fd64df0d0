# Every target sets up its own environment: the first command on a fresh clone just works.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: setup curate eval test test-all bench clean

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

# Records the embedded evaluation set once (data/benchmark/eval/), flies every baseline and, when
# `make train` wrote runs/train/checkpoint/, that checkpoint; writes runs/eval/report.md. Unchanged
# episodes are reused; a policy whose configuration changed (a new checkpoint) is flown again.
eval: $(STAMP)
	$(BIN)/aerialvla-data eval --out runs/eval --force

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python scripts/bench.py
	$(BIN)/python scripts/bench_sim_render.py
	$(BIN)/python scripts/bench_sim_rpc.py
	$(BIN)/python scripts/bench_eval_step.py

clean:
	rm -rf runs/ data/embedded/ data/benchmark/eval/
