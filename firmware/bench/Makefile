# Cycle bench: the control laws alone on the ATmega2560, run under simavr by
# bench/firmware_cycles.py. Separate from the product image (build/bench/).
BUILD   := ../build/bench
MCU     := atmega2560
CFLAGS  := -std=gnu11 -mmcu=$(MCU) -DF_CPU=16000000UL -O2 -Wall -Wextra -Werror \
           -Wno-unused-parameter -ffunction-sections -fdata-sections -I.. -idirafter /usr/include/simavr
SRC     := cycles.c $(wildcard ../control/*.c) $(wildcard ../control/*.S) ../runtime/estimator.c ../runtime/actuation.c

.PHONY: all clean profile
all: $(BUILD)/cycles.elf
# Same program with ribtc.c's phase stamps (max cycles per phase, per run).
profile: $(BUILD)/cycles_prof.elf

$(BUILD)/cycles_prof.elf: $(SRC) $(wildcard ../control/*.h) $(wildcard ../runtime/*.h)
	@mkdir -p $(BUILD)
	avr-gcc $(CFLAGS) -DRB_PROFILE $(SRC) -Wl,--gc-sections -Wl,--undefined=_mmcu -Wl,--section-start=.mmcu=0x910000 -lm -o $@

$(BUILD)/cycles.elf: $(SRC) $(wildcard ../control/*.h) $(wildcard ../runtime/*.h)
	@mkdir -p $(BUILD)
	avr-gcc $(CFLAGS) $(SRC) -Wl,--gc-sections -Wl,--undefined=_mmcu -Wl,--section-start=.mmcu=0x910000 -lm -o $@
	@avr-size --mcu=$(MCU) -C $@ | sed -n '/Program/,/Data/p'

clean:
	rm -rf $(BUILD)
