# make test: create .venv, install btfdome with its test extras, lint (ruff), run the test suite.
# make demo: the same install, then the demo (a material, compression, evaluation, renders).
# make firmware: the C dome controller (firmware/): host build, ATmega2560 build (flash/RAM report)
#   and its simavr harness; as root on Debian the tools are installed with apt-get first. make test
#   builds it too; where the tools cannot be installed, the firmware tests skip with one line.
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

FIRMWARE_DEBS := gcc make pkg-config gcc-avr binutils-avr avr-libc simavr libsimavr-dev libelf-dev

.PHONY: test lint peers browser demo bench clean firmware firmware-tools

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

# The viewer's browser tests drive Debian's chromium through chromium-driver: installed here when root on
# Debian; elsewhere, or if apt-get fails, those tests skip with one line.
browser:
	@if ! command -v chromedriver >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null) \
		|| echo "could not install chromium and chromium-driver: the viewer's browser tests will skip"; \
	fi

test: lint peers browser firmware
	$(BIN)/python -m pytest -q

# Not fatal: without the tools (not root, no apt-get, no network) the firmware tests skip with one line.
firmware-tools:
	@if command -v cc >/dev/null && command -v avr-gcc >/dev/null && [ -f /usr/include/simavr/sim_avr.h ]; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "firmware: installing $(FIRMWARE_DEBS) with apt-get"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	    $(FIRMWARE_DEBS)) >/dev/null 2>&1 || echo "firmware: apt-get failed; the firmware tests that need it will skip"; \
	else echo "firmware: avr-gcc or simavr missing and apt-get not usable here; the firmware tests will skip"; fi

firmware: firmware-tools
	@if command -v cc >/dev/null; then $(MAKE) --no-print-directory -C firmware; \
	else echo "firmware: no C compiler; the firmware tests will skip"; fi

demo: $(STAMP)
	$(BIN)/btfdome demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/render_material.py
	$(BIN)/python benchmarks/compress_large.py

clean:
	rm -rf $(VENV) $(PEERS) demo-out bench-out firmware/build
