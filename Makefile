# Two commands do everything on a fresh machine: `make train` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-stamp
DEV    := $(VENV)/.dev-stamp
PYC    := $(VENV)/.pyc-stamp
PIP    := $(PY) -m pip install -q --disable-pip-version-check --no-compile

.PHONY: setup train evaluate test bench clean-venv

setup: $(STAMP)

# Idempotent: reinstalls only when the pins or the project metadata change. pip compiles no bytecode
# (it does so one file at a time, 50 of its 83 s on 2 cores): `train`, `evaluate` and `bench` compile
# it on every core first, and the tests compile what they import into a folder of their own
# (tests/conftest.py), never these files.
$(STAMP): requirements.txt pyproject.toml setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) -r requirements.txt
	$(PIP) --no-deps -e .
	touch $(STAMP)

# The installed packages' bytecode, as pip would write it (files for another Python version skipped).
$(PYC): $(STAMP)
	$(PY) -c "import compileall, sysconfig; compileall.compile_dir(sysconfig.get_path('purelib'), quiet=2, workers=0)"
	touch $(PYC)

# The test-only lock (pytest; Ray for the distributed-executor tests), on top of the runtime pins.
$(DEV): $(STAMP) requirements-dev.txt
	$(PIP) -r requirements-dev.txt
	touch $(DEV)

train: setup $(PYC)
	$(VENV)/bin/tubenerf-flow run train

evaluate: setup $(PYC)
	$(VENV)/bin/tubenerf-flow run evaluate

# Two workers (pytest-xdist), units and order from tests/conftest.py: one worker builds the tiny graph
# while the other runs the tests that need no build.
test: setup $(DEV)
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder tests

bench: setup $(PYC)
	$(PY) benchmarks/engine.py

clean-venv:
	rm -rf $(VENV)
