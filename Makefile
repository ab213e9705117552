# Kinema: `make demo` renders the default shot into out/demo; `make test` runs the suite.
# Both create the virtual environment (.venv) and install the package on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.kinema-installed
# The suite must collect at least this many tests, so a broken collection cannot pass.
MIN_TESTS ?= 450

.PHONY: demo test bench bench-smoke gpu clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/kinema demo --out out/demo

test: $(STAMP)
	KINEMA_MIN_TESTS=$(MIN_TESTS) $(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m benchmarks

bench-smoke: $(STAMP)
	$(PY) -m benchmarks --smoke

clean:
	rm -rf out .pytest_cache
