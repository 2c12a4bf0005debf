# `make run` and `make test` do all set-up themselves: a .venv filled from pyproject.toml.
# `make run` installs the package alone; `make test` adds the test and cluster tools.
PY        ?= python3
VENV      := .venv
BIN       := $(VENV)/bin
RUN_STAMP := $(VENV)/.installed-run
STAMP     := $(VENV)/.installed

.PHONY: run test lint typecheck bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(RUN_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $(RUN_STAMP)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev,cluster]'
	touch $(RUN_STAMP) $(STAMP)

run: $(RUN_STAMP)
	$(BIN)/drive run --scenario load_step --out out/run
	$(BIN)/drive bench control --plot out/bench

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy drive can_protocol sim_backend cli benchmarks

test: $(STAMP) lint typecheck
	$(BIN)/python -m pytest

bench: $(RUN_STAMP)
	$(BIN)/drive bench loop

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
