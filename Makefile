# corridor-gcs — `make demo` runs the main job end to end, `make test` runs the tests.
# Both create .venv when it is missing and install the project into it first.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench clean venv browser postgres lower-bounds

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	@echo "installing corridor-gcs and its dependencies into $(VENV) (a couple of minutes the first time)..."
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install -e '.[dev]'  # its Collecting/Downloading lines are the progress
	@echo "compiling the planner's numba kernels once (about a minute the first time)..."
	$(VPY) -m planning_core.warmup
	@echo "installed: $(VENV)/bin/corridor-gcs --help lists the commands"
	touch $(STAMP)

# The main job: the service and a simulated fleet on loopback; narrow_passage is submitted,
# planned, deconflicted, executed and flown; figures go to var/demo. Last stdout line: summary.
demo: $(STAMP)
	$(VPY) -m corridor_gcs.demo --out var/demo

# The browser test drives Debian's Chromium through Playwright (never `playwright install`).
browser:
	command -v chromium >/dev/null 2>&1 || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

# The PostgreSQL tests start their own server with Debian's initdb and pg_ctl (as the
# postgres user when root); without them they skip, saying why.
postgres:
	ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null; }

test: $(STAMP) browser postgres
	$(VPY) -m ruff check .
	$(VPY) -m mypy  # every package (the files in pyproject.toml)
	@echo "pytest: every test file in turn, each test named as it runs, with line coverage"
	$(VPY) -m pytest -v -o console_output_style=count --ignore=tests/e2e --cov --cov-report=term
	@echo "pytest: the end-to-end flights (minutes; not traced for coverage: tracing would slow the simulated fleet's real-time loops)"
	$(VPY) -m pytest -v -o console_output_style=count tests/e2e

# The lower bounds declared in pyproject.toml still install and pass the library and service
# tests: a second venv pinned to them (tools/lower_bounds.py); the kernels by numba's JIT there,
# since the ahead-of-time module in the source tree belongs to .venv's numba and numpy.
lower-bounds:
	test -x .venv-lower/bin/python || $(PY) -m venv .venv-lower
	$(PY) tools/lower_bounds.py > .venv-lower/constraints.txt
	.venv-lower/bin/pip install --quiet -c .venv-lower/constraints.txt -e '.[dev]'
	PLANNING_CORE_NO_AOT=1 .venv-lower/bin/python -m pytest -q tests/planning_core tests/gcs_service

bench: $(STAMP)
	$(VPY) bench/bench_single_vehicle.py

clean:
	rm -rf $(VENV) .venv-lower var .pytest_cache .ruff_cache
