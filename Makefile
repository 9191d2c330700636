# The two commands: `make demo` (set up + run the main job) and `make test` (set up + run
# every test). Both create .venv on first use; `make venv` creates or updates it alone.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Keep DDS on this machine and give every run its own domain (tests pick their own too).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 100 + 1 )))
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv demo test lint bench clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	set -o pipefail; $(BIN)/python -m pip install -q -r requirements.txt -c constraints.txt 2>&1 | { grep -v '^WARNING: Location' || true; }
	set -o pipefail; $(BIN)/python -m pip install -q --no-deps --no-build-isolation -e . 2>&1 | { grep -v '^WARNING: Location' || true; }
	touch $(STAMP)

demo: venv
	$(BIN)/multicam-drive demo $(DEMO_ARGS)

test: venv
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q test $(PYTEST_ARGS)

lint: venv
	$(BIN)/ruff check .

bench: venv
	$(BIN)/multicam-drive bench-core

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
