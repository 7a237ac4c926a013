# The two commands a new user needs: `make demo` and `make test`. Both set up .venv when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench bench-deploy clean zenohd cluster experiments-quick

$(STAMP): pyproject.toml setup.py
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -c "from fusion_server import kernels; kernels.warm()"  # numba's compiled cache, once
	$(BIN)/python -c "from agent.state_estimation import tick; tick.warm()"  # the estimator's, likewise
	$(BIN)/python -c "from sim_fleet import truth_kernel; truth_kernel.warm()"  # the truth probe's, likewise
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
	$(BIN)/python bench/exploration.py
	$(BIN)/sim-fleet bench --quick

bench-deploy: $(STAMP)  ## the deployment figures (docs/PERFORMANCE.md, 2026-12-17); --postgres needs PostgreSQL's server
	$(BIN)/python bench/rest.py
	$(BIN)/python bench/freshness.py
	$(BIN)/python bench/memory.py
	$(BIN)/python bench/agents500.py --agents 300
	$(BIN)/python bench/ingest.py --postgres
	$(BIN)/python bench/rest.py --postgres

experiments-quick: $(STAMP)  ## the paper's experiments at CI size (docs/RESULTS.md has the full ones)
	$(BIN)/sim-fleet experiment all --quick --out runs/experiments-quick

zenohd:  ## the real Zenoh router, built once into ~/.cache/scoutmap (deploy/zenohd.py)
	$(PY) -m deploy.zenohd build

# docker-compose.yml's topology as plain processes (deploy/cluster.py): two meshed zenohd, PostgreSQL, two fusion
# replicas, scouts; until Ctrl-C. Options: make cluster CLUSTER_ARGS="--duration-s 120 --scouts 2"
CLUSTER_ARGS ?=
cluster: $(STAMP)
	$(BIN)/python -m deploy.cluster $(CLUSTER_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
