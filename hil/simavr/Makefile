# The fourphase simavr board harness (C, against libsimavr).
#   make          build/fp_simavr
#   make clean
BUILD  ?= build
CC     ?= cc
CFLAGS ?= -O2 -g
WARN   := -Wall -Wextra -Werror -std=gnu11
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) \
                 -lsimavrparts -lelf -lpthread -lutil

# the firmware's codec, to find the command frames and replies on the UART (--timing)
FW     := ../../firmware_proto/firmware
FW_SRC := $(FW)/fp_codec.c
FW_HDR := $(FW)/fp_codec.h $(FW)/fp_hal.h

.PHONY: all clean
all: $(BUILD)/fp_simavr

$(BUILD)/fp_simavr: fp_simavr.c fp_host.c fp_host.h $(FW_SRC) $(FW_HDR) Makefile | $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -I$(FW) $(SIMAVR_CFLAGS) -o $@ fp_simavr.c fp_host.c $(FW_SRC) \
	    $(SIMAVR_LIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
