# fourphase firmware: ATmega2560 (Arduino Mega 2560) I/O firmware + host-native tests.
#
#   make                 build/firmware.elf + build/firmware.hex (1 Mbaud)
#   make BAUD=115200     the same at 115200 baud
#   make EXTRA_CFLAGS=-DFP_MAX_RATE_HZ=1000 BUILD=/tmp/x   (benchmark variants)
#   make test            host-native unit tests of the core and codec (golden vectors),
#                        decoder fault injection and fuzz; under ASan/UBSan when available
#   make flash PORT=/dev/ttyACM0   flash a real board through its bootloader (avrdude)
#   make size            section sizes of the elf
#   make clean

BUILD   ?= build
MCU     := atmega2560
F_CPU   := 16000000UL
BAUD    ?= 1000000
PORT    ?= /dev/ttyACM0
VECTORS ?= $(CURDIR)/../vectors

AVR_CC      ?= avr-gcc
AVR_OBJCOPY ?= avr-objcopy
AVR_SIZE    ?= avr-size
AVRDUDE     ?= avrdude

WARN   := -Wall -Wextra -Werror -pedantic
CORE   := fp_codec.c fp_device.c fp_pwm.c fp_debounce.c
HEADERS:= fp_codec.h fp_device.h fp_pwm.h fp_debounce.h fp_hal.h

# -flto: the command path crosses the core, the codec and the PWM scheduler (their
# small functions are inlined into the receive interrupt's path)
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DFP_BAUD=$(BAUD)UL -Os -flto -std=gnu11 \
              $(WARN) -ffunction-sections -fdata-sections -fshort-enums $(EXTRA_CFLAGS)
AVR_LDFLAGS:= -mmcu=$(MCU) -Wl,--gc-sections -Wl,-Map=$(BUILD)/firmware.map

HOST_CC ?= cc
SAN     := $(shell printf 'int main(void){return 0;}' > /tmp/fp_san_probe.c && \
             $(HOST_CC) -fsanitize=address,undefined /tmp/fp_san_probe.c -o /tmp/fp_san_probe \
             2>/dev/null && /tmp/fp_san_probe && echo -fsanitize=address,undefined \
             -fno-sanitize-recover=all)
HOST_CFLAGS := -std=c11 -g -O1 $(WARN) $(SAN)

.PHONY: all bench-elf test flash size clean

all: $(BUILD)/firmware.elf $(BUILD)/firmware.hex

# codec cycle benchmark for the simavr harness (bench/bench_firmware.py)
bench-elf: $(BUILD)/codec_bench.elf

$(BUILD)/codec_bench.elf: $(CORE) avr/codec_bench.c $(HEADERS) Makefile | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) -mmcu=$(MCU) -Wl,--gc-sections -o $@ avr/codec_bench.c fp_codec.c

$(BUILD)/firmware.elf: $(CORE) avr/main.c $(HEADERS) Makefile | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ avr/main.c $(CORE)

$(BUILD)/firmware.hex: $(BUILD)/firmware.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

size: $(BUILD)/firmware.elf
	$(AVR_SIZE) --format=avr --mcu=$(MCU) $<

$(BUILD)/host/test_codec: tests/test_codec.c tests/testlib.c tests/testlib.h fp_codec.c $(HEADERS) | $(BUILD)/host
	$(HOST_CC) $(HOST_CFLAGS) -o $@ tests/test_codec.c tests/testlib.c fp_codec.c

$(BUILD)/host/test_device: tests/test_device.c tests/testlib.c tests/testlib.h $(CORE) $(HEADERS) | $(BUILD)/host
	$(HOST_CC) $(HOST_CFLAGS) -o $@ tests/test_device.c tests/testlib.c $(CORE)

test: $(BUILD)/host/test_codec $(BUILD)/host/test_device
	FP_VECTORS=$(VECTORS) $(BUILD)/host/test_codec
	FP_VECTORS=$(VECTORS) $(BUILD)/host/test_device

# Arduino Mega 2560 bootloader (stk500v2 at 115200 over the USB serial port).
flash: $(BUILD)/firmware.hex
	$(AVRDUDE) -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

$(BUILD) $(BUILD)/host:
	mkdir -p $@

clean:
	rm -rf $(BUILD)
