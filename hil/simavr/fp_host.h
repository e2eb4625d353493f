/* fp_host.h - a scripted host inside the harness (--host SPEC), in simulated time only.
 *
 * It opens a session (HELLO of protocol 1.minor, CONFIG, ARM), then either answers every
 * STATE a fixed simulated delay after its last byte (answer_us), or sends commands on its
 * own schedule (cmd_every_us, with +-25 % jitter), and sends a PING every ping_ms.  The
 * commands alternate between every channel EXTEND 100 % and every channel CONTRACT 100 %,
 * so that each moves every coil pin at once (the timing records the first pin moving).
 * No pty and no wall clock: the measurement is the same on any machine, every run.
 *
 * SPEC: key=value pairs separated by commas: minor (1), session (9), rate (200; 0: the
 * CAPS max_rate_hz), t1 (20),
 * t2 (100) (ms), answer_us (300; -1: do not answer), cmd_every_us (0: none), ping_ms (0:
 * none), warmup_ms (100), seconds (2).  Everything in AVR time.
 */
#ifndef FP_HOST_H
#define FP_HOST_H

#include <stdint.h>
#include <stdio.h>

/* Parse SPEC; returns 0, or -1 with a message on stderr. */
int host_init(const char *spec, uint64_t cycles_per_us);

/* The device sent a byte whose last bit leaves the line at cycle `end`. */
void host_device_byte(uint8_t b, uint64_t end);

/* The next cycle at which the host has bytes to send (UINT64_MAX: none scheduled). */
uint64_t host_next_due(void);

/* The bytes due at `cycle` (at most cap; returns how many). */
int host_take(uint64_t cycle, uint8_t *out, int cap);

/* 1 once the script ran its course (`seconds` of streaming after the warm-up). */
int host_done(uint64_t cycle);

/* One summary line: what the host saw while measuring. */
void host_report(FILE *f);

#endif /* FP_HOST_H */
