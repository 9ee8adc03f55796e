# The dome controller firmware (docs/firmware.md): one portable core, two targets.
#   make            host build (build/dome-host) and, where avr-gcc and simavr exist, the AVR build and its harness
#   make host       build/dome-host: the controller as a POSIX process on a pseudo-terminal
#   make avr        build/dome-avr.elf/.hex for the ATmega2560, and the flash/RAM report
#   make sim        build/dome-simavr: runs build/dome-avr.elf in simavr on a pseudo-terminal
CC ?= cc
AVR_CC ?= avr-gcc
AVR_SIZE ?= avr-size
AVR_OBJCOPY ?= avr-objcopy
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -Wshadow -Wconversion -Os
CORE := src/dome.c src/proto.c
HEADERS := src/dome.h src/proto.h src/hal.h Makefile
POSIX := posix/process.c posix/process.h
# ATmega2560: 256 KiB flash, 8 KiB RAM
AVR_FLASH := 262144
AVR_RAM := 8192

.PHONY: all host avr sim clean

all: host $(if $(shell command -v $(AVR_CC)),avr) $(if $(wildcard /usr/include/simavr/sim_avr.h),sim)

host: build/dome-host

build/dome-host: $(CORE) host/hal_host.c $(POSIX) $(HEADERS)
	@mkdir -p build
	$(CC) $(CFLAGS_COMMON) -DDOME_SHUTTER_LINES=160 -DDOME_FW_VERSION='"1.0.0+host"' -o $@ $(CORE) host/hal_host.c posix/process.c

avr: build/dome-avr.hex
	@$(AVR_SIZE) -A build/dome-avr.elf | awk -v flash=$(AVR_FLASH) -v ram=$(AVR_RAM) \
	  '$$1==".text"||$$1==".data"{f+=$$2} $$1==".data"||$$1==".bss"||$$1==".noinit"{r+=$$2} \
	  END{printf "ATmega2560 build: flash %d of %d bytes (%.1f%%), RAM (static) %d of %d bytes (%.1f%%)\n", f, flash, 100*f/flash, r, ram, 100*r/ram}'

build/dome-avr.elf: $(CORE) avr/hal_avr.c $(HEADERS)
	@mkdir -p build
	$(AVR_CC) $(CFLAGS_COMMON) -mmcu=atmega2560 -DF_CPU=16000000UL -DDOME_SHUTTER_LINES=16 \
	  -DDOME_FW_VERSION='"1.0.0+avr"' -DDOME_CACHE_SIZE=4 -ffunction-sections -fdata-sections -Wl,--gc-sections -o $@ $(CORE) avr/hal_avr.c

build/dome-avr.hex: build/dome-avr.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

sim: build/dome-simavr

build/dome-simavr: sim/harness.c $(POSIX)
	@mkdir -p build
	$(CC) -std=gnu11 -Wall -Wextra -Werror -O2 $$(pkg-config --cflags simavr) -o $@ sim/harness.c posix/process.c \
	  $$(pkg-config --libs simavr) -lelf -lpthread

clean:
	rm -rf build
