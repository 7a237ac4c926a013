# The two commands a new user needs: `make demo` and `make test`. Both set up .venv when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean zenohd experiments-quick

$(STAMP): pyproject.toml setup.py
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/sim-fleet demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)  ## ruff, then mypy (schemas strict, see pyproject.toml)
	$(BIN)/ruff check .
	$(BIN)/mypy schemas agent fusion_server sim_fleet deploy

bench: $(STAMP)
	$(BIN)/python bench/agent_frames.py
	$(BIN)/python bench/ingest.py
	$(BIN)/sim-fleet bench --quick

experiments-quick: $(STAMP)  ## the paper's experiments at CI size (docs/RESULTS.md has the full ones)
	$(BIN)/sim-fleet experiment all --quick --out runs/experiments-quick

zenohd:  ## the real Zenoh router, built once into ~/.cache/scoutmap (deploy/zenohd.py)
	$(PY) -m deploy.zenohd build

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
