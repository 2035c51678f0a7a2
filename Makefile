# Both targets build .venv on a fresh machine, and rebuild it when pyproject.toml is newer.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
BIN := $(VENV)/bin

.PHONY: bench test check lint docs docs-write clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[backends,dev]'
	touch $(STAMP)

bench: $(STAMP)
	$(BIN)/dualnet-bench run --out results --force
	$(BIN)/dualnet-bench precision --out results
	$(BIN)/dualnet-bench report results/
	gzip -kf results/results.csv  # the committed copy (the CSV itself is ignored: 11 MB)

test: $(STAMP)
	$(BIN)/python -m pytest -q

docs: $(STAMP)  # every quoted command runs; every generated copy matches its committed file
	$(BIN)/python docs/verify.py

docs-write: $(STAMP)  # refresh the generated copies in README.md and docs/
	$(BIN)/python docs/verify.py --write

lint: $(STAMP)
	$(BIN)/ruff check bench solvers tests

clean:
	rm -rf $(VENV)
