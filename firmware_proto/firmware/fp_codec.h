/* fp_codec.h - the fourphase wire codec in C (spec.md sections 2-4), protocol 1.0 and 1.1.
 *
 * frame on the wire = COBS(body) 0x00;
 * body = ver u8 (=1) | type u8 | session u16 | seq u16 | payload | crc32c u32 LE.
 *
 * The streaming decoder is incremental: COBS and CRC-32C advance with every byte pushed
 * (fp_decoder_step, cheap enough for a UART receive interrupt), so that when the
 * delimiter arrives only the checks remain.  Caller-owned buffers only, no heap, no
 * clock.  The same frames as the Python codec, proven by the golden vectors in
 * ../vectors (tests/test_codec.c).
 */
#ifndef FP_CODEC_H
#define FP_CODEC_H

#include <stddef.h>
#include <stdint.h>

#include "fp_hal.h"

#define FP_FRAME_VERSION 1u
#define FP_PROTO_MAJOR 1u
#define FP_PROTO_MINOR 1u                /* the newest minor; 1.0 is spoken too */
#define FP_SCHEMA_HASH_1_0 0xC8B52970UL
#define FP_SCHEMA_HASH_1_1 0xB7242D75UL
#define FP_SCHEMA_HASH FP_SCHEMA_HASH_1_1
#define FP_CRC_RESIDUE 0xB798B438UL      /* CRC register after a body and its own CRC */
#define FP_HEADER_SIZE 6u
#define FP_CRC_SIZE 4u
#define FP_MTU 128u                                    /* largest body */
#define FP_MAX_PAYLOAD (FP_MTU - FP_HEADER_SIZE - FP_CRC_SIZE) /* 118 */
#define FP_MAX_COBS (FP_MTU + 1u)                      /* largest COBS block: 129 */
#define FP_MAX_ENCODED (FP_MAX_COBS + 1u)              /* with the delimiter: 130 */

#define FP_N_VALVES 16u
#define FP_N_ADC 16u
#define FP_N_DI 12u
#define FP_ERROR_TEXT_MAX 64u
#define FP_COMPACT_SIZE 33u              /* STATE_COMPACT payload */
#define FP_CMD_AGE_UNKNOWN 0xFFFFu       /* cmd_age_us saturated */

enum fp_type {
    FP_HELLO = 0x01,
    FP_CONFIG = 0x02,
    FP_ARM = 0x03,
    FP_DISARM = 0x04,
    FP_ESTOP = 0x05,
    FP_CMD = 0x06,
    FP_PING = 0x07,
    FP_GET_COUNTERS = 0x08,
    FP_GET_STATE = 0x09, /* 1.1 */
    FP_CAPS = 0x81,
    FP_ACK = 0x82,
    FP_STATE = 0x83,
    FP_COUNTERS = 0x84,
    FP_PONG = 0x85,
    FP_ERROR = 0x86,
    FP_STATE_COMPACT = 0x87, /* 1.1 */
    FP_COUNTERS_EXT = 0x88   /* 1.1 */
};

enum fp_valve_mode { FP_LOCK = 0, FP_EXTEND = 1, FP_CONTRACT = 2 };

enum fp_dev_state { FP_SAFE = 0, FP_CONFIGURED = 1, FP_ARMED = 2, FP_STALE = 3 };

enum fp_state_flags {
    FP_F_STALE = 0x01,
    FP_F_LATCHED = 0x02,
    FP_F_ESTOP = 0x04,
    FP_F_WATCHDOG = 0x08,
    FP_F_LATE = 0x10,
    FP_F_CMD_APPLIED = 0x20
};

enum fp_error_code {
    FP_E_VERSION_MISMATCH = 1,
    FP_E_SCHEMA_MISMATCH = 2,
    FP_E_NO_SESSION = 3,
    FP_E_BAD_STATE = 4,
    FP_E_BAD_CONFIG = 5,
    FP_E_BAD_LENGTH = 6,
    FP_E_BAD_VALUE = 7
};

