/* fp_device.h - the device side of the contract (spec.md sections 5-6), sans-I/O.
 *
 * State machine (SAFE / CONFIGURED / ARMED / STALE, latched SAFE, ESTOP), the T1/T2
 * command watchdog, sampling schedule (full STATE or STATE_COMPACT), the link budget and
 * counters, in protocol 1.0 and 1.1 sessions.  It never reads a clock or touches a pin:
 * the shell passes device time into every call, feeds received bytes (or whole frames it
 * decoded as they arrived), supplies the A/D and debounced inputs at sampling time, and
 * drives the coils from `outputs` (rebuilding its PWM plan whenever `outputs_gen`
 * changes).  A STATE for which the transmit buffer has no room is dropped and counted.
 */
#ifndef FP_DEVICE_H
#define FP_DEVICE_H

#include <stdint.h>

#include "fp_codec.h"
#include "fp_hal.h"

#define FP_FW_MAJOR 0u
#define FP_FW_MINOR 2u
#define FP_FW_PATCH 0u

/* Link budget (spec.md 6): the sample stream may use this share of each direction. */
#define FP_LINK_SHARE_PCT 90u
#define FP_FULL_EVERY 256u         /* 1.1: samples with sample_seq % 256 == 0 go full */
#define FP_COMPACT_MIN_RATE_HZ 16u /* 1.1: below this rate every sample goes full */
#define FP_STATE_FRAME_BYTES 90u
#define FP_COMPACT_FRAME_BYTES 45u
#define FP_CMD_FRAME_BYTES 37u     /* with the host's leading delimiter */
/* A STATE is queued only if this much room stays free after it for replies. */
#define FP_TX_RESERVE (2u * FP_MAX_ENCODED)

typedef struct {
    fp_hal_t hal;
    fp_decoder_t decoder;
    fp_frame_t frame; /* scratch for the frame being decoded */

    uint8_t state;    /* enum fp_dev_state */
    uint16_t session; /* 0 = none */
    uint8_t minor;    /* protocol minor of the session */
    uint8_t latched, flag_estop, flag_wdt;
    fp_config_t config;
    uint32_t period_us, t1_us, t2_us; /* derived from config */
    fp_valves_t outputs;  /* what the coils are driven to now */
    uint16_t outputs_gen; /* +1 whenever outputs or the PWM period change */
    uint8_t outputs_from_cmd; /* outputs are a CMD's (0: the safe outputs) */
    uint8_t want_full;        /* 1.1: send the next sample as a full STATE */
    uint16_t digest, digest_gen; /* fp_valve_digest(&outputs), valid at outputs_gen */
    uint8_t sampled_digest;      /* digest was computed at least once */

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
    uint16_t max_rate_hz[2]; /* CAPS max_rate_hz of a 1.0 and of a 1.1 session */
    fp_counters_t counters;
} fp_device_t;

/* The highest rate a line of bits_per_s carries in a 1.minor session (spec.md 6), never
 * above scan_max_hz (the device's own limit, its A/D scan); bits_per_s 0: no line limit. */
uint16_t fp_link_max_rate(uint32_t bits_per_s, uint8_t minor, uint16_t scan_max_hz);

/* Boot: SAFE, no session, safe outputs, not streaming.  scan_max_hz and bits_per_s give
 * the rate limits (fp_link_max_rate). */
void fp_device_init(fp_device_t *dev, const fp_hal_t *hal, uint32_t boot_count,
                    uint8_t reset_cause, uint16_t scan_max_hz, uint32_t bits_per_s);

/* One byte from the host, received at device time now_us (replies are sent at once). */
void fp_device_rx_byte(fp_device_t *dev, uint8_t byte, uint64_t now_us);
void fp_device_rx(fp_device_t *dev, const uint8_t *data, uint16_t n, uint64_t now_us);

/* A frame the shell decoded itself as its bytes arrived (fp_decoder_step, e.g. in the
 * receive interrupt): status is what the delimiter gave (FP_ST_OK: body holds len bytes
 * with a good CRC), handled at device time now_us.  fp_device_rx_byte ends here too. */
void fp_device_rx_frame(fp_device_t *dev, fp_status_t status, const uint8_t *body,
                        uint8_t len, uint64_t now_us);

/* Is this frame (a body with a good CRC) a CMD that fp_device_rx_frame will apply at
 * device time now_us, provided its valve block is valid (no mode 3, no duty above 100)?
 * It takes the low 32 bits of now_us only (T2 is at most 65.5 s: the age fits), which a
 * shell can read in an interrupt without the 64-bit clock.
 * Returns that raw valve block (modes u32 LE, duty u8[16]) or NULL.  A shell may drive
 * its pins from it at once (fp_pwm_mask_block checks the block), before handing the frame
 * to fp_device_rx_frame at the same now_us, which applies it for good (state, cmd_seq,
 * cmd_t_us, watchdog) - provided nothing else reached the core in between.  Read-only:
 * it decides as the watchdog would at now_us (valid while the last valid CMD is younger
 * than T2), so an interrupt may call it while the main loop is outside the core. */
const uint8_t *fp_device_cmd_block(const fp_device_t *dev, const uint8_t *body, uint8_t len,
                                   uint32_t now_us_lo);

/* Let time pass: the T1/T2 watchdog. Call at least once per millisecond. */
void fp_device_poll(fp_device_t *dev, uint64_t now_us);

/* Is a sample due at now_us? */
int fp_device_sample_due(const fp_device_t *dev, uint64_t now_us);

/* Take the due sample (A/D counts and debounced inputs read now) and send STATE (or
 * STATE_COMPACT) through hal.send. */
void fp_device_sample(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                      uint16_t di);

/* A sample as taken, for a shell that builds and encodes its frame itself a step at a
 * time (so that no step keeps a command waiting): fp_device_sample_take is quick (a copy
 * of what the sample reports), fp_sample_body then packs the frame body. */
typedef struct {
    fp_msg_t msg;     /* msg.state: what the sample reports */
    uint8_t type;     /* FP_STATE, FP_STATE_COMPACT, or 0: dropped (no room to send it) */
    uint8_t safe_out; /* STATE_COMPACT: the outputs are the safe outputs */
    uint16_t session, seq;
    uint16_t outputs_gen; /* of s.applied: a digest made for the same generation holds */
} fp_sample_t;

/* Take the due sample into *out and return its type (0: dropped and counted, for lack of
 * room in the transmit buffer).  The shell then packs (fp_sample_body), appends the
 * CRC-32C, COBS-encodes and queues that frame before it sends anything else: hal.room had
 * room for it and FP_TX_RESERVE more. */
uint8_t fp_device_sample_take(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                              uint16_t di, fp_sample_t *out);

/* The frame body (header and payload, no CRC) of a sample taken; digest is
 * fp_valve_digest(&smp->msg.state.applied) (used by STATE_COMPACT).  Returns its length. */
uint8_t fp_sample_body(const fp_sample_t *smp, uint16_t digest, uint8_t *body);

/* The defaults a HELLO restores (spec.md section 4, CONFIG). */
void fp_config_defaults(fp_config_t *cfg);

/* NULL if cfg is valid, else a text naming the field and its limit (written into buf). */
const char *fp_config_check(const fp_config_t *cfg, uint16_t max_rate_hz, char *buf,
                            uint8_t cap);

#endif /* FP_DEVICE_H */
