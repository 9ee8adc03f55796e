# make test: create .venv, install btfdome with its test extras, lint (ruff), run the test suite.
# make demo: the same install, then the demo (a material, compression, evaluation, renders).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Peer readers, each in a virtual environment of its own (tests/synthesis/test_peer_readers.py uses them).
# btf-extractor 1.7.0 is an sdist whose declared build needs (numpy < 1.20) do not build on Python 3.11:
# it is built without build isolation against these pins, which do.
PEERS := .venv-peers
BTF_EXTRACTOR := $(PEERS)/btf-extractor
BTF_EXTRACTOR_PINS := numpy==1.26.4 cython==0.29.37 setuptools wheel poetry-core==2.5.0

.PHONY: test lint peers demo bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# A peer that cannot be built (no registry, no compiler) leaves no stamp; its tests then skip with one line.
$(BTF_EXTRACTOR)/.installed:
	@command -v g++ >/dev/null && [ -e "$$($(PYTHON) -c 'import sysconfig; print(sysconfig.get_paths()["include"])')/Python.h" ] \
		|| (apt-get update -qq && apt-get install -y -qq g++ $(PYTHON)-dev) >/dev/null 2>&1 || true
	rm -rf $(BTF_EXTRACTOR)
	($(PYTHON) -m venv $(BTF_EXTRACTOR) \
		&& $(BTF_EXTRACTOR)/bin/python -m pip install --quiet $(BTF_EXTRACTOR_PINS) \
		&& $(BTF_EXTRACTOR)/bin/python -m pip install --quiet --no-build-isolation btf-extractor==1.7.0 \
		&& touch $@) || echo "btf-extractor could not be installed; its peer tests will skip"

peers: $(BTF_EXTRACTOR)/.installed

test: lint peers
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/btfdome demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/render_material.py
	$(BIN)/python benchmarks/compress_large.py

clean:
	rm -rf $(VENV) $(PEERS) demo-out bench-out