/* Result of decoding one block / pushing one byte. */
typedef enum {
    FP_ST_OK = 0,       /* a frame was decoded */
    FP_ST_PENDING,      /* (decoder) no frame completed by this byte */
    FP_ST_COBS,         /* malformed COBS */
    FP_ST_SHORT,        /* body shorter than header + CRC */
    FP_ST_OVERSIZE,     /* body above the MTU, or block above FP_MAX_COBS */
    FP_ST_CRC,          /* CRC mismatch */
    FP_ST_VERSION,      /* ver != 1 */
    FP_ST_TYPE,         /* unknown message type */
    FP_ST_PAYLOAD       /* payload length or field range wrong for its type */
} fp_status_t;

typedef struct {
    uint8_t mode[FP_N_VALVES]; /* enum fp_valve_mode */
    uint8_t duty[FP_N_VALVES]; /* percent 0..100 */
} fp_valves_t;

typedef struct {
    uint8_t proto_major, proto_minor;
    uint16_t session;
    uint32_t schema_hash;
} fp_hello_t;

typedef struct {
    uint8_t proto_major, proto_minor, fw_major, fw_minor, fw_patch, reset_cause;
    uint8_t n_valves, n_adc, n_di, adc_bits;
    uint16_t max_rate_hz, mtu;
    uint32_t schema_hash, boot_count;
} fp_caps_t;

typedef struct {
    uint16_t rate_hz, t1_stale_ms, t2_watchdog_ms, pwm_period_ms;
    uint8_t debounce_ms;
    uint8_t safe_modes[FP_N_VALVES];
} fp_config_t;

typedef struct {
    uint32_t answers;
    fp_valves_t valves;
} fp_cmd_t;

typedef struct {
    uint64_t t_us;
    uint32_t sample_seq;
    uint16_t adc[FP_N_ADC];
    uint16_t di;
    uint16_t cmd_seq;
    uint64_t cmd_t_us;
    fp_valves_t applied;
    uint8_t state, flags;
} fp_state_t;

/* STATE_COMPACT (1.1): a sample with the low bits of t_us and sample_seq, 10-bit A/D,
 * and the applied outputs confirmed by cmd_seq, a source bit and a digest. */
typedef struct {
    uint32_t t_us24; /* low 24 bits of t_us */
    uint8_t seq8;    /* low 8 bits of sample_seq */
    uint16_t adc[FP_N_ADC];
    uint16_t di;
    uint8_t state, flags;
    uint8_t safe_out; /* 1: the outputs driven are the safe outputs, 0: CMD cmd_seq's */
    uint16_t cmd_seq, cmd_age_us, digest;
} fp_compact_t;

typedef struct {
    uint8_t ref_type;
    uint16_t ref_seq;
    uint8_t status;
} fp_ack_t;

#define FP_N_COUNTERS 10u     /* COUNTERS (1.0) */
#define FP_N_COUNTERS_EXT 11u /* COUNTERS_EXT (1.1): and tx_dropped */
typedef struct {
    uint32_t frames_rx, frames_tx, crc_errors, framing_errors, seq_gaps, late_cmds,
        wdt_trips, rx_overflows, rejected_cmds, worst_loop_us, tx_dropped;
} fp_counters_t;

typedef struct {
    uint64_t host_t_us;
} fp_ping_t;

typedef struct {
    uint64_t host_t_us, device_rx_us, device_tx_us;
} fp_pong_t;

typedef struct {
    uint8_t code, ref_type;
    uint8_t text_len;
    char text[FP_ERROR_TEXT_MAX];
} fp_error_t;

typedef union {
    fp_hello_t hello;
    fp_caps_t caps;
    fp_config_t config;
    fp_cmd_t cmd;
    fp_state_t state;
    fp_compact_t compact;
    fp_ack_t ack;
    fp_counters_t counters;
    fp_ping_t ping;
    fp_pong_t pong;
    fp_error_t error;
} fp_msg_t;

