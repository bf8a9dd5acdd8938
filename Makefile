# zpm entry points.  Every target bootstraps .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean browser

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/zpm demo --out zpm-out --force

# The HTML study report is tested in a real headless browser (Debian's Chromium).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing Debian's chromium for the report's browser test"; \
	  apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; }

# Studies marked slow (e.g. the 13A.1 order-doubling check) run with the benchmarks.
# Two pytest-xdist workers, each test file in one of them (its session fixtures solved
# once per worker), the dearest files first (tests/conftest.py DEAREST_FIRST; xdist's
# reorder by test count would undo that).  The suite starts some 150 Python processes:
# bytecode is written even where PYTHONDONTWRITEBYTECODE is set, so that each does not
# compile zpm and rewrite the test modules again (4.4 s instead of 9.0 s to collect).
test: $(STAMP) browser
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder -m "not slow"

bench: $(STAMP) browser
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/nlp_cache.py
	$(BIN)/python benchmarks/corrections.py
	$(BIN)/python benchmarks/mesh.py
	$(BIN)/python benchmarks/feedback.py
	$(BIN)/python benchmarks/plant.py
	$(BIN)/python benchmarks/sensors.py
	$(BIN)/python benchmarks/updates.py iss-12a1-yaw90
	$(BIN)/python benchmarks/updates.py iss-13a1-recovery
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src

clean:
	rm -rf $(VENV) zpm-out .pytest_cache .mypy_cache .ruff_cache
