# loco: `make demo` runs the pipeline at demo scale, `make test` runs the test suite.
# Both create .venv and install everything on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

INTEROP_PY ?= python3.12
INTEROP := .venv-interop

.PHONY: demo test test-all lint bench mutate clean interop-venv test-interop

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

# LeRobot >= 0.5 needs Python >= 3.12 (and brings torch, several GB): its own venv, the pins of the
# `interop` extra in pyproject.toml; tests/pipeline/test_lerobot_real.py runs it (skipped without it)
interop-venv:
	test -x $(INTEROP)/bin/python || $(INTEROP_PY) -m venv $(INTEROP)
	$(INTEROP)/bin/pip install --quiet --upgrade pip
	$(INTEROP)/bin/pip install --quiet 'lerobot[dataset]==0.7.1' 'lerobot-doctor==0.2.0'

test-interop: $(STAMP) interop-venv
	$(BIN)/python -m pytest tests/pipeline/test_lerobot_real.py tests/pipeline/test_interop.py -q

clean:
	rm -rf $(VENV) $(INTEROP) build *.egg-info
