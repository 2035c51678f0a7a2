# Both targets build .venv on a fresh machine, and rebuild it when pyproject.toml is newer.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
BIN := $(VENV)/bin

.PHONY: bench test check lint docs docs-write clean

$(STAMP): pyproject.toml
	@echo "==> [1/3] creating $(VENV) (a virtual environment for dualnet-bench)"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "==> [2/3] upgrading pip"
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "==> [3/3] installing dualnet-bench and its solver backends (a few minutes the first time)"
	$(BIN)/python -m pip install --progress-bar off -e '.[backends,dev]'
	touch $(STAMP)
	@echo "==> installed. Run the command as $(BIN)/dualnet-bench --help,"
	@echo "    or put it on PATH for this shell first: source $(BIN)/activate"

bench: $(STAMP)
	$(BIN)/dualnet-bench run --out results --force
	$(BIN)/dualnet-bench precision --out results
	$(BIN)/dualnet-bench report results/
	gzip -kf results/results.csv  # the committed copy (the CSV itself is ignored: 11 MB)

# one pytest process per core, at most 4 (pytest-xdist): each compiles the numba kernels its
# tests need on a fresh cache; on 2 cores 5-6 min from a fresh clone instead of 11
test: $(STAMP)
	@echo "==> running the tests (pytest on up to 4 processes; a few minutes on 2 cores)"
	$(BIN)/python -m pytest -q -n auto --maxprocesses=4 --dist worksteal

docs: $(STAMP)  # every quoted command runs; every generated copy matches its committed file
	$(BIN)/python docs/verify.py

docs-write: $(STAMP)  # refresh the generated copies in README.md and docs/
	$(BIN)/python docs/verify.py --write

lint: $(STAMP)
	$(BIN)/ruff check bench solvers tests benchmarks docs

clean:
	rm -rf $(VENV)
