/* fp_host.c - the scripted host of the harness (see fp_host.h). */
#include "fp_host.h"

#include <stdlib.h>
#include <string.h>

#include "fp_codec.h"

#define QUEUE 16

typedef struct {
    uint64_t at;
    uint8_t len;
    uint8_t bytes[FP_MAX_ENCODED + 1];
} out_t;

static struct {
    int minor, rate, t1, t2, ping_ms, warmup_ms;
    long answer_us, cmd_every_us;
    double seconds;
    uint16_t session, seq;
    uint64_t cpu; /* cycles per microsecond */
    int phase;    /* 0 before HELLO, 1 HELLO sent, 2 CONFIG sent, 3 ARM sent, 4 streaming */
    uint64_t measure_at, end_at, next_cmd, next_ping;
    out_t q[QUEUE];
    int qn;
    fp_decoder_t dec;
    uint8_t flip;
    uint32_t rng;
    uint64_t states, full, compact, bytes, lost, cmds, pings, errors, late, not_armed;
    int caps_max;
    int have_seq8;
    uint8_t last_seq8;
    uint32_t last_t24;         /* device time of the last sample (low 24 bits) */
    uint64_t t_first, t_last;  /* device time of the first and last, unwrapped */
} H;

static long kv(const char *spec, const char *key, long dflt) {
    size_t n = strlen(key);
    for (const char *p = spec; p && *p; p = strchr(p, ',') ? strchr(p, ',') + 1 : NULL) {
        if (!strncmp(p, key, n) && p[n] == '=') {
            return strtol(p + n + 1, NULL, 10);
        }
    }
    return dflt;
}

int host_init(const char *spec, uint64_t cycles_per_us) {
    memset(&H, 0, sizeof H);
    H.minor = (int)kv(spec, "minor", 1);
    H.session = (uint16_t)kv(spec, "session", 9);
    H.rate = (int)kv(spec, "rate", 200);
    H.t1 = (int)kv(spec, "t1", 20);
    H.t2 = (int)kv(spec, "t2", 100);
    H.answer_us = kv(spec, "answer_us", 300);
    H.cmd_every_us = kv(spec, "cmd_every_us", 0);
    H.ping_ms = (int)kv(spec, "ping_ms", 0);
    H.warmup_ms = (int)kv(spec, "warmup_ms", 100);
    H.seconds = (double)kv(spec, "seconds", 2);
    H.cpu = cycles_per_us;
    H.rng = 0x1234567u;
    fp_decoder_init(&H.dec);
    if (H.minor < 0 || H.minor > 1 || H.rate < 0 || H.seconds <= 0) {
        fprintf(stderr, "fp_simavr: bad --host spec %s\n", spec);
        return -1;
    }
    return 0;
}

static void queue(uint64_t at, uint8_t type, const fp_msg_t *m) {
    if (H.qn == QUEUE) {
        return;
    }
    out_t *o = &H.q[H.qn++];
    o->at = at;
    o->bytes[0] = 0; /* a leading delimiter, as the gateway sends */
    o->len = (uint8_t)(1u + fp_encode(type, H.session, H.seq++, m, o->bytes + 1));
}

static void queue_cmd(uint64_t at, uint32_t answers) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    m.cmd.answers = answers;
    H.flip ^= 1u;
    for (unsigned i = 0; i < FP_N_VALVES; i++) {
        m.cmd.valves.mode[i] = H.flip ? FP_EXTEND : FP_CONTRACT;
        m.cmd.valves.duty[i] = 100;
    }
    queue(at, FP_CMD, &m);
    if (at >= H.measure_at && at < H.end_at) {
        H.cmds++;
    }
}

static uint32_t jitter(uint64_t base) { /* base * (0.75 .. 1.25) */
    H.rng = H.rng * 1103515245u + 12345u;
    return (uint32_t)(base * (750u + (H.rng >> 8) % 501u) / 1000u);
}

