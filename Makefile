# Two entry points: `make demo` (the flagship run) and `make test` (everything CI runs);
# `make test-quick` is the unit tests without the slow ones (notebooks, docs build, wheel builds).
# Each creates the virtual environment in .venv/ from pyproject.toml on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-quick docs bench venv clean-cache

venv: $(STAMP)

# the test extra pulls in the plot, progress and docs extras: everything the demo and the tests use
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e '.[test]'
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m dmech.solvers.demo

test: $(STAMP)
	$(PY) -m pytest

# every test not marked slow (pyproject.toml's markers): no notebooks, docs build or wheel builds
test-quick: $(STAMP)
	$(PY) -m pytest -m "not slow"

# the documentation site in docs/_build/html (also built, warnings as errors, by `make test`)
docs: $(STAMP)
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# the compile cache is per user (solvers.default_cache_dir(): $DMECH_CACHE or ~/.cache/dmech)
clean-cache: $(STAMP)
	$(PY) -c "import shutil; from dmech import solvers; shutil.rmtree(solvers.default_cache_dir(), ignore_errors=True)"
