# Two commands on a fresh machine: `make run` (the stack) and `make test` (the suite).
# Both create .venv at the repo root and install everything they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test setup bench clean-venv

setup: $(STAMP)

# Reinstall when the package list can change: the editable install maps each top-level package.
$(STAMP): pyproject.toml $(wildcard */__init__.py)
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "piezolab needs Python >= 3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

run: setup
	$(BIN)/piezolab up

test: setup
	$(BIN)/python -m pytest

bench: setup
	$(BIN)/piezolab bench stage
	$(BIN)/piezolab bench ident
	$(BIN)/piezolab bench tracking

clean-venv:
	rm -rf $(VENV)
