# make test: create .venv, install btfdome with its test extras, lint (ruff), run the test suite.
# make demo: the same install, then the demo (a material, compression, evaluation, renders).
# make firmware: the C dome controller (firmware/): host build, ATmega2560 build (flash/RAM report)
#   and its simavr harness; as root on Debian the tools are installed with apt-get first. make test
#   builds it too; where the tools cannot be installed, the firmware tests skip with one line.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

FIRMWARE_DEBS := gcc make pkg-config gcc-avr binutils-avr avr-libc simavr libsimavr-dev libelf-dev

.PHONY: test lint demo bench clean firmware firmware-tools

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint firmware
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
	rm -rf $(VENV) demo-out bench-out firmware/build
