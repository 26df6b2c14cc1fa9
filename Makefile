# Two commands on a fresh machine (see README):  make run   and   make test
# Each creates the virtual environment .venv from pyproject.toml on first use.

# The ROS 2 Jazzy wheels exist for CPython 3.10-3.12: take the first such interpreter.
PYTHON ?= $(shell for p in python3.12 python3.11 python3.10 python3; do \
	$$p -c 'import sys; sys.exit(not (3, 10) <= sys.version_info[:2] <= (3, 12))' \
	>/dev/null 2>&1 && { echo $$p; break; }; done)
VENV ?= .venv
BIN := $(VENV)/bin

# Never let DDS traffic leave this machine; every run and test picks its own domain too.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PYTHONUNBUFFERED := 1

.PHONY: run test lint reproduce clean

$(VENV)/.installed: pyproject.toml
	@test -n "$(PYTHON)" || { echo "no Python 3.10-3.12 found (ROS 2 Jazzy wheels need one)" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/python -c 'from zo_agent.core import scalar; scalar.warm_up()'  # numba compiles the agent's step once
	@touch $@

run: $(VENV)/.installed
	$(BIN)/zo-launch

reproduce: $(VENV)/.installed
	$(BIN)/zo-reproduce --out runs/paper

lint: $(VENV)/.installed
	$(BIN)/ruff check src test scripts bench
	$(BIN)/mypy

test: lint
	$(BIN)/pytest

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache .hypothesis
