# The two commands of the README work on a fresh machine with Python 3.11 and make.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast bench screenshots paper clean slurm

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,bench,hpc]'
	touch $(STAMP)

# A real study end to end: CEA of the paper's Fig. 4 and four contact-loss transients.
demo: $(STAMP)
	$(BIN)/pipeline run studies/paper/fig04-coulomb-mu.toml
	$(BIN)/pipeline run studies/demo.toml
	$(BIN)/pipeline show demo

# The whole suite (slow physics cases included), then the benchmarks in quick mode.
test: $(STAMP)
	$(BIN)/python -m pytest -q
	$(BIN)/python -m benchmarks --quick

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/python -m benchmarks

screenshots: $(STAMP)
	$(BIN)/python -m pipeline.report.screenshots

# Every study of the paper (issue 4), on 2 workers.
paper: $(STAMP)
	$(BIN)/pipeline run studies/paper/

# The cluster tests against a single-node SLURM on this host (root; installs slurm-wlm and munge).
slurm: $(STAMP)
	bash tests/slurm/start.sh
	$(BIN)/python -m pytest -q tests/test_slurm.py; rc=$$?; bash tests/slurm/stop.sh; exit $$rc

clean:
	rm -rf $(VENV) build *.egg-info
