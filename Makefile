# Two commands do all the set-up on a fresh machine:
#   make bench   creates .venv, installs the project, runs the main job
#   make test    creates .venv if needed, installs the dev extras, runs the whole suite in two
#                parts at once: the real-time tests (marker `realtime`: real processes,
#                wall-clock timing) one at a time at normal priority, and beside them the
#                simulated-time tests on TEST_WORKERS workers (pytest-xdist) at the lowest CPU
#                priority (nice 19), so they only take the CPU the real-time ones leave idle;
#                then, alone on the machine, the one-minute soak (marker `soak`: `slung soak
#                --minutes 1`, whose timing-drift bound needs an idle machine); all must pass.
#                The long real-time tests whose behaviour `slung faults` also flies, and long
#                strict xfails recording a known limitation (marker `extended`), are left out:
#                `make test-extended` runs them.
#                `pytest -q` alone runs everything serially.
# `make lint` is the code gate CI runs before the tests (ruff, mypy; a few seconds).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
STAMP_DEV := $(VENV)/.installed-dev
TEST_WORKERS ?= 2

.PHONY: bench docs lint test test-extended venv clean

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

# the code gate (run by .ci/run before the tests): ruff over app, sim, mocap_bridge and tests,
# mypy over app/core, app/runtime and mocap_bridge; rules and paths in pyproject.toml
# and a `# noqa` or `# type: ignore` must say why: `# noqa: BLE001 - <reason>`
lint: $(STAMP_DEV)
	$(VENV)/bin/ruff check
	$(VENV)/bin/mypy
	@! grep -rnE --include='*.py' '# (noqa(: *[A-Z]+[0-9]+( *, *[A-Z]+[0-9]+)*)?|type: *ignore(\[[a-z, -]+\])?) *$$' \
	    app sim mocap_bridge tests || { echo "make lint: the markers above need their reason ('# noqa: CODE - why')"; exit 1; }

test: $(STAMP_DEV)
	@t0=$$(date +%s); simlog=$$(mktemp); \
	( nice -n 19 $(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m "not realtime and not extended" $(PYTEST_ARGS) \
	    > $$simlog 2>&1; echo $$? >> $$simlog.rc; date +%s > $$simlog.t ) & simpid=$$!; \
	echo "== real-time tests, one at a time (simulated-time tests beside them, $(TEST_WORKERS) workers, nice 19)"; \
	rt=0; $(PY) -m pytest -q -m "realtime and not soak and not extended" $(PYTEST_ARGS) || rt=1; \
	t1=$$(date +%s); wait $$simpid; t2=$$(date +%s); \
	echo "== simulated-time tests (done at $$(( $$(cat $$simlog.t) - t0 )) s)"; cat $$simlog; st=$$(cat $$simlog.rc); \
	rm -f $$simlog $$simlog.rc $$simlog.t; \
	echo "== the one-minute soak, alone on the machine"; \
	sk=0; $(PY) -m pytest -q -m soak tests/test_soak.py $(PYTEST_ARGS) || { [ $$? = 5 ] || sk=1; }; t3=$$(date +%s); \
	status=$$( [ $$rt = 0 ] && [ "$$st" = 0 ] && [ $$sk = 0 ] && echo 0 || echo 1); \
	echo "== make test: real-time part $$((t1 - t0)) s, soak $$((t3 - t2)) s, all done at $$((t3 - t0)) s, $$( [ $$status = 0 ] && echo passed || echo FAILED)"; \
	exit $$status

# the long real-time tests whose behaviour the fault campaign also flies and the long strict
# xfails of known limitations (marker `extended`), left out of `make test` to keep it within 10 minutes; one at a time
test-extended: $(STAMP_DEV)
	$(PY) -m pytest -q -m extended $(PYTEST_ARGS)

# the documentation: the generated reference pages must equal a fresh generation
# (python -m app.docs_reference writes them), then the site builds with no warning
# (mkdocs build --strict: a broken link or anchor fails) into a temporary folder
docs: $(STAMP_DEV)
	$(PY) -m app.docs_reference --check
	$(PY) -m app.benchmarks.measurement_pages --check
	@out=$$(mktemp -d); NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict -d $$out/site > $$out/log 2>&1; st=$$?; \
	grep -v '^INFO' $$out/log; rm -rf $$out; \
	[ $$st = 0 ] && echo "== make docs: references current, site built with no warning" || exit $$st

clean:
	rm -rf $(VENV) build site *.egg-info