typedef struct {
    uint8_t ver, type;
    uint16_t session, seq;
    fp_msg_t msg;
} fp_frame_t;

/* Incremental streaming decoder: the body decoded so far and its running CRC. */
enum { FP_DEC_IDLE = 0, FP_DEC_BODY, FP_DEC_SKIP, FP_DEC_DONE };
typedef struct {
    uint8_t body[FP_MTU]; /* decoded bytes (header, payload, CRC) */
    uint8_t len;          /* bytes in body */
    uint8_t left;         /* data bytes still to come in the current COBS block */
    uint8_t zero;         /* the current block (code < 0xFF) ends with an implied 0x00 */
    uint8_t state;        /* FP_DEC_*: SKIP drops bytes up to the delimiter */
    uint32_t crc;         /* CRC-32C register over body */
} fp_decoder_t;

/* CRC-32C; pass 0 to start, a previous result to continue. */
uint32_t fp_crc32c(const uint8_t *data, size_t n, uint32_t crc);
/* Nothing to do any more (the tables are in flash); kept for callers. */
void fp_crc_init(void);

/* One table step of the CRC-32C register (no initial or final inversion). */
#if defined(__AVR__)
extern const uint8_t fp_crc_planes[4][256] FP_ROM;
static inline __attribute__((always_inline)) uint32_t fp_crc_step(uint32_t c, uint8_t b) {
    uint8_t i = (uint8_t)((uint8_t)c ^ b);
    uint32_t t = ((uint32_t)pgm_read_byte(&fp_crc_planes[3][i]) << 24) |
                 ((uint32_t)pgm_read_byte(&fp_crc_planes[2][i]) << 16) |
                 ((uint32_t)pgm_read_byte(&fp_crc_planes[1][i]) << 8) |
                 pgm_read_byte(&fp_crc_planes[0][i]);
    return t ^ (c >> 8);
}
#else
extern const uint32_t fp_crc_table[256] FP_ROM;
static inline __attribute__((always_inline)) uint32_t fp_crc_step(uint32_t c, uint8_t b) {
    return FP_ROM_U32(&fp_crc_table[(uint8_t)(c ^ b)]) ^ (c >> 8);
}
#endif

/* COBS-encode n bytes into out (room for n + n/254 + 1); returns the encoded length. */
size_t fp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
/* Decode a COBS block (without its delimiter) into out (capacity cap); returns the
 * decoded length, or -1 if malformed or larger than cap. */
int fp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Payload length of a fixed-size type (ERROR: its minimum, 2), or -1 if unknown. */
int fp_payload_size(uint8_t type);
/* Pack msg's payload for type into out (room for FP_MAX_PAYLOAD); returns its length,
 * or -1 for an unknown type. Field values are trusted. */
int fp_payload_pack(uint8_t type, const fp_msg_t *msg, uint8_t *out);
/* Unpack and range-check a payload: FP_ST_OK, FP_ST_TYPE or FP_ST_PAYLOAD. */
fp_status_t fp_payload_unpack(uint8_t type, const uint8_t *p, size_t n, fp_msg_t *msg);

/* The body of a frame without its CRC (header and payload) into body (room for FP_MTU);
 * returns its length, or 0 for an unknown type. */
uint8_t fp_encode_body(uint8_t type, uint16_t session, uint16_t seq, const fp_msg_t *msg,
                       uint8_t *body);

/* Encode a whole frame (delimiter included) into out (room for FP_MAX_ENCODED);
 * returns its length, or 0 for an unknown type. */
uint8_t fp_encode(uint8_t type, uint16_t session, uint16_t seq, const fp_msg_t *msg,
                  uint8_t *out);

/* Decode one COBS block (without its delimiter), checks in spec order (all at once: the
 * reference the incremental decoder is fuzzed against). */
