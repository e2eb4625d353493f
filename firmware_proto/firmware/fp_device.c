/* fp_device.c - device state machine, watchdog, sampling schedule, link budget, counters. */
#include "fp_device.h"

#include <string.h>

/* ------------------------------------------------------------------ small text builder */
typedef struct {
    char *p;
    uint8_t n, cap;
} text_t;

static void t_str(text_t *t, const char *s) {
    while (*s && t->n < t->cap) {
        t->p[t->n++] = *s++;
    }
}

static void t_dec(text_t *t, uint32_t v) {
    char tmp[10];
    uint8_t k = 0;
    do {
        tmp[k++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (k && t->n < t->cap) {
        t->p[t->n++] = tmp[--k];
    }
}

static void t_hex32(text_t *t, uint32_t v) {
    static const char digits[] = "0123456789ABCDEF";
    t_str(t, "0x");
    for (int8_t s = 28; s >= 0; s -= 4) {
        if (t->n < t->cap) {
            t->p[t->n++] = digits[(v >> s) & 0xFu];
        }
    }
}

/* ------------------------------------------------------------------ config */
void fp_config_defaults(fp_config_t *cfg) {
    cfg->rate_hz = 200;
    cfg->t1_stale_ms = 20;
    cfg->t2_watchdog_ms = 100;
    cfg->pwm_period_ms = 20;
    cfg->debounce_ms = 5;
    memset(cfg->safe_modes, FP_LOCK, sizeof cfg->safe_modes);
}

const char *fp_config_check(const fp_config_t *cfg, uint16_t max_rate_hz, char *buf,
                            uint8_t cap) {
    text_t t = {buf, 0, (uint8_t)(cap - 1u)};
    if (cfg->rate_hz < 1 || cfg->rate_hz > max_rate_hz) {
        t_str(&t, "rate_hz ");
        t_dec(&t, cfg->rate_hz);
        t_str(&t, " outside 1..");
        t_dec(&t, max_rate_hz);
        t_str(&t, " (CAPS max_rate_hz)");
    } else if (cfg->t1_stale_ms < 1) {
        t_str(&t, "t1_stale_ms must be >= 1");
    } else if (!(cfg->t1_stale_ms < cfg->t2_watchdog_ms && cfg->t2_watchdog_ms <= 10000u)) {
        t_str(&t, "t2_watchdog_ms ");
        t_dec(&t, cfg->t2_watchdog_ms);
        t_str(&t, " must be in t1+1..10000");
    } else if (cfg->pwm_period_ms < 1 || cfg->pwm_period_ms > 1000u) {
        t_str(&t, "pwm_period_ms ");
        t_dec(&t, cfg->pwm_period_ms);
        t_str(&t, " outside 1..1000");
    } else if (cfg->debounce_ms > 50u) {
        t_str(&t, "debounce_ms ");
        t_dec(&t, cfg->debounce_ms);
        t_str(&t, " outside 0..50");
    } else {
        return 0;
    }
    buf[t.n] = 0;
    return buf;
}

uint16_t fp_link_max_rate(uint32_t bits_per_s, uint8_t minor, uint16_t scan_max_hz) {
    if (bits_per_s == 0) {
        return scan_max_hz;
    }
    uint32_t per256 = minor >= 1 ? (FP_FULL_EVERY - 1u) * FP_COMPACT_FRAME_BYTES + FP_STATE_FRAME_BYTES
                                 : FP_FULL_EVERY * FP_STATE_FRAME_BYTES;
    uint64_t state = (uint64_t)FP_LINK_SHARE_PCT * bits_per_s * 256u / (1000u * (uint64_t)per256);
    uint64_t cmd = (uint64_t)FP_LINK_SHARE_PCT * bits_per_s / (1000u * FP_CMD_FRAME_BYTES);
    uint64_t r = scan_max_hz;
    if (state < r) {
        r = state;
    }
    if (cmd < r) {
        r = cmd;
    }
    return (uint16_t)r;
}

static void inc(uint32_t *c) {
    if (*c != 0xFFFFFFFFUL) {
        (*c)++;
    }
}

/* ------------------------------------------------------------------ sending */
static uint8_t send(fp_device_t *dev, uint8_t type, const fp_msg_t *msg) {
    uint8_t out[FP_MAX_ENCODED];
    uint8_t n = fp_encode(type, dev->session, dev->tx_seq, msg, out);
    dev->tx_seq++;
    if (!dev->hal.send(dev->hal.ctx, out, n)) {
        inc(&dev->counters.tx_dropped); /* no room: never wait for it */
        return 0;
    }
    inc(&dev->counters.frames_tx);
    return 1;
}

static void send_ack(fp_device_t *dev, uint8_t ref_type, uint16_t ref_seq) {
    fp_msg_t m;
    m.ack.ref_type = ref_type;
    m.ack.ref_seq = ref_seq;
    m.ack.status = 0;
    send(dev, FP_ACK, &m);
}

static void send_error(fp_device_t *dev, uint8_t code, uint8_t ref_type, const char *text,
                       uint8_t len) {
    fp_msg_t m;
    m.error.code = code;
    m.error.ref_type = ref_type;
    m.error.text_len = len > FP_ERROR_TEXT_MAX ? FP_ERROR_TEXT_MAX : len;
    memcpy(m.error.text, text, m.error.text_len);
    send(dev, FP_ERROR, &m);
}

static void send_error_str(fp_device_t *dev, uint8_t code, uint8_t ref_type, const char *s) {
    send_error(dev, code, ref_type, s, (uint8_t)strlen(s));
}

/* ------------------------------------------------------------------ outputs */
static void safe_outputs(fp_device_t *dev) {
    for (uint8_t i = 0; i < FP_N_VALVES; i++) {
        uint8_t m = dev->config.safe_modes[i];
        dev->outputs.mode[i] = m;
        dev->outputs.duty[i] = m == FP_LOCK ? 0 : 100;
    }
    dev->outputs_from_cmd = 0;
    dev->outputs_gen++;
}

static void go_safe(fp_device_t *dev, uint8_t latched) {
    safe_outputs(dev);
    dev->state = (latched || dev->session == 0) ? FP_SAFE : FP_CONFIGURED;
    dev->latched = latched;
}

/* Install a (validated) configuration and derive its times. */
static void set_config(fp_device_t *dev, const fp_config_t *cfg) {
    dev->config = *cfg;
    dev->period_us = 1000000UL / cfg->rate_hz;
    dev->t1_us = (uint32_t)cfg->t1_stale_ms * 1000UL;
    dev->t2_us = (uint32_t)cfg->t2_watchdog_ms * 1000UL;
}

static void set_default_config(fp_device_t *dev) {
    fp_config_t cfg;
    fp_config_defaults(&cfg);
    set_config(dev, &cfg);
}

void fp_device_init(fp_device_t *dev, const fp_hal_t *hal, uint32_t boot_count,
                    uint8_t reset_cause, uint16_t scan_max_hz, uint32_t bits_per_s) {
    memset(dev, 0, sizeof *dev);
    dev->hal = *hal;
    fp_decoder_init(&dev->decoder);
    dev->boot_count = boot_count;
    dev->reset_cause = reset_cause;
    dev->max_rate_hz[0] = fp_link_max_rate(bits_per_s, 0, scan_max_hz);
    dev->max_rate_hz[1] = fp_link_max_rate(bits_per_s, 1, scan_max_hz);
    dev->state = FP_SAFE;
    set_default_config(dev);
    safe_outputs(dev);
}

/* ------------------------------------------------------------------ handlers */
static void on_hello(fp_device_t *dev, const fp_frame_t *f, uint64_t now) {
    const fp_hello_t *h = &f->msg.hello;
    char buf[FP_ERROR_TEXT_MAX];
    text_t t = {buf, 0, sizeof buf};
    uint8_t code = 0;
    static const char speaks[] = " not supported; device speaks 1.0 and 1.1";
    uint32_t want = h->proto_minor == 0 ? FP_SCHEMA_HASH_1_0 : FP_SCHEMA_HASH_1_1;
    safe_outputs(dev);
    if (h->proto_major != FP_PROTO_MAJOR) {
        code = FP_E_VERSION_MISMATCH;
        t_str(&t, "protocol major ");
        t_dec(&t, h->proto_major);
        t_str(&t, speaks);
    } else if (h->proto_minor > FP_PROTO_MINOR) {
        code = FP_E_VERSION_MISMATCH;
        t_str(&t, "protocol 1.");
        t_dec(&t, h->proto_minor);
        t_str(&t, speaks);
    } else if (h->schema_hash != want) {
        code = FP_E_SCHEMA_MISMATCH;
        t_str(&t, "schema ");
        t_hex32(&t, h->schema_hash);
        t_str(&t, " differs from device 1.");
        t_dec(&t, h->proto_minor);
        t_str(&t, " ");
        t_hex32(&t, want);
    } else if (h->session == 0 || f->session != h->session) {
        code = FP_E_BAD_VALUE;
        t_str(&t, "requested session must be 1..65535 (header too)");
    }
    if (code) {
        dev->session = 0;
        dev->state = FP_SAFE;
        dev->latched = 0;
        send_error(dev, code, FP_HELLO, buf, t.n);
        return;
    }
    dev->session = h->session;
    dev->minor = h->proto_minor;
    dev->want_full = 0;
    set_default_config(dev);
    safe_outputs(dev);
    dev->state = FP_CONFIGURED;
    dev->latched = dev->flag_estop = dev->flag_wdt = 0;
    dev->sample_seq = 0;
    dev->sampled_once = 0;
    dev->next_sample_us = now + dev->period_us;
    dev->have_last_cmd = 0;
    dev->cmd_seq = 0;
    dev->cmd_t_us = 0;
    dev->have_last_rx = 0;
    fp_msg_t m;
    fp_caps_t *c = &m.caps;
    c->proto_major = FP_PROTO_MAJOR;
    c->proto_minor = dev->minor;
    c->fw_major = FP_FW_MAJOR;
    c->fw_minor = FP_FW_MINOR;
    c->fw_patch = FP_FW_PATCH;
    c->reset_cause = dev->reset_cause;
    c->n_valves = FP_N_VALVES;
    c->n_adc = FP_N_ADC;
    c->n_di = FP_N_DI;
    c->adc_bits = 10;
    c->max_rate_hz = dev->max_rate_hz[dev->minor];
    c->mtu = FP_MTU;
    c->schema_hash = want;
    c->boot_count = dev->boot_count;
    send(dev, FP_CAPS, &m);
}

static void on_config(fp_device_t *dev, const fp_frame_t *f) {
    if (dev->state != FP_CONFIGURED && dev->state != FP_SAFE) {
        static const char *const names[] = {"SAFE", "CONFIGURED", "ARMED", "STALE"};
        char buf[FP_ERROR_TEXT_MAX];
        text_t t = {buf, 0, sizeof buf};
        t_str(&t, "CONFIG refused in ");
        t_str(&t, names[dev->state & 3u]);
        t_str(&t, ": DISARM first");
        send_error(dev, FP_E_BAD_STATE, FP_CONFIG, buf, t.n);
        return;
    }
    char buf[FP_ERROR_TEXT_MAX];
    const char *problem =
        fp_config_check(&f->msg.config, dev->max_rate_hz[dev->minor], buf, sizeof buf);
    if (problem) {
        send_error_str(dev, FP_E_BAD_CONFIG, FP_CONFIG, problem);
        return;
    }
    set_config(dev, &f->msg.config);
    safe_outputs(dev);
    dev->want_full = 1; /* 1.1: the first sample after a CONFIG goes in full */
    send_ack(dev, FP_CONFIG, f->seq);
}

/* The one rule for a CMD of the current session (spec.md 5: valid CMD). */
static uint8_t cmd_valid(const fp_device_t *dev, uint16_t seq) {
    return (dev->state == FP_ARMED || dev->state == FP_STALE) &&
           (!dev->have_last_cmd || fp_seq_newer(seq, dev->last_cmd_seq));
}

const uint8_t *fp_device_cmd_block(const fp_device_t *dev, const uint8_t *body, uint8_t len,
                                   uint32_t now_us_lo) {
    if (len != FP_HEADER_SIZE + 24u + FP_CRC_SIZE || body[0] != FP_FRAME_VERSION ||
        body[1] != FP_CMD) {
        return 0;
    }
    uint16_t session = (uint16_t)(body[2] | ((uint16_t)body[3] << 8));
    uint16_t seq = (uint16_t)(body[4] | ((uint16_t)body[5] << 8));
    /* what fp_device_poll(now_us) then cmd_valid would say: ARMED or STALE survive the
     * watchdog while the last valid CMD is younger than T2 (T1 < T2 only makes STALE) */
    uint32_t age = now_us_lo - (uint32_t)dev->last_valid_us;
    if (dev->session == 0 || session != dev->session || age >= dev->t2_us ||
        !cmd_valid(dev, seq)) {
        return 0;
    }
    return body + FP_HEADER_SIZE + 4u; /* after `answers` */
}

static void on_cmd(fp_device_t *dev, const fp_frame_t *f, uint64_t now) {
    if (!cmd_valid(dev, f->seq)) {
        inc(&dev->counters.rejected_cmds);
        return;
    }
    dev->have_last_cmd = 1;
    dev->last_cmd_seq = f->seq;
    if (memcmp(&dev->outputs, &f->msg.cmd.valves, sizeof dev->outputs) != 0) {
        dev->outputs = f->msg.cmd.valves;
        dev->outputs_gen++; /* the shell re-plans its PWM only on a change */
    }
    dev->outputs_from_cmd = 1;
    dev->cmd_seq = f->seq;
    dev->cmd_t_us = now;
    dev->last_valid_us = now;
    dev->cmd_since_sample = 1;
    dev->applied_since_state = 1;
    dev->state = FP_ARMED;
}

static void handle(fp_device_t *dev, const fp_frame_t *f, uint64_t now) {
    uint8_t type = f->type;
    if (type >= 0x80) {
        inc(&dev->counters.framing_errors); /* a device-to-host type sent to the device */
        return;
    }
    if (type == FP_HELLO) {
        on_hello(dev, f, now);
        return;
    }
    if (type == FP_PING) {
        fp_msg_t m;
        m.pong.host_t_us = f->msg.ping.host_t_us;
        m.pong.device_rx_us = now;
        m.pong.device_tx_us = now;
        send(dev, FP_PONG, &m);
        return;
    }
    if (type == FP_ESTOP) {
        dev->flag_estop = 1;
        go_safe(dev, 1);
        send_ack(dev, FP_ESTOP, f->seq);
        return;
    }
    if (dev->session == 0) {
        if (type == FP_CMD) {
            inc(&dev->counters.rejected_cmds);
        }
        send_error_str(dev, FP_E_NO_SESSION, type, "no session: send HELLO first");
        return;
    }
    if (f->session != dev->session) {
        if (type == FP_CMD) {
            inc(&dev->counters.rejected_cmds);
        }
        return;
    }
    switch (type) {
    case FP_CMD:
        on_cmd(dev, f, now);
        break;
    case FP_CONFIG:
        on_config(dev, f);
        break;
    case FP_ARM:
        if (dev->state == FP_CONFIGURED || dev->state == FP_SAFE) {
            dev->state = FP_ARMED;
            dev->latched = dev->flag_estop = dev->flag_wdt = 0;
            dev->last_valid_us = now;
            dev->have_last_cmd = 0;
            dev->cmd_since_sample = 1; /* the first sample after ARM is not late */
        }
        send_ack(dev, FP_ARM, f->seq);
        break;
    case FP_DISARM:
        /* latched SAFE is left only by ARM or a HELLO: there DISARM changes nothing, so
         * LATCHED and ESTOP/WATCHDOG stay visible (spec.md 5) */
        if (dev->state != FP_SAFE) {
            go_safe(dev, 0);
            dev->state = FP_CONFIGURED;
        }
        send_ack(dev, FP_DISARM, f->seq);
        break;
    case FP_GET_COUNTERS: {
        fp_msg_t m;
        m.counters = dev->counters;
        send(dev, dev->minor >= 1 ? FP_COUNTERS_EXT : FP_COUNTERS, &m);
        break;
    }
    case FP_GET_STATE:
        if (dev->minor >= 1) {
            dev->want_full = 1;
        } else {
            inc(&dev->counters.framing_errors); /* not a 1.0 message: dropped as 1.0 would */
        }
        break;
    default:
        break;
    }
}

void fp_device_rx_byte(fp_device_t *dev, uint8_t byte, uint64_t now_us) {
    fp_status_t st = fp_decoder_step(&dev->decoder, byte);
    if (st != FP_ST_PENDING) {
        fp_device_rx_frame(dev, st, dev->decoder.body, dev->decoder.len, now_us);
    }
}

void fp_device_rx_frame(fp_device_t *dev, fp_status_t st, const uint8_t *body, uint8_t len,
                        uint64_t now_us) {
    if (st == FP_ST_OK) {
        st = fp_decode_body(body, len, &dev->frame);
    }
    if (st == FP_ST_PENDING) {
        return;
    }
    if (st == FP_ST_CRC) {
        inc(&dev->counters.crc_errors);
        return;
    }
    if (st != FP_ST_OK) {
        inc(&dev->counters.framing_errors);
        return;
    }
    const fp_frame_t *f = &dev->frame;
    if (dev->have_last_rx && dev->last_rx_session == f->session) {
        uint16_t gap = (uint16_t)(f->seq - dev->last_rx_seq - 1u);
        if (gap > 0 && gap < 0x8000u) {
            uint32_t s = dev->counters.seq_gaps + gap;
            dev->counters.seq_gaps = s < dev->counters.seq_gaps ? 0xFFFFFFFFUL : s;
        }
    }
    dev->have_last_rx = 1;
    dev->last_rx_session = f->session;
    dev->last_rx_seq = f->seq;
    inc(&dev->counters.frames_rx);
    fp_device_poll(dev, now_us);
    handle(dev, f, now_us);
}

void fp_device_rx(fp_device_t *dev, const uint8_t *data, uint16_t n, uint64_t now_us) {
    for (uint16_t i = 0; i < n; i++) {
        fp_device_rx_byte(dev, data[i], now_us);
    }
}

/* ------------------------------------------------------------------ time */
void fp_device_poll(fp_device_t *dev, uint64_t now_us) {
    if (dev->state != FP_ARMED && dev->state != FP_STALE) {
        return;
    }
    /* 32 bits suffice: ARMED and STALE last at most T2 (10 s) after the last valid CMD
     * (the 64-bit subtraction is a library call on the AVR) */
    uint32_t age = (uint32_t)now_us - (uint32_t)dev->last_valid_us;
    if (dev->state == FP_ARMED && age >= dev->t1_us) {
        dev->state = FP_STALE;
    }
    if (dev->state == FP_STALE && age >= dev->t2_us) {
        dev->flag_wdt = 1;
        inc(&dev->counters.wdt_trips);
        go_safe(dev, 1);
    }
}

int fp_device_sample_due(const fp_device_t *dev, uint64_t now_us) {
    return dev->session != 0 && now_us >= dev->next_sample_us;
}

uint8_t fp_device_sample_take(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                              uint16_t di, fp_sample_t *out) {
    fp_state_t *s = &out->msg.state;
    uint8_t flags = 0;
    uint8_t armed = dev->state == FP_ARMED || dev->state == FP_STALE;
    if (armed && dev->sampled_once && !dev->cmd_since_sample) {
        flags |= FP_F_LATE;
        inc(&dev->counters.late_cmds);
    }
    if (dev->state == FP_STALE) {
        flags |= FP_F_STALE;
    }
    if (dev->latched) {
        flags |= FP_F_LATCHED;
    }
    if (dev->flag_estop) {
        flags |= FP_F_ESTOP;
    }
    if (dev->flag_wdt) {
        flags |= FP_F_WATCHDOG;
    }
    if (dev->applied_since_state) {
        flags |= FP_F_CMD_APPLIED;
    }
    dev->cmd_since_sample = 0;
    dev->applied_since_state = 0;
    dev->sampled_once = armed;
    s->t_us = now_us;
    s->sample_seq = dev->sample_seq++;
    memcpy(s->adc, adc, sizeof s->adc);
    s->di = di;
    s->cmd_seq = dev->cmd_seq;
    s->cmd_t_us = dev->cmd_t_us;
    s->applied = dev->outputs;
    s->state = dev->state;
    s->flags = flags;
    out->safe_out = (uint8_t)!dev->outputs_from_cmd;
    out->outputs_gen = dev->outputs_gen;
    out->session = dev->session;
    out->seq = dev->tx_seq++; /* (a dropped sample leaves a gap the host sees) */
    uint8_t full = dev->minor == 0 || dev->want_full || (uint8_t)s->sample_seq == 0 ||
                   dev->config.rate_hz < FP_COMPACT_MIN_RATE_HZ;
    uint16_t room = dev->hal.room ? dev->hal.room(dev->hal.ctx) : 0xFFFFu;
    if (room < (full ? FP_STATE_FRAME_BYTES : FP_COMPACT_FRAME_BYTES) + FP_TX_RESERVE) {
        inc(&dev->counters.tx_dropped); /* never wait for room: drop this sample */
        out->type = 0;
    } else {
        if (full) {
            dev->want_full = 0;
        }
        out->type = full ? FP_STATE : FP_STATE_COMPACT;
        inc(&dev->counters.frames_tx);
    }
    uint32_t period = dev->period_us;
    dev->next_sample_us += period;
    if (now_us >= dev->next_sample_us + period) {
        dev->next_sample_us = now_us + period; /* overrun: skip, never burst */
    }
    return out->type;
}

uint8_t fp_sample_body(const fp_sample_t *smp, uint16_t digest, uint8_t *body) {
    if (smp->type == FP_STATE) {
        return fp_encode_body(FP_STATE, smp->session, smp->seq, &smp->msg, body);
    }
    return fp_encode_compact_body(&smp->msg.state, smp->safe_out, digest, smp->session,
                                  smp->seq, body);
}

void fp_device_sample(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                      uint16_t di) {
    fp_sample_t smp;
    uint8_t body[FP_MTU];
    uint8_t out[FP_MAX_ENCODED];
    if (!fp_device_sample_take(dev, now_us, adc, di, &smp)) {
        return;
    }
    if (smp.type == FP_STATE_COMPACT &&
        (dev->digest_gen != smp.outputs_gen || !dev->sampled_digest)) {
        dev->digest = fp_valve_digest(&smp.msg.state.applied);
        dev->digest_gen = smp.outputs_gen;
        dev->sampled_digest = 1;
    }
    uint8_t n = fp_sample_body(&smp, dev->digest, body);
    uint32_t crc = fp_crc32c(body, n, 0);
    for (uint8_t i = 0; i < 4; i++) {
        body[n++] = (uint8_t)(crc >> (8 * i));
    }
    size_t e = fp_cobs_encode(body, n, out);
    out[e++] = 0;
    dev->hal.send(dev->hal.ctx, out, (uint8_t)e); /* the room was checked */
}
