# `make demo` repairs the example recordings, `make test` runs the suite, `make lint` runs ruff (CI runs both).
# Both build .venv from nothing with the interpreter below.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
EXAMPLES := $(wildcard examples/*.c3d examples/*.csv examples/*.bvh)

.PHONY: demo test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/mocapfill info $(EXAMPLES)
	$(BIN)/mocapfill repair $(EXAMPLES) -o examples/out --per-file --rate 100
	@echo "repaired files and report.md are in examples/out/"

# the suite in TEST_WORKERS processes (pytest-xdist): on 2 cores here 9.2 min (16 in a slow state of the VM);
# the 15 slowest tests are listed at the end (the suite must stay under 15 min in CI)
TEST_WORKERS ?= 2

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --durations=15

lint: $(VENV)/.installed-test
	$(BIN)/ruff check mocapfill tests benchmarks

clean:
	rm -rf $(VENV) examples/out