fp_status_t fp_decode_block(const uint8_t *block, size_t n, fp_frame_t *out);
/* The checks after the CRC: ver, type, payload (a body whose CRC was checked). */
fp_status_t fp_decode_body(const uint8_t *body, uint8_t len, fp_frame_t *out);

void fp_decoder_init(fp_decoder_t *d);

/* Push one received byte, advancing COBS and the CRC: FP_ST_PENDING while a frame is
 * incomplete (and for idle delimiters); at the delimiter FP_ST_OK if d->body holds
 * d->len bytes (10..128) whose CRC is good, else the reason the frame was dropped
 * (COBS, SHORT, CRC).  A body growing past the MTU is reported once as FP_ST_OVERSIZE and
 * the rest of it, up to the delimiter, discarded.  The body stays valid until the next
 * byte is pushed.  Small and inline: meant for a receive interrupt. */
static inline __attribute__((always_inline)) fp_status_t fp_decoder_step(fp_decoder_t *d,
                                                                         uint8_t b) {
    uint8_t st = d->state;
    if (st == FP_DEC_DONE) { /* the previous push ended a frame: start a new one */
        d->len = 0;
        d->left = 0;
        d->zero = 0;
        d->crc = 0xFFFFFFFFUL;
        d->state = st = FP_DEC_IDLE;
    }
    if (b == 0) {
        if (st == FP_DEC_IDLE) {
            return FP_ST_PENDING; /* idle fill */
        }
        d->state = FP_DEC_DONE;
        if (st == FP_DEC_SKIP) {
            return FP_ST_PENDING; /* the oversize frame was reported already */
        }
        if (d->left) {
            return FP_ST_COBS; /* the last block was cut short */
        }
        if (d->len < FP_HEADER_SIZE + FP_CRC_SIZE) {
            return FP_ST_SHORT;
        }
        return d->crc == FP_CRC_RESIDUE ? FP_ST_OK : FP_ST_CRC;
    }
    if (st == FP_DEC_SKIP) {
        return FP_ST_PENDING;
    }
    if (d->left == 0) { /* a code byte: the previous block's implied zero is data now */
        uint8_t z = d->zero;
        d->left = (uint8_t)(b - 1u);
        d->zero = b != 0xFFu;
        d->state = FP_DEC_BODY;
        if (!z) {
            return FP_ST_PENDING;
        }
        b = 0;
    } else {
        d->left--;
    }
    if (d->len >= FP_MTU) {
        d->state = FP_DEC_SKIP;
        return FP_ST_OVERSIZE;
    }
    d->body[d->len++] = b;
    d->crc = fp_crc_step(d->crc, b);
    return FP_ST_PENDING;
}

/* fp_decoder_step, and for a good frame fp_decode_body into *out: FP_ST_OK with *out
 * filled, FP_ST_PENDING, or the reason the frame was dropped. */
fp_status_t fp_decoder_push(fp_decoder_t *d, uint8_t byte, fp_frame_t *out);

/* STATE_COMPACT's digest: the low 16 bits of the CRC-32C of the packed valve block. */
uint16_t fp_valve_digest(const fp_valves_t *v);
/* The body (no CRC) of the STATE_COMPACT frame of a full sample, packed straight from it
 * (what fp_compact_of + fp_encode_body give, without the copy); returns its length. */
uint8_t fp_encode_compact_body(const fp_state_t *s, uint8_t safe_out, uint16_t digest,
                               uint16_t session, uint16_t seq, uint8_t *body);

/* The compact form of a full sample (safe_out: the outputs are the safe outputs). */
void fp_compact_of(const fp_state_t *s, uint8_t safe_out, uint16_t digest, fp_compact_t *c);

/* RFC 1982 on u16: is a newer than b? */
static inline int fp_seq_newer(uint16_t a, uint16_t b) {
    uint16_t d = (uint16_t)(a - b);
    return d != 0 && d < 0x8000u;
}

#endif /* FP_CODEC_H */
