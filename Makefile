# Every target bootstraps .venv from nothing, so a fresh clone needs only `make run` / `make test`.
# The venv installs exactly the versions in requirements.lock (what the suite was last run with);
# pyproject.toml keeps the compatible ranges for people who install the package themselves.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LATEST := .venv-latest

.PHONY: run test test-latest system-deps lint typecheck bench openapi lock mutate clean

$(STAMP): pyproject.toml requirements.lock
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/roompose serve

# The suite on TEST_WORKERS processes (pytest-xdist): most of its time is services, brokers and
# browsers waiting on each other, so two processes on two cores take 0.6x the time of one.
TEST_WORKERS ?= 2

test: $(STAMP) system-deps
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

# Mosquitto and Chromium, which the suite drives for real (installed when missing).
system-deps:
	bash scripts/system-deps.sh

# The suite against the newest versions pyproject.toml's ranges allow (not part of `make test`):
# drift in numpy, scipy or scikit-learn shows up here before a user's fresh install meets it.
test-latest: system-deps
	rm -rf $(LATEST)
	$(PY) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade -e '.[dev,bench,fast]'
	$(LATEST)/bin/python -m pip freeze --exclude-editable | grep -iE '^(numpy|scipy|scikit-learn|numba)=='
	$(LATEST)/bin/python -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS)

lint: $(STAMP)
	$(BIN)/ruff check service tests
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/roompose bench

openapi: $(STAMP)
	$(BIN)/python -m roompose.api.openapi_dump openapi/openapi.json

# Mutation testing of nav350/, core/, store/ and api/auth (docs/testing.md; not part of `make test`).
# By default a seeded random sample of each package's mutants (the kill ratio with a 95 % interval;
# MUTATE_FLAGS="--seed S" redraws a sample, "--all" tests every mutant).
# MUTATE=nav350 (or "store api/auth", or a module: core/room) limits it; MUTATE_MINUTES caps
# the time (default 30); MUTATE_FLAGS=--resume continues a capped run, --recheck reruns the
# last run's survivors against the current tests.
MUTATE ?=
MUTATE_MINUTES ?= 30
MUTATE_FLAGS ?=
mutate: $(STAMP) system-deps
	$(BIN)/python -c "import mutmut" 2>/dev/null || $(BIN)/python -m pip install --quiet 'mutmut>=3.8,<4'
	$(BIN)/python scripts/mutate.py $(MUTATE) --minutes $(MUTATE_MINUTES) $(MUTATE_FLAGS)

# Refresh the lock after changing a dependency range in pyproject.toml.
lock: $(STAMP)
	$(BIN)/uv pip compile pyproject.toml --extra dev --extra bench --extra fast --python-version 3.11 \
		-o requirements.lock --custom-compile-command "make lock"

clean:
	rm -rf $(VENV) $(LATEST) .pytest_cache .mypy_cache .ruff_cache
