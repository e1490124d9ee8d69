# Two commands on a fresh machine: `make run` (the stack) and `make test` (the suite).
# Both create .venv at the repo root and install everything they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test setup warm bench reproduce clean-venv

# The browser console: npm packages from frontend/package-lock.json, built into frontend/dist.
NODE_STAMP := frontend/node_modules/.installed
CONSOLE    := frontend/dist/index.html
CONSOLE_SOURCES := $(shell find frontend/src frontend/tools -type f 2>/dev/null) frontend/tsconfig.json frontend/openapi.json
# The console's types are generated from the backend's OpenAPI document: a backend change re-checks it.
BACKEND_SOURCES := $(shell find backend -name '*.py' 2>/dev/null)
# Debian's chromium drives the browser tests (tests/browser); pip's playwright brings no browser.
CHROMIUM   := /usr/bin/chromium

setup: $(STAMP) warm $(CONSOLE)

# numba's on-disk cache (__pycache__/*.nbi, *.nbc beside the sources; empty on a fresh clone),
# filled in one process: every stage, control service and test process then loads the
# controllers' and loops' kernels (~0.6 s) instead of each compiling them (~1 min cold), several
# at once on the same cores. Run every time (~3 s when the cache is full): numba itself knows
# which kernels are missing or stale (a deleted cache, an edited kernel file), a stamp would not.
warm: $(STAMP)
	$(BIN)/python -m piezolab.control.warm

# Reinstall when the package list can change: the editable install maps each top-level package.
$(STAMP): pyproject.toml $(wildcard */__init__.py)
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "piezolab needs Python >= 3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

# npm ci installs exactly the lock file's versions (and only from the registry).
$(NODE_STAMP): frontend/package-lock.json frontend/package.json
	cd frontend && npm ci --no-audit --no-fund
	@touch $(NODE_STAMP)

# The build fails when frontend/openapi.json is not the backend's (its types would have drifted).
$(CONSOLE): $(STAMP) $(NODE_STAMP) $(CONSOLE_SOURCES) $(BACKEND_SOURCES)
	$(BIN)/python -m backend.openapi --check
	cd frontend && npm run build

$(CHROMIUM):
	@if [ "$$(id -u)" -eq 0 ]; then sudo=; else sudo=sudo; fi; \
	  $$sudo env DEBIAN_FRONTEND=noninteractive apt-get update -q && \
	  $$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium

run: setup
	$(BIN)/piezolab up

test: setup $(CHROMIUM)
	$(BIN)/python -m pytest

bench: setup
	$(BIN)/piezolab bench stage
	$(BIN)/piezolab bench ident
	$(BIN)/piezolab bench tracking

# The papers' three batches on a stack of its own (free ports, plus a cc-actuator stage):
# var/reports/<batch>/index.html, report.json, table.md.
reproduce: setup
	$(BIN)/python -m experiments.reproduce

clean-venv:
	rm -rf $(VENV)
