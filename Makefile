# loco: `make demo` runs the pipeline at demo scale, `make test` runs the test suite.
# Both create .venv and install everything on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint bench mutate clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/loco demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -m "not slow" -q

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/loco bench sim

# Mutation testing (docs/mutation.md), not part of `make test`: one module after another, one worker,
# niced, each capped at MUTATE_CAP_S seconds. `make mutate MODULES="accounting mppi"` for some of them.
MUTATE_STAMP := $(VENV)/.mutate-installed
MODULES ?=
$(MUTATE_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,mutate]'
	touch $(MUTATE_STAMP)

mutate: $(MUTATE_STAMP)
	nice -n 15 env OMP_NUM_THREADS=1 $(BIN)/python tools/mutate.py $(MODULES)

clean:
	rm -rf $(VENV) build *.egg-info
