# Two entry points: `make run` (main job on a generated model) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml experiments/pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# PYTHONWARNINGS: setuptools warns on every editable install that a folder named like
	# the package may shadow it (here the folder is the package)
	PYTHONWARNINGS=ignore $(BIN)/pip install -q -e ".[test]" -e ./experiments
	touch $(STAMP)

.PHONY: setup run test lint format docs bench reproduce
setup: $(STAMP)

run: $(STAMP)
	$(BIN)/harness run configs/default.toml

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python docs/build_api.py
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# API reference from the docstrings (pdoc) -> docs/api/; fails on any warning.
docs: $(STAMP)
	$(BIN)/python docs/build_api.py

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# Benchmarks write CSVs and plots under results/bench_*/ (real models via HARNESS_MODEL_PATH).
bench: $(STAMP)
	$(BIN)/python -m experiments.bench_cluster
	$(BIN)/python -m experiments.bench_pipeline
	$(BIN)/python -m experiments.bench_vpa
	$(BIN)/python -m experiments.bench_radiosity

reproduce: $(STAMP)
	$(BIN)/harness run configs/all.toml
