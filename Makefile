# pfnn-jax: `make train` and `make test` set everything up on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup train test test-all bench lint clean

WEB    := experiments/playground/web
THREE  := $(WEB)/node_modules/three/package.json

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# the playground's WebGL renderer (three.js, pinned by package-lock.json) from npm; without
# npm the playground says how to get it and its tests skip with the reason
$(THREE): $(WEB)/package.json $(WEB)/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
	  (cd $(WEB) && npm ci --no-audit --no-fund --silent) && touch $(THREE) \
	  || echo "make: npm could not install three.js; the playground is unavailable" >&2; \
	else echo "make: npm not found; the playground (three.js) is unavailable" >&2; fi

setup: $(STAMP) $(THREE)

train: $(STAMP) $(THREE)  ## set up, then run the main job
	$(PY) -m experiments.train_pfnn $(ARGS)

test: $(STAMP) $(THREE)  ## set up, then run the default test suite
	$(PY) -m pytest -q -n 2 $(ARGS)

test-all: $(STAMP) $(THREE)  ## the default suite plus tests marked slow
	$(PY) -m pytest -q -n 2 -m "slow or not slow" $(ARGS)

bench: $(STAMP)  ## kernel benchmarks (SUITE=kernels|...)
	$(PY) -m experiments.bench --suite $(or $(SUITE),kernels) $(ARGS)

lint: $(STAMP)
	$(PY) -m ruff check pfnn_jax data_tools experiments tests

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .ruff_cache bench_results runs
