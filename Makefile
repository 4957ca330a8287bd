# Everything runs in a project-local virtual environment (.venv), created on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: setup demo test test-slow benchmark clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[rl,render,dev]"
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(PY) scripts/evaluate.py --out runs/evaluate

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

benchmark: setup
	$(PY) scripts/benchmark.py

clean:
	rm -rf $(VENV) runs
