# Two commands do all the set-up on a fresh machine:
#   make bench   creates .venv, installs the project, runs the main job
#   make test    creates .venv if needed, installs the dev extras, runs the whole suite: the
#                simulated-time tests on TEST_WORKERS cores (pytest-xdist), then the real-time
#                ones (marker `realtime`: real processes, wall-clock timing) one at a time; both
#                parts always run and both must pass. `pytest -q` alone runs everything serially.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
STAMP_DEV := $(VENV)/.installed-dev
TEST_WORKERS ?= 2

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
	@status=0; t0=$$(date +%s); \
	echo "== simulated-time tests, $(TEST_WORKERS) workers"; \
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not realtime" $(PYTEST_ARGS) || status=1; \
	t1=$$(date +%s); \
	echo "== real-time tests, one at a time"; \
	$(PY) -m pytest -q -m realtime $(PYTEST_ARGS) || status=1; \
	t2=$$(date +%s); \
	echo "== make test: simulated-time $$((t1 - t0)) s, real-time $$((t2 - t1)) s, $$( [ $$status = 0 ] && echo passed || echo FAILED)"; \
	exit $$status

clean:
	rm -rf $(VENV) build *.egg-info
