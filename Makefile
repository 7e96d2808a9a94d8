# Every target bootstraps its own virtual environment from plain python3 and installs exactly
# the locked versions (requirements/*.lock, written by `make lock`).
PYTHON   ?= python3
VENV     := .venv
PY       := $(VENV)/bin/python
LOCK     := requirements/all.lock
CORELOCK := requirements/core.lock
# The extras of the tested set: the lock holds them all, check-latest installs them all.
EXTRAS   := test verify dask web
# The tool that writes the locks, itself pinned.
UV       := uv==0.13.15
INSTALL  = $(1)/bin/python -m pip install --quiet --disable-pip-version-check
COMPILE  = .venv-tools/bin/uv pip compile pyproject.toml requirements/install.in --universal \
           --python-version 3.10 --generate-hashes --custom-compile-command "make lock" \
           $(if $(UPGRADE),--upgrade)

comma := ,
empty :=
space := $(empty) $(empty)

.PHONY: demo verify test test-fast bench lock check-latest clean

# make demo: the core set only. The lock already holds every dependency, so pip resolves
# nothing (--no-deps) and `pip check` proves the set complete.
$(VENV)/.core: $(CORELOCK) $(LOCK) pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(call INSTALL,$(VENV)) --require-hashes --no-deps -r $(CORELOCK)
	$(call INSTALL,$(VENV)) --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	$(PY) requirements/compare.py --check $(CORELOCK)
	touch $@

$(VENV)/.test: $(VENV)/.core
	$(call INSTALL,$(VENV)) --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip check
	$(PY) requirements/compare.py --check $(LOCK)
	touch $@

demo: $(VENV)/.core
	$(VENV)/bin/shadowqr demo --out out/demo --overwrite

# make verify: the demo's set plus the verifier (Mitsuba 3) and the other extras, from the
# lock, without running the tests.
verify: $(VENV)/.test
	@echo "installed the verify extra: .venv/bin/shadowqr verify out/demo/bunny_qr.stl --report out/demo/report.json"

test: $(VENV)/.test
	$(PY) -m pytest -q

# The loop to use while working: everything but the tests marked slow.
test-fast: $(VENV)/.test
	$(PY) -m pytest -q -m "not slow"

bench: $(VENV)/.test
	$(PY) -m benchmarks

# Rewrite the locks from pyproject.toml, keeping the current pins where they still fit;
# `make lock UPGRADE=1` moves every pin to the newest release the ranges allow. Either way,
# run `make clean test` (and the benchmarks for an upgrade) before committing the new locks.
lock:
	test -x .venv-tools/bin/uv || { $(PYTHON) -m venv .venv-tools && \
	  $(call INSTALL,.venv-tools) $(UV); }
	$(COMPILE) $(foreach e,$(EXTRAS),--extra $(e)) -o $(LOCK)
	$(COMPILE) -c $(LOCK) -o $(CORELOCK)

# The newest releases pyproject.toml allows, in a throwaway environment: which packages differ
# from the lock, and whether the fast tests pass on them.
check-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	$(call INSTALL,.venv-latest) --upgrade pip
	$(call INSTALL,.venv-latest) --upgrade --upgrade-strategy eager \
	  -e '.[$(subst $(space),$(comma),$(EXTRAS))]'
	.venv-latest/bin/python requirements/compare.py $(LOCK)
	.venv-latest/bin/python -m pytest -q -m "not slow" -p no:cacheprovider

clean:
	rm -rf $(VENV) .venv-latest .venv-tools out build src/*.egg-info
