# pfnn-jax: `make train` and `make test` set everything up on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup train test test-all bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

train: $(STAMP)  ## set up, then run the main job
	$(PY) -m experiments.train_pfnn $(ARGS)

test: $(STAMP)  ## set up, then run the default test suite
	$(PY) -m pytest -q -n 2 $(ARGS)

test-all: $(STAMP)  ## the default suite plus tests marked slow
	$(PY) -m pytest -q -n 2 -m "slow or not slow" $(ARGS)

bench: $(STAMP)  ## kernel benchmarks (SUITE=kernels|...)
	$(PY) -m experiments.bench --suite $(or $(SUITE),kernels) $(ARGS)

lint: $(STAMP)
	$(PY) -m ruff check pfnn_jax data_tools experiments tests

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .ruff_cache bench_results runs
