# The two commands of the README work on a fresh machine with Python 3.11 and make.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo lint test test-fast bench screenshots paper docs clean slurm

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,bench,docs,hpc]'
	touch $(STAMP)

# A real study end to end: CEA of the paper's Fig. 4 and four contact-loss transients.
demo: $(STAMP)
	$(BIN)/pipeline run studies/paper/fig04-coulomb-mu.toml
	$(BIN)/pipeline run studies/demo.toml
	$(BIN)/pipeline show demo
	$(BIN)/pipeline show fig04-coulomb-mu   # last: the Fig. 4 onset mu_c, and the figures to open

# ruff: the lint rules and the formatting of pyproject.toml's [tool.ruff].
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The lint; every kernel compiled into numba's cache (two processes at once, so that the
# processes below do not each compile them); the whole suite in two processes (slow physics
# and cluster cases included; tests/test_docs.py checks that the generated docs pages are
# current and that the site builds strictly) and, beside it, the benchmarks in quick mode,
# which check that every case still runs and computes what its peer does (their timings,
# taken beside the suite, are not measurements: `make bench` is), printed after the suite.
QUICK := results/benchmarks/quick.txt
test: lint
	$(BIN)/python -c "import sys, squeal.warmup as w; sys.exit(w.main(['--jobs', '2']))"
	@mkdir -p results/benchmarks
	@echo "$(BIN)/python -m benchmarks --quick > $(QUICK) (beside the suite)"
	@$(BIN)/python -m benchmarks --quick > $(QUICK) 2>&1 & bench=$$!; \
	  $(BIN)/python -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder; tests=$$?; \
	  wait $$bench; quick=$$?; cat $(QUICK); \
	  if [ $$quick -ne 0 ]; then echo "benchmarks --quick failed (exit $$quick)" >&2; fi; \
	  [ $$tests -eq 0 ] && [ $$quick -eq 0 ]

# Without the slow physics cases and without the tests that start a cluster or the viewer.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not cluster"

bench: $(STAMP)
	$(BIN)/python -m benchmarks

screenshots: $(STAMP)
	$(BIN)/python -m pipeline.report.screenshots

# Every study of the paper, on 2 workers.
paper: $(STAMP)
	$(BIN)/pipeline run studies/paper/

# The documentation site from docs/ into site/ (the reference pages: python docs/gen_pages.py).
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet --site-dir site

# The cluster tests against a single-node SLURM on this host (root; installs slurm-wlm and munge).
slurm: $(STAMP)
	bash tests/slurm/start.sh
	$(BIN)/python -m pytest -q tests/test_slurm.py; rc=$$?; bash tests/slurm/stop.sh; exit $$rc

clean:
	rm -rf $(VENV) build *.egg-info
