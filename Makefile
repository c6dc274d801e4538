# Two commands do all the set-up on a fresh machine:
#   make bench   creates .venv, installs the project, runs the main job
#   make test    creates .venv if needed, installs the dev extras, runs the whole suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
STAMP_DEV := $(VENV)/.installed-dev

.PHONY: bench test venv clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e .
	touch $@

$(STAMP_DEV): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e '.[dev]'
	touch $@ $(STAMP)

venv: $(STAMP)

# the flight application against the bench: slung sim + slung bridge + slung fly (a couple of minutes)
bench: $(STAMP)
	$(VENV)/bin/slung bench

test: $(STAMP_DEV)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
