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

.PHONY: all clean
all: $(BUILD)/fp_simavr

$(BUILD)/fp_simavr: fp_simavr.c Makefile | $(BUILD)
	$(CC) $(CFLAGS) $(WARN) $(SIMAVR_CFLAGS) -o $@ fp_simavr.c $(SIMAVR_LIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
