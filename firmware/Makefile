# Firmware build: the ATmega2560 image, the host build of the same control core and
# codec (shared library + C unit tests), and the simavr harness ("virtual Mega").
# Sections are owned by the room they build; each uses wildcards so adding a file
# to a room needs no edit here.
BUILD    := build
MCU      := atmega2560
F_CPU    := 16000000UL

CONTROL_SRC := $(wildcard control/*.c)
CONTROL_ASM := $(wildcard control/*.S)   # AVR implementations of C kernels (AVR image only)
PROTO_SRC   := $(wildcard protocol/*.c)
RUNTIME_SRC := $(wildcard runtime/*.c)   # hardware-free firmware logic (safety, conversion, dispatch)
HAL_SRC     := $(wildcard hal/*.c)       # AVR registers only: main, UART, timers, PWM, I2C/SPI, watchdog
SIM_SRC     := $(wildcard sim/*.c)
CTEST_SRC   := $(wildcard ../tests/firmware/test_*.c)

# Build id: git commit (+dirty) and a hash of the firmware sources, so a HELLO
# names exactly what was flashed.
SRC_HASH := $(shell cat $(sort $(CONTROL_SRC) $(CONTROL_ASM) $(PROTO_SRC) $(RUNTIME_SRC) $(HAL_SRC) $(wildcard */*.h)) 2>/dev/null | sha1sum | cut -c1-8)
GIT_REV  := $(shell git rev-parse --short=8 HEAD 2>/dev/null || echo nogit)
BUILD_ID ?= $(GIT_REV)-$(SRC_HASH)

COMMON_WARN := -Wall -Wextra -Werror -Wno-unused-parameter
AVR_CC      := avr-gcc
AVR_CFLAGS  := -std=c11 -mmcu=$(MCU) -DF_CPU=$(F_CPU) -O2 $(COMMON_WARN) \
               -ffunction-sections -fdata-sections -fstack-usage -I. -DBUILD_ID='"$(BUILD_ID)"'
# Extra defines for a variant image, e.g. the profile build of bench/firmware_cycles.py:
# make BUILD=build/prof BUILD_ID=prof AVR_DEFS=-DRT_PROFILE build/prof/bicycle_fw.elf
AVR_CFLAGS  += $(AVR_DEFS)
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections -Wl,-Map=$(BUILD)/avr/bicycle_fw.map -lm

HOST_CC     := cc
HOST_CFLAGS := -std=c11 -O2 -g $(COMMON_WARN) -fPIC -I. -DHOST_BUILD -DBUILD_ID='"$(BUILD_ID)"'

.PHONY: all avr host sim test clean size

all: avr host sim

# ---- AVR image --------------------------------------------------------------
AVR_OBJ := $(patsubst %.c,$(BUILD)/avr/%.o,$(CONTROL_SRC) $(PROTO_SRC) $(RUNTIME_SRC) $(HAL_SRC)) \
           $(patsubst %.S,$(BUILD)/avr/%_S.o,$(CONTROL_ASM))

avr: $(if $(HAL_SRC),$(BUILD)/bicycle_fw.elf $(BUILD)/bicycle_fw.hex)

$(BUILD)/avr/%.o: %.c $(wildcard */*.h)
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_CFLAGS) -c $< -o $@

# An assembly file's stack frames come from a hand-written <name>.su next to it (gcc's
# -fstack-usage format; the assembler has no such output): the stack estimate reads it.
$(BUILD)/avr/%_S.o: %.S $(wildcard control/*.su)
	@mkdir -p $(dir $@)
	$(AVR_CC) -mmcu=$(MCU) -c $< -o $@
	@if [ -f $*.su ]; then cp $*.su $(BUILD)/avr/$*_S.su; fi

$(BUILD)/bicycle_fw.elf: $(AVR_OBJ)
	$(AVR_CC) $(AVR_OBJ) $(AVR_LDFLAGS) -o $@
	@avr-size --mcu=$(MCU) -C $@ | sed -n '/Program/,/Data/p'
	@python3 ../hil/firmware.py memory $@ $(BUILD)/avr   # RAM incl. stack estimate, ≤ 75 %

$(BUILD)/bicycle_fw.hex: $(BUILD)/bicycle_fw.elf
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(BUILD)/bicycle_fw.elf
	avr-size --mcu=$(MCU) -C $<

# The build id is compiled into runtime.o (HELLO): rebuild it whenever the id
# changes, not only when runtime.c does.
BUILD_ID_STAMP := $(BUILD)/build_id.txt
$(shell mkdir -p $(BUILD); [ "$$(cat $(BUILD_ID_STAMP) 2>/dev/null)" = "$(BUILD_ID)" ] || echo "$(BUILD_ID)" > $(BUILD_ID_STAMP))
$(BUILD)/avr/runtime/runtime.o $(BUILD)/host/runtime/runtime.o: $(BUILD_ID_STAMP)

# ---- Host build of control core + codec + runtime logic -------------------------------------
HOST_OBJ := $(patsubst %.c,$(BUILD)/host/%.o,$(CONTROL_SRC) $(PROTO_SRC) $(RUNTIME_SRC))

host: $(if $(HOST_OBJ),$(BUILD)/libbicycle_core.so)

$(BUILD)/host/%.o: %.c $(wildcard */*.h)
	@mkdir -p $(dir $@)
	$(HOST_CC) $(HOST_CFLAGS) -c $< -o $@

