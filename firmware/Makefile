# HFRR DSP firmware: the portable core (src/) and its host port (host/).
#   make             build/hfrr-dsp-host (optimised) and build/asan/hfrr-dsp-host (ASan+UBSan)
#   make core        only compile the core with the strict flags (what a board build uses)
#   make header      regenerate include/hfrr_protocol.h from server/devices/dsp/protocol.py
#   make clean
#   make BUILD=/tmp/f32 EXTRA="-DHFRR_REAL_FLOAT=1"   single-precision core (bench only:
#                    the equivalence tests need the default double build)
CC ?= gcc
PYTHON ?= python3
BUILD ?= build
WARN = -std=c11 -Wall -Wextra -Werror -Wpedantic -Wshadow -Wstrict-prototypes \
       -Wmissing-prototypes -Wcast-qual -Wconversion -Wno-sign-conversion
# No -ffast-math: the control laws must round exactly like the host's (numba, no fastmath).
OPT = -O2 -fno-fast-math -ffp-contract=off $(EXTRA)
CORE_SRC = src/control.c src/centring.c src/crc32.c src/cobs.c src/heater.c src/dsp.c
HOST_SRC = host/plant.c host/host_hal.c host/main.c
HDRS = $(wildcard src/*.h host/*.h include/*.h)
SAN = -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1

.PHONY: all core header clean
all: $(BUILD)/hfrr-dsp-host $(BUILD)/asan/hfrr-dsp-host

$(BUILD)/hfrr-dsp-host: $(CORE_SRC) $(HOST_SRC) $(HDRS) Makefile
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(OPT) -o $@ $(CORE_SRC) $(HOST_SRC) -lm

$(BUILD)/asan/hfrr-dsp-host: $(CORE_SRC) $(HOST_SRC) $(HDRS) Makefile
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(SAN) -ffp-contract=off -o $@ $(CORE_SRC) $(HOST_SRC) -lm

core: $(CORE_SRC) $(HDRS)
	@mkdir -p $(BUILD)/core
	for f in $(CORE_SRC); do $(CC) $(WARN) $(OPT) -c $$f -o $(BUILD)/core/$$(basename $$f .c).o || exit 1; done
	for f in $(CORE_SRC); do $(CC) $(WARN) $(OPT) -DHFRR_REAL_FLOAT=1 -DHFRR_MIN_FREQUENCY_HZ=10u -c $$f -o $(BUILD)/core/$$(basename $$f .c)-f32.o || exit 1; done

header:
	cd .. && $(PYTHON) firmware/tools/gen_protocol.py

clean:
	rm -rf $(BUILD)
