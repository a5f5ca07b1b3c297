# The two commands of the README: `make quickstart` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.sgf-installed

.PHONY: quickstart test lint params bench clean

# torch first, pinned to the CPU build: an open torch requirement would pull a CUDA build of several GB. `full` is
# everything sgf does; a robot-side machine that only deploys an export needs '.[deploy]' (no torch).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[full,dev,ray,peers]'
	touch $(STAMP)

quickstart: $(STAMP)
	$(BIN)/python -m stages.quickstart

# One torch thread per process and one pytest worker per core: small tensors run fastest that way.
test: lint
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n auto --dist loadfile

# mypy reads its packages and settings from pyproject.toml's [tool.mypy].
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy

# params.yaml's comments from the keys' help (sgf_cli/config.py), after a key or its help changed.
params: $(STAMP)
	$(BIN)/python -m sgf_cli.params_doc

bench: $(STAMP)
	$(BIN)/sgf bench envs

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
