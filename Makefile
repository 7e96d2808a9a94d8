# Two entry points, each bootstrapping its own virtual environment from plain python3.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python

.PHONY: demo test bench clean

$(VENV)/.core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.test: $(VENV)/.core
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.core
	$(VENV)/bin/shadowqr demo --out out/demo

test: $(VENV)/.test
	$(PY) -m pytest -q

bench: $(VENV)/.test
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) out build src/*.egg-info
