# Build the base firmware for an ATmega328P at 16 MHz (Arduino Uno/Nano).
#   make                 -> build/base.elf, build/base.hex
#   make BUILD=/tmp/x    -> elsewhere (the tests build into a tmp dir)
#   make host            -> build/libbase_host.so (the same C, for the host-side vector tests)
# Flash: avrdude -p m328p -c arduino -P /dev/ttyUSB0 -b 115200 -U flash:w:build/base.hex
BUILD ?= build
MCU ?= atmega328p
F_CPU ?= 16000000UL
CC_AVR ?= avr-gcc
CC ?= cc
SRC = link_proto.c pattern.c base.c
CFLAGS_AVR = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu99 -Wall -Wextra -ffunction-sections -fdata-sections
CFLAGS_HOST = -O2 -std=gnu99 -Wall -Wextra -fPIC -shared

all: $(BUILD)/base.hex

$(BUILD)/base.elf: $(SRC) avr_main.c base.h link_proto.h pattern.h
	mkdir -p $(BUILD)
	$(CC_AVR) $(CFLAGS_AVR) -Wl,--gc-sections -o $@ $(SRC) avr_main.c
	avr-size $@

$(BUILD)/base.hex: $(BUILD)/base.elf
	avr-objcopy -O ihex -R .eeprom $< $@

host: $(BUILD)/libbase_host.so

$(BUILD)/libbase_host.so: $(SRC) host_stubs.c base.h link_proto.h pattern.h
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS_HOST) -o $@ $(SRC) host_stubs.c

clean:
	rm -rf $(BUILD)

.PHONY: all host clean