$(BUILD)/libbicycle_core.so: $(HOST_OBJ)
	$(HOST_CC) -shared $(HOST_OBJ) -lm -o $@

# ---- C unit tests (host build, cmocka) --------------------------------------
CTEST_BIN := $(patsubst ../tests/firmware/%.c,$(BUILD)/tests/%,$(CTEST_SRC))

$(BUILD)/tests/%: ../tests/firmware/%.c $(HOST_OBJ) $(wildcard ../tests/firmware/*.h)
	@mkdir -p $(dir $@)
	$(HOST_CC) $(HOST_CFLAGS) -I../tests/firmware $< $(HOST_OBJ) -lcmocka -lm -o $@

# Fuzz tests once more under AddressSanitizer + UBSan (sources compiled directly).
ASAN_BIN := $(patsubst ../tests/firmware/%.c,$(BUILD)/asan/%,$(wildcard ../tests/firmware/test_fuzz*.c))

$(BUILD)/asan/%: ../tests/firmware/%.c $(CONTROL_SRC) $(PROTO_SRC) $(RUNTIME_SRC) $(wildcard */*.h)
	@mkdir -p $(dir $@)
	$(HOST_CC) $(HOST_CFLAGS) -fsanitize=address,undefined -fno-sanitize-recover=all -I../tests/firmware $< $(CONTROL_SRC) $(PROTO_SRC) $(RUNTIME_SRC) -lcmocka -lm -o $@

test: $(CTEST_BIN) $(ASAN_BIN)
	@set -e; for t in $(CTEST_BIN) $(ASAN_BIN); do echo "== $$t"; (cd .. && firmware/$$t); done

# ---- simavr harness ("virtual Mega") ----------------------------------------
SIM_CFLAGS := -std=gnu11 -O2 -g -Wall -Wextra $(shell pkg-config --cflags simavr 2>/dev/null) -I/usr/include/simavr
# libsimavr linked statically when libsimavr-dev ships the archive: the core's calls
# (one avr_run_one and its IO watches per instruction) then skip the PLT, ~14 % of the
# harness's time (docs/virtual_mega.md). No -march=native: CI machines differ.
SIM_LIBDIR := $(shell pkg-config --variable=libdir simavr 2>/dev/null || echo /usr/lib)
SIM_LIBS   := $(if $(wildcard $(SIM_LIBDIR)/libsimavr.a),$(SIM_LIBDIR)/libsimavr.a -lz,$(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)) -lelf -lutil -lpthread

# Tiny AVR programs that exercise the harness (tests/firmware/sim/).
FIXTURE_SRC := $(wildcard ../tests/firmware/sim/fixtures/*.c)
FIXTURES    := $(patsubst ../tests/firmware/sim/fixtures/%.c,$(BUILD)/sim_fixtures/%,$(FIXTURE_SRC))

sim: $(if $(SIM_SRC),$(BUILD)/virtual_mega) $(addsuffix .elf,$(FIXTURES)) $(addsuffix .hex,$(FIXTURES))

$(BUILD)/virtual_mega: $(SIM_SRC) $(wildcard sim/*.h)
	@mkdir -p $(dir $@)
	$(HOST_CC) $(SIM_CFLAGS) -Werror $(SIM_SRC) $(SIM_LIBS) -o $@

$(BUILD)/sim_fixtures/%.elf: ../tests/firmware/sim/fixtures/%.c
	@mkdir -p $(dir $@)
	$(AVR_CC) -std=gnu11 -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os $(COMMON_WARN) $< -o $@

$(BUILD)/sim_fixtures/%.hex: $(BUILD)/sim_fixtures/%.elf
	avr-objcopy -O ihex -R .eeprom $< $@

clean:
	rm -rf $(BUILD)
