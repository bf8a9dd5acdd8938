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
# once per worker): 12 min 31 s in one process, 6 min 58 s in two on this 2-core machine.
test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow"

bench: $(STAMP) browser
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/nlp_cache.py
	$(BIN)/python benchmarks/corrections.py
	$(BIN)/python benchmarks/mesh.py
	$(BIN)/python benchmarks/feedback.py
	$(BIN)/python benchmarks/updates.py iss-12a1-yaw90
	$(BIN)/python benchmarks/updates.py iss-13a1-recovery
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src

clean:
	rm -rf $(VENV) zpm-out .pytest_cache .mypy_cache .ruff_cache
