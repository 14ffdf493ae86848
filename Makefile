# Two commands for a fresh machine:  make demo   and   make test
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.simtune-installed
OUT ?= results/demo

# The test tiers (tests/conftest.py): `make test` is the default tier, the README's command and
# what CI runs first (<= 5 min on 2 cores); `make test-integration` and `make test-slow` are the
# rest, which CI runs after it; `make test-blas` repeats the default tier on other BLAS kernels.
PYTEST := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest
WORKERS ?= 2

LOCK := requirements/lock.txt

.PHONY: install demo test test-integration test-slow test-blas test-all test-lowest \
	check-foreign-torch lock typecheck docs lint format bench clean

# The library, the paper's reproduction (with its MuJoCo tasks) and the development tools,
# every package at its version in the lock (torch==2.13.0 among them, in the same pip call as
# everything else: an unpinned resolve pulls a multi-GB CUDA build of a newer torch).
$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c $(LOCK) -e ".[reproduction,mujoco,dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m simtune demo --out $(OUT)

test: $(STAMP)
	$(PY) -m ruff check src tests benchmarks
	$(PY) -m ruff format --check src tests benchmarks
	$(PYTEST) -m "not slow and not integration" -q -n $(WORKERS)

test-integration: $(STAMP)
	$(PYTEST) -m "integration and not slow" -q -n $(WORKERS)

test-slow: $(STAMP)
	$(PYTEST) -m slow -q

# The default tier again with other BLAS kernels (numpy's OpenBLAS, torch's MKL): a test that
# compares floats too tightly fails here before it fails on a user's machine.
test-blas: $(STAMP)
	OPENBLAS_CORETYPE=Prescott MKL_CBWR=COMPATIBLE MKL_ENABLE_INSTRUCTIONS=SSE4_2 \
		$(PYTEST) -m "not slow and not integration" -q -n $(WORKERS)

test-all: test test-integration test-slow

# The library alone (no reproduction) in a new venv (.venv-lowest) on the lowest versions of
# its dependencies (requirements/lowest.txt), and its part of the default tier.
test-lowest:
	PYTHON=$(PYTHON) WORKERS=$(WORKERS) scripts/test_lowest.sh

# The library's wheel installed into a new venv (.venv-foreign) that already holds another
# torch: torch must stay, and the README's library example must run.
check-foreign-torch:
	PYTHON=$(PYTHON) scripts/check_foreign_torch.sh

# Regenerate requirements/lock.txt from the extras' pins (review the diff before committing).
lock:
	PYTHON=$(PYTHON) scripts/lock.sh

# The documentation site with the API reference from the docstrings (mkdocs.yml), warnings as
# errors; written to results/site.
docs: $(STAMP)
	$(PY) -m mkdocs build --strict

# The library's type check (its files and settings: [tool.mypy] in pyproject.toml).
typecheck: $(STAMP)
	$(PY) -m mypy

format: $(STAMP)
	$(PY) -m ruff format src tests benchmarks
	$(PY) -m ruff check --fix src tests benchmarks

bench: $(STAMP)
	$(PY) benchmarks/decision_time.py

clean:
	rm -rf $(VENV) .venv-lowest .venv-foreign .venv-lock results .pytest_cache .ruff_cache
