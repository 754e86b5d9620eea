# Every target bootstraps .venv idempotently: a fresh clone needs nothing but python3.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONFIG ?= config/example.yaml
ARGS ?=
# Test processes (pytest-xdist; whole test files per worker so module fixtures render once).
# JOBS=0 runs the suite in one process.
JOBS ?= 2

.PHONY: demo test lint serve bench reliability clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/calwatch demo $(ARGS)

# One BLAS thread per test process: the solves are small, and two xdist workers on two cores
# with multi-threaded OpenBLAS each ran ~10x slower (measured on the hand-eye tests under load).
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check service tests bench migrations
	$(BIN)/ruff format --check service tests bench migrations
	$(BIN)/mypy service
	$(BIN)/lint-imports

serve: $(STAMP)
	$(BIN)/calwatch serve --config $(CONFIG) $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m bench $(ARGS)

# Also part of `make test`; this runs only the fault and load tests (real calwatch serve processes).
reliability: $(STAMP)
	$(BIN)/python -m pytest -q tests/reliability $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
