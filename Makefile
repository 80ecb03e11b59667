# Both targets work from a fresh clone with only Python >= 3.11 present.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean docs

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/twisttilt fly --out runs/demo --overwrite
	$(BIN)/twisttilt compare --scenario composite-40s --out runs/demo-compare

test: $(STAMP)
	$(BIN)/ruff check src tests bench examples docs/make_images.py
	$(BIN)/python -m pytest
	$(MAKE) docs

# The documentation site (mkdocs.yml) into build/site: --strict turns every warning (a broken link or anchor, a page
# left out of the nav, a docstring mkdocstrings cannot read) into a failure. Offline: nothing is fetched.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict --quiet

# The inner loop: every tier but the tests marked slow (about a third of the time).
test-fast: $(STAMP)
	$(BIN)/ruff check src tests bench examples docs/make_images.py
	$(BIN)/python -m pytest -m 'not slow'

bench: $(STAMP)
	PYTHON=$(PYTHON) sh bench/setup_rotorpy.sh || echo "bench: RotorPy's environment could not be made; its rows are skipped"
	$(BIN)/python bench/bench_all.py --json bench/out/bench.json

clean:
	rm -rf $(VENV) runs build *.egg-info src/*.egg-info
