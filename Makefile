# Pentaslice: `make run` (the service on an embedded Redis) or `make test`; both install first.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
MODELS  ?= ../shared/models
MODEL   ?= $(MODELS)/3DBenchy.stl
OUT     ?= out

.PHONY: help install run slice test check bench clean

help:  ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-8s %s\n", $$1, $$2}'

$(BIN)/pentaslice: services/contracts/pyproject.toml services/core/pyproject.toml services/store/pyproject.toml \
		worker/pyproject.toml api/pyproject.toml requirements-dev.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e services/contracts -e services/core -e services/store -e worker -e api \
		-r requirements-dev.txt
	@# the environment may forbid writing bytecode at import: compile once, or every run recompiles
	$(BIN)/python -m compileall -q services worker api
	@touch $@

install: $(BIN)/pentaslice  ## create .venv with every part installed editable, plus test tools

run: install  ## the whole service on http://127.0.0.1:8000 (embedded Redis, API, one worker); Ctrl-C stops it
	$(BIN)/pentaslice up

slice: install  ## slice MODEL (default 3DBenchy) to $(OUT)/model.gcode with a report, no service needed
	@mkdir -p $(OUT)
	$(BIN)/pentaslice slice $(MODEL) -o $(OUT)/model.gcode --report $(OUT)/report.json

test: install  ## run the whole test suite
	$(BIN)/pytest -q

check: install  ## lint, types and the dependency rule
	$(BIN)/ruff check services api worker tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: install  ## side-by-side figures against peer slicers, contour slicing, the service (not part of CI)
	$(BIN)/python benchmarks/bench_slice.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_contours.py
	$(BIN)/python benchmarks/bench_supports.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_fiveaxis.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_service.py

clean:  ## remove the virtual environment and outputs
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
