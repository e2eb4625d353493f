/* fp_hal.h - the small hardware abstraction the portable core needs.
 *
 * The core (fp_codec, fp_device, fp_pwm, fp_debounce) never touches hardware and never
 * reads a clock: device time is passed in as `now_us` arguments, and every frame the
 * device sends goes through the one callback below.  The AVR target (avr/main.c) and the
 * host-native tests (tests/) each provide it.
 */
#ifndef FP_HAL_H
#define FP_HAL_H

#include <stdint.h>

/* Send one whole encoded frame (COBS body + 0x00 delimiter, at most FP_MAX_ENCODED
 * bytes): queue it entirely and return 1, or, if there is no room for all of it, queue
 * nothing and return 0.  It must never wait for room (transmit never blocks the core). */
typedef uint8_t (*fp_send_fn)(void *ctx, const uint8_t *frame, uint8_t len);
/* Free bytes in the transmit buffer now (NULL: unlimited, e.g. host tests). */
typedef uint16_t (*fp_room_fn)(void *ctx);

typedef struct {
    fp_send_fn send;
    fp_room_fn room;
    void *ctx;
} fp_hal_t;

/* Read-only tables live in flash on the AVR. */
#if defined(__AVR__)
#include <avr/pgmspace.h>
#define FP_ROM PROGMEM
#define FP_ROM_U32(p) pgm_read_dword(p)
#else
#define FP_ROM
#define FP_ROM_U32(p) (*(p))
#endif

#endif /* FP_HAL_H */
