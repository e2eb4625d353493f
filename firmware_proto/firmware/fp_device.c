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

static void on_cmd(fp_device_t *dev, const fp_frame_t *f, uint64_t now) {
    if ((dev->state != FP_ARMED && dev->state != FP_STALE) ||
        (dev->have_last_cmd && !fp_seq_newer(f->seq, dev->last_cmd_seq))) {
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
    uint64_t age = now_us - dev->last_valid_us;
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

void fp_device_sample(fp_device_t *dev, uint64_t now_us, const uint16_t adc[FP_N_ADC],
                      uint16_t di) {
    fp_msg_t m;
    fp_state_t *s = &m.state;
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
    uint8_t full = dev->minor == 0 || dev->want_full || (uint8_t)s->sample_seq == 0 ||
                   dev->config.rate_hz < FP_COMPACT_MIN_RATE_HZ;
    uint16_t room = dev->hal.room ? dev->hal.room(dev->hal.ctx) : 0xFFFFu;
    if (room < (full ? FP_STATE_FRAME_BYTES : FP_COMPACT_FRAME_BYTES) + FP_TX_RESERVE) {
        inc(&dev->counters.tx_dropped); /* never wait for room: drop this sample */
        dev->tx_seq++;                  /* (the host sees the gap) */
    } else if (full) {
        dev->want_full = 0;
        send(dev, FP_STATE, &m);
    } else {
        if (dev->digest_gen != dev->outputs_gen || !dev->sampled_digest) {
            dev->digest = fp_valve_digest(&dev->outputs);
            dev->digest_gen = dev->outputs_gen;
            dev->sampled_digest = 1;
        }
        fp_msg_t c;
        fp_compact_of(s, (uint8_t)!dev->outputs_from_cmd, dev->digest, &c.compact);
        send(dev, FP_STATE_COMPACT, &c);
    }
    uint32_t period = dev->period_us;
    dev->next_sample_us += period;
    if (now_us >= dev->next_sample_us + period) {
        dev->next_sample_us = now_us + period; /* overrun: skip, never burst */
    }
}
