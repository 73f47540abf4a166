# Two commands on a fresh machine: `make train` and `make test` (each bootstraps .venv).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install train test test-fast lint format bench clean

# the install by uv (a bootstrap tool only, not a dependency: it installs the same releases as pip,
# in about 15 s where pip takes 45 s here, with the bytecode compiled as pip does: this machine
# sets PYTHONDONTWRITEBYTECODE, so without it every process parses jax afresh, 3 s -> 7 s an
# import); pip where uv cannot be had or fails
EXTRAS := .[test,baselines,gym]
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	( $(BIN)/pip install -q uv && $(BIN)/uv pip install -q --compile-bytecode --python $(BIN)/python \
		-e "$(EXTRAS)" ) \
		|| ( $(BIN)/pip install -q --upgrade pip && $(BIN)/pip install -q -e "$(EXTRAS)" )
	touch $(STAMP)

install: $(STAMP)

# the paper-faithful RLJC (and RLVC) beside the best learner that fits in about 90 s cold here:
# a forest of 10 paper trees on bootstraps (rj.fit_bagged), blocked moves valued as staying;
# ARGS may override any of these
TRAIN_ARGS ?= --forest --forest-growth fixed-point --forest-trees 10 --forest-self-loops stay
train: $(STAMP)
	$(BIN)/rljc train $(TRAIN_ARGS) $(ARGS)

# the whole suite in two worker processes, each test module whole in one of them (its module
# fixtures and its release of compiled kernels stay as in one process), the slowest modules
# first (tests/conftest.py's SLOWEST_FIRST; xdist would order them by their number of tests),
# each worker with a fresh persistent compilation cache of its own (tests/conftest.py); the
# slowest tests listed
test: $(STAMP)
	$(BIN)/ruff check .
	RLJC_TEST_COMPILE_CACHE=fresh $(BIN)/pytest -q -n 2 --dist loadfile --no-loadscope-reorder \
		--durations=15

# the edit-test cycle: everything but the tests marked slow (experiments, notebooks, full fits),
# with compiled kernels kept in .cache/xla-tests between runs (only changed kernels recompile),
# in two worker processes (pytest-xdist)
test-fast: $(STAMP)
	$(BIN)/ruff check .
	RLJC_TEST_COMPILE_CACHE=.cache/xla-tests $(BIN)/pytest -q -m "not slow" -n 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_maze.py
	$(BIN)/python benchmarks/bench_vision.py

clean:
	rm -rf out .pytest_cache .ruff_cache .hypothesis
