# make test: create .venv, install btfdome with its test extras, lint (ruff), run the test suite.
# make demo: the same install, then the demo (a material, compression, evaluation, renders).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint demo bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/btfdome demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/render_material.py
	$(BIN)/python benchmarks/compress_large.py

clean:
	rm -rf $(VENV) demo-out bench-out
