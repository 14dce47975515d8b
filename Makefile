# One-command setup: every target makes the local virtualenv first.
# torch==2.13.0 is installed before the project so pip takes the CPU build on disk
# instead of resolving an open range to a multi-GB CUDA wheel.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TORCH ?= torch==2.13.0
OUT ?= out/demo
JOBS ?= 2

.PHONY: venv demo lint test test-all mutate bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "$(TORCH)"
	$(BIN)/pip install --quiet -e ".[test,all]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m atvsnet demo --out $(OUT)

# style and layers first (seconds), then the suite
lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -m pytest -q -m "not slow" -n $(JOBS)

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -n $(JOBS)

# mutation score of the fast suite (tests/mutants.toml, one mutant at a time on a scratch copy)
mutate: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python tests/mutate.py

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sweep.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
