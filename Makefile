# mapless: `make demo` runs the pipeline, `make test` runs every check. Both create .venv.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint layers typecheck unit train lock assets wheel clean fuzz

$(STAMP): requirements.lock pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), f"mapless needs Python 3.11, found {sys.version.split()[0]}: set PYTHON=/path/to/python3.11"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip "setuptools>=77" wheel
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mapless demo

test: lint layers typecheck unit

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The layer rule (docs/architecture.md): import-linter contracts in pyproject.toml. String
# imports and `-m` subprocesses are checked by tests/test_layers.py (part of `unit`).
layers: $(STAMP)
	$(BIN)/lint-imports --no-cache

# mypy strict on every package. mypy cannot follow the editable install's import hook, so it
# checks the packages through a link tree (build/typecheck/mapless/<pkg> -> <pkg>/) in which
# `mapless.sim` etc. resolve: imports across packages are then typed, not Any.
PACKAGES := runtime sim train export bench cli
typecheck: $(STAMP)
	rm -rf build/typecheck && mkdir -p build/typecheck/mapless
	for p in $(PACKAGES); do ln -s ../../../$$p build/typecheck/mapless/$$p; done
	MYPYPATH=build/typecheck $(BIN)/mypy $$(find -L build/typecheck/mapless -name '*.py' | sort)

unit: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BIN)/python -m pytest -q

# Train a fresh policy with the shipped policy's recipe (docs/training.md: --recipe transfer).
train: $(STAMP)
	$(BIN)/mapless train --recipe transfer

# The runtime ships a copy of the trained policy (runtime/assets/policy.onnx, package data):
# refresh it after a new train/pretrained/policy.onnx. tests/test_wheel.py checks they match.
assets:
	cp train/pretrained/policy.onnx runtime/assets/policy.onnx

# A wheel with version and commit recorded at build time (tools/build_hooks.py), in dist/.
wheel: $(STAMP)
	$(BIN)/python -m pip wheel --quiet --no-deps --no-build-isolation --wheel-dir dist .

# The controller's safety properties on 10^6 mutated real scans (docs/reliability.md); not in
# `make test`. Prints the counts and exits non-zero on any violation.
FUZZ_CASES ?= 1000000
fuzz: $(STAMP)
	nice -n 10 $(BIN)/python tests/fuzz_controller.py --cases $(FUZZ_CASES)

lock: $(STAMP)
	$(BIN)/python .ci/lock.py

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache
