# Pentaslice: `make install` then `make run` (slice a model end to end) or `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
MODELS  ?= ../shared/models
MODEL   ?= $(MODELS)/3DBenchy.stl
OUT     ?= out

.PHONY: help install run test check bench clean

help:  ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-8s %s\n", $$1, $$2}'

$(BIN)/pentaslice: services/contracts/pyproject.toml services/core/pyproject.toml requirements-dev.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e services/contracts -e services/core -r requirements-dev.txt
	@touch $@

install: $(BIN)/pentaslice  ## create .venv with every part installed editable, plus test tools

run: install  ## slice MODEL (default 3DBenchy) to $(OUT)/model.gcode with a report
	@mkdir -p $(OUT)
	$(BIN)/pentaslice slice $(MODEL) -o $(OUT)/model.gcode --report $(OUT)/report.json

test: install  ## run the whole test suite
	$(BIN)/pytest -q

check: install  ## lint, types and the dependency rule
	$(BIN)/ruff check services tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: install  ## side-by-side speed and output figures against peer slicers (not part of CI)
	$(BIN)/python benchmarks/bench_slice.py --models $(MODELS)

clean:  ## remove the virtual environment and outputs
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
