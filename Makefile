# The two commands of the README. Both bootstrap .venv on a fresh machine and are fast once it exists.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.windscope-installed
DEMO_OUT ?= demo-out

.PHONY: demo test lint bench setup

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	$(BIN)/rerun analytics disable >/dev/null
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/windscope demo --out $(DEMO_OUT)

lint: $(STAMP)
	$(BIN)/ruff check windscope tests benchmarks
	$(BIN)/mypy

# CI (CI=true) also runs the slow suites (1,200 fuzz cases per format, the 64-kill crash test, about 5 more
# minutes on 2 cores); locally they stay behind `pytest -m slow`.
PYTEST_MARKERS := $(if $(CI),-m "slow or not slow",)

test: lint
	$(BIN)/pytest -q $(PYTEST_MARKERS)

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py $(BENCH_ARGS)
