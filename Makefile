# corridor-gcs — `make demo` runs the main job end to end, `make test` runs the tests.
# Both create .venv when it is missing and install the project into it first.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p var/demo
	$(VPY) -m planning_core scenario forest -o var/demo/forest.json
	$(VPY) -m planning_core plan var/demo/forest.json -o var/demo/forest-plan.json
	$(VPY) -m planning_core report var/demo/forest.json var/demo/forest-plan.json --out var/demo/figs

test: $(STAMP)
	$(VPY) -m ruff check .
	$(VPY) -m pytest -q

bench: $(STAMP)
	$(VPY) bench/bench_single_vehicle.py

clean:
	rm -rf $(VENV) var .pytest_cache .ruff_cache
