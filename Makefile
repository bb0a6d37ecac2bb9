# Quick start: `make demo` and `make test`; both install into .venv first (idempotent).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed-stamp

.PHONY: install test demo reproduce bench lint format clean

install: $(STAMP)

# Two-step install (README "Quick start"): torch pinned first, then theseus-ai without build isolation / deps,
# then its real runtime deps (in requirements.txt) and this package in editable mode.
$(STAMP): setup.py requirements.txt Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -r requirements.txt
	$(PIP) install -q --no-build-isolation --no-deps theseus-ai==0.2.3
	$(PIP) install -q --no-build-isolation --no-deps -e .
	$(PY) -c "import torch, theseus; print('installed torch', torch.__version__, 'theseus', theseus.__version__)"
	touch $(STAMP)

test: install
	$(PY) -m pytest -q -x --durations=15 tests

demo: install
	$(PY) -m dipp_til.demo --out runs/demo

# The paper's study on synthetic data with 95 % intervals (hours; resumable: rerun to continue).
reproduce: install
	$(PY) -m dipp_til.experiments reproduce --out runs/reproduce

bench: install
	$(PY) -m benchmarks.run --out benchmarks/results

lint: install
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff format . && $(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) runs .pytest_cache
