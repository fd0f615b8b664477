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
		worker/pyproject.toml api/pyproject.toml printer-agent/pyproject.toml services/simprinter/pyproject.toml \
		requirements-dev.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 $(BIN)/pip install -q -e services/contracts -e services/core -e services/store -e worker -e api \
		-e printer-agent -e services/simprinter -r requirements-dev.txt
	@# the environment may forbid writing bytecode at import: compile once, or every run recompiles
	$(BIN)/python -m compileall -q services worker api printer-agent
	@touch $@

# The web frontend's browser modules (three.js, pinned in api/package-lock.json): npm ci writes this file.
api/node_modules/.package-lock.json: api/package.json api/package-lock.json
	@command -v npm >/dev/null || { echo "make install: npm is missing: install Node.js 20 and npm (apt-get install nodejs npm)" >&2; exit 1; }
	npm ci --prefix api --no-audit --no-fund --loglevel=error
	@touch $@

# The browser tests drive Debian's Chromium (never a downloaded browser): installed here when root may.
CHROMIUM ?= /usr/bin/chromium
$(CHROMIUM):
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; \
	else \
		echo "make test: the browser tests need Debian's Chromium at $(CHROMIUM): run 'apt-get install chromium' as root" >&2; \
		exit 1; \
	fi

install: $(BIN)/pentaslice api/node_modules/.package-lock.json  ## create .venv with every part installed editable, plus test tools and three.js

run: install  ## the whole service on http://127.0.0.1:8000 (embedded Redis, API, one worker); Ctrl-C stops it
	$(BIN)/pentaslice up

slice: install  ## slice MODEL (default 3DBenchy) to $(OUT)/model.gcode with a report, no service needed
	@mkdir -p $(OUT)
	$(BIN)/pentaslice slice $(MODEL) -o $(OUT)/model.gcode --report $(OUT)/report.json

test: install $(CHROMIUM)  ## run the whole test suite (browser tests in Debian's Chromium)
	$(BIN)/pytest -q

check: install  ## lint, types and the dependency rule
	$(BIN)/ruff check services api worker printer-agent tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: install  ## side-by-side figures: peer slicers, contour slicing, the service, serial streaming, the farm (not CI)
	$(BIN)/python benchmarks/bench_slice.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_contours.py
	$(BIN)/python benchmarks/bench_supports.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_fiveaxis.py --models $(MODELS)
	$(BIN)/python benchmarks/bench_service.py
	$(BIN)/python benchmarks/bench_sim_wire.py
	$(BIN)/python benchmarks/bench_agent_stream.py
	$(BIN)/python benchmarks/bench_farm_poll.py

clean:  ## remove the virtual environment and outputs
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
