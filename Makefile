# make test: create .venv, install btfdome with its test extras, lint (ruff), run the test suite.
# make demo: the same install, then the demo (a material, compression, evaluation, renders).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint browser demo bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The viewer's browser tests drive Debian's chromium through chromium-driver: installed here when root on
# Debian; elsewhere, or if apt-get fails, those tests skip with one line.
browser:
	@if ! command -v chromedriver >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null) \
		|| echo "could not install chromium and chromium-driver: the viewer's browser tests will skip"; \
	fi

test: lint browser
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/btfdome demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/render_material.py
	$(BIN)/python benchmarks/compress_large.py

clean:
	rm -rf $(VENV) demo-out bench-out
