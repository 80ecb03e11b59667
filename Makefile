# Both targets work from a fresh clone with only Python >= 3.11 present.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean docs browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# compare flies 3 seeds per scheme by default (6 multibody runs, ~40 s of CPU); the demo flies 2, which still gives
# each cell a mean ± std and each Δ its spread verdict, in about two thirds of the time.
demo: $(STAMP)
	$(BIN)/twisttilt fly --out runs/demo --overwrite
	$(BIN)/twisttilt compare --scenario composite-40s --seeds 2 --out runs/demo-compare --overwrite

# The slow tier opens a report in headless Chromium (tests/integration/test_report_browser.py): install the Debian
# package where we may (root, or sudo without a password); otherwise carry on, and that test skips saying why.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) || echo "browser: apt-get could not install chromium; the browser test will skip"; \
	  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null && command -v apt-get >/dev/null 2>&1; then \
	    (sudo -n apt-get update -qq && sudo -n apt-get install -y -qq chromium >/dev/null) || echo "browser: apt-get could not install chromium; the browser test will skip"; \
	  else echo "browser: no chromium and no way to install it here (Debian: apt-get install chromium); the browser test will skip"; fi; }

test: $(STAMP) browser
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