void host_device_byte(uint8_t b, uint64_t end) {
    int measuring = H.phase == 4 && end >= H.measure_at && end < H.end_at;
    if (measuring) {
        H.bytes++;
    }
    fp_frame_t f;
    fp_status_t st = fp_decoder_push(&H.dec, b, &f);
    if (st != FP_ST_OK) {
        H.errors += st != FP_ST_PENDING;
        return;
    }
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    uint64_t soon = end + 100u * H.cpu;
    if (f.type == FP_CAPS && H.phase == 1) {
        fp_config_t *c = &m.config;
        if (H.rate == 0) { /* rate=0: the most the device says it carries (CAPS) */
            H.rate = f.msg.caps.max_rate_hz;
        }
        H.caps_max = f.msg.caps.max_rate_hz;
        c->rate_hz = (uint16_t)H.rate;
        c->t1_stale_ms = (uint16_t)H.t1;
        c->t2_watchdog_ms = (uint16_t)H.t2;
        c->pwm_period_ms = 20;
        c->debounce_ms = 5;
        queue(soon, FP_CONFIG, &m);
        H.phase = 2;
    } else if (f.type == FP_ACK && f.msg.ack.ref_type == FP_CONFIG && H.phase == 2) {
        queue(soon, FP_ARM, &m);
        H.phase = 3;
    } else if (f.type == FP_ACK && f.msg.ack.ref_type == FP_ARM && H.phase == 3) {
        H.phase = 4;
        H.measure_at = end + (uint64_t)H.warmup_ms * 1000u * H.cpu;
        H.end_at = H.measure_at + (uint64_t)(H.seconds * 1e6) * H.cpu;
        H.next_cmd = end + (uint64_t)H.cmd_every_us * H.cpu;
        H.next_ping = H.measure_at;
        if (H.answer_us >= 0 || H.cmd_every_us > 0) {
            queue_cmd(end + 50u * H.cpu, 0); /* the first command, before the watchdog */
        }
    } else if (f.type == FP_ERROR) {
        fprintf(stderr, "fp_simavr host: device error %u: %.*s\n", f.msg.error.code,
                f.msg.error.text_len, f.msg.error.text);
    } else if ((f.type == FP_STATE || f.type == FP_STATE_COMPACT) && H.phase == 4) {
        uint32_t seq = f.type == FP_STATE ? f.msg.state.sample_seq : f.msg.compact.seq8;
        if (H.answer_us >= 0) {
            queue_cmd(end + (uint64_t)H.answer_us * H.cpu, seq);
        }
        if (measuring) {
            H.states++;
            H.full += f.type == FP_STATE;
            H.compact += f.type == FP_STATE_COMPACT;
            uint8_t flags = f.type == FP_STATE ? f.msg.state.flags : f.msg.compact.flags;
            uint8_t state = f.type == FP_STATE ? f.msg.state.state : f.msg.compact.state;
            H.late += (flags & FP_F_LATE) != 0;
            H.not_armed += state != FP_ARMED;
            uint32_t t24 = f.type == FP_STATE ? (uint32_t)(f.msg.state.t_us & 0xFFFFFFu)
                                               : f.msg.compact.t_us24;
            if (H.have_seq8) {
                H.lost += (uint8_t)((uint8_t)seq - H.last_seq8 - 1u);
                H.t_last += (t24 - H.last_t24) & 0xFFFFFFu; /* (samples < 16.7 s apart) */
            } else {
                H.t_first = H.t_last = t24;
            }
            H.last_t24 = t24;
            H.have_seq8 = 1;
            H.last_seq8 = (uint8_t)seq;
        }
    } else if (f.type == FP_PONG && measuring) {
        H.pings++;
    }
}

uint64_t host_next_due(void) {
    uint64_t t = UINT64_MAX;
    if (H.phase == 0) {
        t = 20000u * H.cpu; /* HELLO at 20 ms */
    }
    for (int i = 0; i < H.qn; i++) {
        if (H.q[i].at < t) {
            t = H.q[i].at;
        }
    }
    if (H.phase == 4 && H.cmd_every_us > 0 && H.next_cmd < t) {
        t = H.next_cmd;
    }
    if (H.phase == 4 && H.ping_ms > 0 && H.next_ping < t) {
        t = H.next_ping;
    }
    return t;
}

int host_take(uint64_t cycle, uint8_t *out, int cap) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    if (H.phase == 0 && cycle >= 20000u * H.cpu) {
        m.hello.proto_major = 1;
        m.hello.proto_minor = (uint8_t)H.minor;
        m.hello.session = H.session;
        m.hello.schema_hash = H.minor ? FP_SCHEMA_HASH_1_1 : FP_SCHEMA_HASH_1_0;
        queue(cycle, FP_HELLO, &m);
        H.phase = 1;
    }
    if (H.phase == 4 && H.cmd_every_us > 0 && cycle >= H.next_cmd) {
        queue_cmd(cycle, 0);
        H.next_cmd = cycle + jitter((uint64_t)H.cmd_every_us * H.cpu);
    }
    if (H.phase == 4 && H.ping_ms > 0 && cycle >= H.next_ping) {
        m.ping.host_t_us = cycle / H.cpu;
        queue(cycle, FP_PING, &m);
        H.next_ping = cycle + jitter((uint64_t)H.ping_ms * 1000u * H.cpu);
    }
    int n = 0;
    for (int i = 0; i < H.qn;) { /* in the order they were queued */
        out_t *o = &H.q[i];
        if (o->at <= cycle && n + o->len <= cap) {
            memcpy(out + n, o->bytes, o->len);
            n += o->len;
            memmove(o, o + 1, (size_t)(H.qn - i - 1) * sizeof *o);
            H.qn--;
        } else {
            i++;
        }
    }
    return n;
}

int host_done(uint64_t cycle) {
    return H.phase == 4 && cycle >= H.end_at;
}

void host_report(FILE *f) {
    double s = H.seconds;
    fprintf(f,
            "host minor=%d caps_max_rate=%d rate=%d seconds=%.3f states=%llu full=%llu compact=%llu lost=%llu "
            "bytes=%llu cmds=%llu pongs=%llu errors=%llu late=%llu not_armed=%llu scans_per_s=%.2f "
            "device_hz=%.2f bytes_per_state=%.2f\n",
            H.minor, H.caps_max, H.rate, s, (unsigned long long)H.states, (unsigned long long)H.full,
            (unsigned long long)H.compact, (unsigned long long)H.lost,
            (unsigned long long)H.bytes, (unsigned long long)H.cmds,
            (unsigned long long)H.pings, (unsigned long long)H.errors,
            (unsigned long long)H.late, (unsigned long long)H.not_armed, (double)H.states / s,
            H.t_last > H.t_first ? (double)(H.states - 1) * 1e6 / (double)(H.t_last - H.t_first)
                                 : 0.0,
            H.states ? (double)H.bytes / (double)H.states : 0.0);
    fflush(f);
}
