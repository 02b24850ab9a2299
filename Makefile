# Two entry points for a fresh machine: `make demo` (install + run the main job) and `make test`.
# Both build .venv in the repo; torch==2.13.0 (CPU build) is installed before anything that pulls torch in.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false

.PHONY: install demo demo-quick test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install torch==2.13.0
	$(PIP) install -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/vlmgloc demo --out out/demo

demo-quick: $(STAMP)
	$(VENV)/bin/vlmgloc demo --quick --out out/demo-quick

test: $(STAMP)
	$(PY) -m pytest -q -n 2 -p no:cacheprovider tests

bench: $(STAMP)
	$(PY) benchmarks/bench_raycast.py
	$(PY) benchmarks/bench_filter.py --quick

clean:
	rm -rf $(VENV) out .pytest_cache
