# Two commands do everything on a fresh machine: `make train` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-stamp
DEV    := $(VENV)/.dev-stamp

.PHONY: setup train evaluate test bench clean-venv

setup: $(STAMP)

# Idempotent: reinstalls only when the pins or the project metadata change.
$(STAMP): requirements.txt pyproject.toml setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

# The test-only lock (pytest; Ray for the distributed-executor tests), on top of the runtime pins.
$(DEV): $(STAMP) requirements-dev.txt
	$(PY) -m pip install -q --disable-pip-version-check -r requirements-dev.txt
	touch $(DEV)

train: setup
	$(VENV)/bin/tubenerf-flow run train

evaluate: setup
	$(VENV)/bin/tubenerf-flow run evaluate

# Two workers (pytest-xdist), units and order from tests/conftest.py: one worker builds the tiny graph
# while the other runs the tests that need no build.
test: setup $(DEV)
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder tests

bench: setup
	$(PY) benchmarks/engine.py

clean-venv:
	rm -rf $(VENV)
