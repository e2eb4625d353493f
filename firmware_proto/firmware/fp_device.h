/* fp_device.h - the device side of the contract (spec.md sections 5-6), sans-I/O.
 *
 * State machine (SAFE / CONFIGURED / ARMED / STALE, latched SAFE, ESTOP), the T1/T2
 * command watchdog, sampling schedule and counters.  It never reads a clock or touches a
 * pin: the shell passes device time into every call, feeds received bytes, supplies the
 * A/D and debounced inputs at sampling time, and drives the coils from `outputs`
 * (rebuilding its PWM plan whenever `outputs_gen` changes).
 */
#ifndef FP_DEVICE_H
#define FP_DEVICE_H

#include <stdint.h>

#include "fp_codec.h"
#include "fp_hal.h"

#define FP_FW_MAJOR 0u
#define FP_FW_MINOR 1u
#define FP_FW_PATCH 0u

typedef struct {
    fp_hal_t hal;
    fp_decoder_t decoder;
    fp_frame_t frame; /* scratch for the frame being decoded */

    uint8_t state;    /* enum fp_dev_state */
    uint16_t session; /* 0 = none */
    uint8_t latched, flag_estop, flag_wdt;
    fp_config_t config;
    uint32_t period_us, t1_us, t2_us; /* derived from config */
    fp_valves_t outputs;  /* what the coils are driven to now */
    uint16_t outputs_gen; /* +1 whenever outputs or the PWM period change */

    uint16_t tx_seq;
    uint32_t sample_seq;
    uint64_t next_sample_us;
    uint8_t have_last_cmd;
    uint16_t last_cmd_seq;
    uint64_t last_valid_us;
    uint16_t cmd_seq;
    uint64_t cmd_t_us;
    uint8_t cmd_since_sample, applied_since_state, sampled_once;

    uint8_t have_last_rx; /* header of the last good frame, for seq_gaps */
    uint16_t last_rx_session, last_rx_seq;

    uint32_t boot_count;
    uint8_t reset_cause;
    uint16_t max_rate_hz;
    fp_counters_t counters;
} fp_device_t;

/* Boot: SAFE, no session, safe outputs, not streaming. */
void fp_device_init(fp_device_t *dev, const fp_hal_t *hal, uint32_t boot_count,
                    uint8_t reset_cause, uint16_t max_rate_hz);

/* One byte from the host, received at device time now_us (replies are sent at once). */
void fp_device_rx_byte(fp_device_t *dev, uint8_t byte, uint64_t now_us);
void fp_device_rx(fp_device_t *dev, const uint8_t *data, uint16_t n, uint64_t now_us);

/* The common case of a byte inside a frame, inline (one store); returns 0 if the byte
 * needs fp_device_rx_byte (a delimiter, or a block grown too long). */
static inline uint8_t fp_device_rx_fast(fp_device_t *dev, uint8_t byte) {
    fp_decoder_t *d = &dev->decoder;
    if (byte != 0 && !d->overflow && d->len < FP_MAX_COBS) {
        d->buf[d->len++] = byte;
        return 1;
    }
    return 0;
}

/* Let time pass: the T1/T2 watchdog. Call at least once per millisecond. */
void fp_device_poll(fp_device_t *dev, uint64_t now_us);

/* Is a sample due at now_us? */
int fp_device_sample_due(const fp_device_t *dev, uint64_t now_us);

/* Take the due sample (A/D counts and debounced inputs read now) and send STATE. */
void fp_device_sample(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                      uint16_t di);

/* The defaults a HELLO restores (spec.md section 4, CONFIG). */
void fp_config_defaults(fp_config_t *cfg);

/* NULL if cfg is valid, else a static text naming the field (written into buf). */
const char *fp_config_check(const fp_config_t *cfg, uint16_t max_rate_hz, char *buf,
                            uint8_t cap);

#endif /* FP_DEVICE_H */
