# Set-up and main jobs. Each target creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-gpu bench lint docs clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,docs,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/pfhdp simulate chefworld-4x3 --algo pfhdp --steps 200 --seeds 10 --out runs/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

test-gpu: $(STAMP)
	$(BIN)/python -m pytest -q -m gpu tests/test_device.py
	$(BIN)/python benchmarks/bench_device.py

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_batch.py
	$(BIN)/python benchmarks/bench_planner.py
	$(BIN)/python benchmarks/bench_fused.py
	$(BIN)/python benchmarks/bench_fused.py --against no-compact --episodes 100
	$(BIN)/python benchmarks/bench_step.py
	$(BIN)/python benchmarks/bench_threads.py
	$(BIN)/python benchmarks/bench_threads.py --library --rounds 1

# the pages and the API reference; any Sphinx warning fails the build (-W)
docs: $(STAMP)
	$(BIN)/sphinx-build -W --keep-going -E -q -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

lint: $(STAMP)
	$(BIN)/ruff check pfhdp_torch tests benchmarks

clean:
	rm -rf $(VENV) runs .pytest_cache docs/_build dist build
