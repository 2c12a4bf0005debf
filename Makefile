# `make run` and `make test` do all set-up themselves: a .venv filled from pyproject.toml.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: run test lint typecheck bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,cluster]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/drive run --scenario load_step --out out/run
	$(BIN)/drive bench control --plot out/bench

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy drive can_protocol sim_backend dashboard

test: $(STAMP) lint typecheck
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/drive bench loop

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
