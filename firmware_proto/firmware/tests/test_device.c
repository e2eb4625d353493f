/* test_device.c - the portable core: state machine, watchdog, sampling (full and compact),
 * link budget, counters, PWM, debouncing (spec.md sections 5-6), host-native. */
#include "../fp_debounce.h"
#include "../fp_device.h"
#include "../fp_pwm.h"
#include "testlib.h"

/* ------------------------------------------------------------------ a host for the device */
#define MAX_RX 512
typedef struct {
    fp_frame_t frames[MAX_RX];
    int n;
    fp_decoder_t dec;
} host_t;

static uint16_t tx_room = 0xFFFF; /* what the fake transmit buffer says is free */

static uint16_t host_room(void *ctx) {
    (void)ctx;
    return tx_room;
}

static uint8_t host_send(void *ctx, const uint8_t *frame, uint8_t len) {
    host_t *h = ctx;
    if (len > tx_room) {
        return 0;
    }
    for (uint8_t i = 0; i < len; i++) {
        fp_frame_t f;
        fp_status_t s = fp_decoder_push(&h->dec, frame[i], &f);
        if (s == FP_ST_OK && h->n < MAX_RX) {
            h->frames[h->n++] = f;
        }
        CHECK(s == FP_ST_OK || s == FP_ST_PENDING, "device sent a bad frame (%d)", s);
    }
    return 1;
}

static host_t host;
static fp_device_t dev;
static uint64_t now;
static uint16_t host_seq;
static const uint16_t adc_in[16] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 1023};

static void boot(void) {
    memset(&host, 0, sizeof host);
    fp_decoder_init(&host.dec);
    fp_hal_t hal = {host_send, host_room, &host};
    tx_room = 0xFFFF;
    fp_device_init(&dev, &hal, 7, 0x02, 500, 0);
    now = 1000;
    host_seq = 0;
}

static void send_msg(uint8_t type, uint16_t session, const fp_msg_t *m) {
    uint8_t out[FP_MAX_ENCODED];
    uint8_t n = fp_encode(type, session, host_seq++, m, out);
    fp_device_rx(&dev, out, n, now);
}

static void send_empty(uint8_t type, uint16_t session) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    send_msg(type, session, &m);
}

static void send_hello_v(uint8_t major, uint8_t minor, uint16_t session, uint32_t schema) {
    fp_msg_t m;
    m.hello.proto_major = major;
    m.hello.proto_minor = minor;
    m.hello.session = session;
    m.hello.schema_hash = schema;
    send_msg(FP_HELLO, session, &m);
}

static void send_hello(uint8_t major, uint16_t session, uint32_t schema) {
    send_hello_v(major, 0, session, schema);
}

static void send_cmd(uint16_t session, uint8_t mode, uint8_t duty) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    for (int i = 0; i < 16; i++) {
        m.cmd.valves.mode[i] = mode;
        m.cmd.valves.duty[i] = duty;
    }
    send_msg(FP_CMD, session, &m);
}

/* Advance device time in 100 us steps, polling and sampling as the AVR shell does. */
static void run_for_us(uint64_t us) {
    uint64_t end = now + us;
    while (now < end) {
        now += 100;
        fp_device_poll(&dev, now);
        if (fp_device_sample_due(&dev, now)) {
            fp_device_sample(&dev, now, adc_in, 0x0A5);
        }
    }
}

static const fp_frame_t *last_of(uint8_t type) {
    for (int i = host.n - 1; i >= 0; i--) {
        if (host.frames[i].type == type) {
            return &host.frames[i];
        }
    }
    return NULL;
}

static int count_of(uint8_t type) {
    int c = 0;
    for (int i = 0; i < host.n; i++) {
        c += host.frames[i].type == type;
    }
    return c;
}

/* A protocol 1.0 session (every sample a full STATE, which the checks below read). */
static void open_session(uint16_t s) {
    send_hello(1, s, FP_SCHEMA_HASH_1_0);
}

static void open_session_1_1(uint16_t s) {
    send_hello_v(1, 1, s, FP_SCHEMA_HASH_1_1);
}

static void arm(uint16_t s) {
    open_session(s);
    send_empty(FP_ARM, s);
}

/* ------------------------------------------------------------------ tests */
static void test_device_boots_safe_without_session_and_streams_nothing(void) {
    boot();
    CHECK(dev.state == FP_SAFE && dev.session == 0, "boot state %d", dev.state);
    for (int i = 0; i < 16; i++) {
        CHECK(dev.outputs.mode[i] == FP_LOCK && dev.outputs.duty[i] == 0, "ch %d", i);
    }
    run_for_us(50000);
    CHECK(host.n == 0, "sent %d frames before HELLO", host.n);
}

static void test_messages_before_hello_get_no_session_except_ping_and_estop(void) {
    boot();
    send_empty(FP_ARM, 0);
    const fp_frame_t *e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_NO_SESSION && e->msg.error.ref_type == FP_ARM,
          "ARM before HELLO");
    fp_msg_t m;
    m.ping.host_t_us = 42;
    send_msg(FP_PING, 0, &m);
    const fp_frame_t *p = last_of(FP_PONG);
    CHECK(p && p->msg.pong.host_t_us == 42 && p->msg.pong.device_rx_us == now, "PONG");
    send_empty(FP_ESTOP, 0);
    const fp_frame_t *a = last_of(FP_ACK);
    CHECK(a && a->msg.ack.ref_type == FP_ESTOP, "ESTOP acked");
    CHECK(dev.latched && dev.flag_estop && dev.state == FP_SAFE, "ESTOP latched");
    send_cmd(0, FP_EXTEND, 100);
    CHECK(dev.counters.rejected_cmds == 1, "CMD before HELLO rejected");
}

static void test_hello_answers_caps_and_starts_streaming_at_the_default_rate(void) {
    boot();
    open_session(0x1234);
    const fp_frame_t *c = last_of(FP_CAPS);
    CHECK(c != NULL, "no CAPS");
    if (c) {
        CHECK(c->session == 0x1234, "CAPS session 0x%x", c->session);
        CHECK(c->msg.caps.schema_hash == FP_SCHEMA_HASH_1_0 && c->msg.caps.boot_count == 7 &&
                  c->msg.caps.proto_minor == 0 &&
                  c->msg.caps.reset_cause == 0x02 && c->msg.caps.max_rate_hz == 500 &&
                  c->msg.caps.n_valves == 16 && c->msg.caps.n_di == 12 &&
                  c->msg.caps.adc_bits == 10 && c->msg.caps.mtu == 128,
              "CAPS fields");
    }
    CHECK(dev.state == FP_CONFIGURED, "state %d", dev.state);
    run_for_us(1000000);
    int n = count_of(FP_STATE);
    CHECK(n >= 199 && n <= 201, "%d STATE in 1 s at 200 Hz", n);
    const fp_frame_t *s = last_of(FP_STATE);
    CHECK(s && s->msg.state.adc[15] == 1023 && s->msg.state.di == 0x0A5 &&
              s->msg.state.state == FP_CONFIGURED,
          "STATE fields");
    CHECK(host.frames[1].type == FP_STATE && host.frames[1].msg.state.sample_seq == 0,
          "sample_seq starts at 0");
}

static void test_hello_with_another_major_or_schema_or_session_zero_is_refused(void) {
    boot();
    open_session(5);
    send_hello(2, 6, FP_SCHEMA_HASH);
    const fp_frame_t *e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_VERSION_MISMATCH && e->session == 0, "major 2");
    if (e) {
        const char *want = "protocol major 2 not supported; device speaks 1.0 and 1.1";
        CHECK(e->msg.error.text_len == strlen(want) &&
                  memcmp(e->msg.error.text, want, strlen(want)) == 0,
              "text %.*s", e->msg.error.text_len, e->msg.error.text);
    }
    CHECK(dev.session == 0 && dev.state == FP_SAFE, "dropped to no session");
    int before = host.n;
    run_for_us(100000);
    CHECK(host.n == before, "streaming after a refused HELLO");
    send_hello(1, 6, 0xDEADBEEF);
    e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_SCHEMA_MISMATCH, "schema");
    send_hello(1, 6, FP_SCHEMA_HASH_1_1); /* minor 0 with the 1.1 hash */
    e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_SCHEMA_MISMATCH, "1.0 with the 1.1 hash");
    send_hello_v(1, 2, 6, FP_SCHEMA_HASH_1_1);
    e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_VERSION_MISMATCH, "minor 2");
    send_hello(1, 0, FP_SCHEMA_HASH_1_0);
    e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_BAD_VALUE, "session 0");
}

static void test_config_is_validated_and_names_the_bad_field(void) {
    boot();
    open_session(1);
    fp_msg_t m;
    fp_config_defaults(&m.config);
    m.config.rate_hz = 501;
    send_msg(FP_CONFIG, 1, &m);
    const fp_frame_t *e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_BAD_CONFIG &&
              memcmp(e->msg.error.text, "rate_hz", 7) == 0,
          "rate 501");
    fp_config_defaults(&m.config);
    m.config.t2_watchdog_ms = m.config.t1_stale_ms;
    send_msg(FP_CONFIG, 1, &m);
    e = last_of(FP_ERROR);
    CHECK(e && memcmp(e->msg.error.text, "t2_watchdog_ms", 14) == 0, "t2 = t1");
    fp_config_defaults(&m.config);
    m.config.debounce_ms = 51;
    send_msg(FP_CONFIG, 1, &m);
    e = last_of(FP_ERROR);
    CHECK(e && memcmp(e->msg.error.text, "debounce_ms", 11) == 0, "debounce 51");
    CHECK(dev.config.debounce_ms == 5, "a refused CONFIG applies nothing");
    fp_config_defaults(&m.config);
    m.config.rate_hz = 500;
    m.config.safe_modes[3] = FP_EXTEND;
    send_msg(FP_CONFIG, 1, &m);
    const fp_frame_t *a = last_of(FP_ACK);
    CHECK(a && a->msg.ack.ref_type == FP_CONFIG && a->msg.ack.ref_seq == host_seq - 1,
          "CONFIG acked");
    CHECK(dev.outputs.mode[3] == FP_EXTEND && dev.outputs.duty[3] == 100, "safe mode shown");
    send_empty(FP_ARM, 1);
    send_msg(FP_CONFIG, 1, &m);
    e = last_of(FP_ERROR);
    CHECK(e && e->msg.error.code == FP_E_BAD_STATE, "CONFIG while armed");
}

static void test_nothing_actuates_before_arm_and_a_valid_cmd_applies_at_once(void) {
    boot();
    open_session(1);
    send_cmd(1, FP_EXTEND, 100);
    CHECK(dev.outputs.mode[0] == FP_LOCK && dev.counters.rejected_cmds == 1, "CMD unarmed");
    send_empty(FP_ARM, 1);
    CHECK(dev.state == FP_ARMED && dev.outputs.mode[0] == FP_LOCK, "armed, still safe");
    uint16_t gen = dev.outputs_gen;
    send_cmd(1, FP_CONTRACT, 50);
    CHECK(dev.outputs.mode[5] == FP_CONTRACT && dev.outputs.duty[5] == 50, "applied");
    CHECK(dev.outputs_gen != gen, "outputs_gen bumped");
    CHECK(dev.cmd_seq == host_seq - 1 && dev.cmd_t_us == now, "cmd_seq/cmd_t_us");
    run_for_us(5000);
    const fp_frame_t *s = last_of(FP_STATE);
    CHECK(s && (s->msg.state.flags & FP_F_CMD_APPLIED) && s->msg.state.applied.duty[5] == 50 &&
              s->msg.state.cmd_seq == dev.cmd_seq,
          "STATE reports the applied CMD");
}

static void test_old_or_foreign_cmds_are_rejected_without_reply(void) {
    boot();
    arm(1);
    send_cmd(1, FP_EXTEND, 10);
    int before = host.n;
    host_seq -= 2; /* an older seq */
    send_cmd(1, FP_EXTEND, 90);
    CHECK(dev.outputs.duty[0] == 10 && dev.counters.rejected_cmds == 1, "old seq rejected");
    host_seq += 5;
    send_cmd(2, FP_EXTEND, 90);
    CHECK(dev.outputs.duty[0] == 10 && dev.counters.rejected_cmds == 2, "foreign session");
    CHECK(host.n == before, "no reply to rejected CMDs");
    send_cmd(1, FP_EXTEND, 90);
    CHECK(dev.outputs.duty[0] == 90, "newer seq applies");
}

static void test_watchdog_goes_stale_after_t1_and_latched_safe_after_t2(void) {
    boot();
    arm(1);
    send_cmd(1, FP_EXTEND, 100);
    run_for_us(19900);
    CHECK(dev.state == FP_ARMED, "armed before T1");
    run_for_us(200);
    CHECK(dev.state == FP_STALE && dev.outputs.mode[0] == FP_EXTEND, "stale holds outputs");
    send_cmd(1, FP_EXTEND, 100);
    CHECK(dev.state == FP_ARMED, "a valid CMD leaves STALE");
    run_for_us(100100);
    CHECK(dev.state == FP_SAFE && dev.latched && dev.flag_wdt, "latched at T2");
    CHECK(dev.outputs.mode[0] == FP_LOCK && dev.counters.wdt_trips == 1, "outputs safe");
    run_for_us(5000);
    const fp_frame_t *s = last_of(FP_STATE);
    CHECK(s && (s->msg.state.flags & (FP_F_LATCHED | FP_F_WATCHDOG)) ==
                   (FP_F_LATCHED | FP_F_WATCHDOG),
          "flags");
    send_cmd(1, FP_EXTEND, 100);
    CHECK(dev.state == FP_SAFE && dev.outputs.mode[0] == FP_LOCK, "CMD never leaves SAFE");
    send_empty(FP_ARM, 1);
    CHECK(dev.state == FP_ARMED && !dev.latched && !dev.flag_wdt, "ARM leaves SAFE");
}

static void test_estop_latches_from_any_state_and_only_arm_or_hello_leave_it(void) {
    boot();
    arm(3);
    send_cmd(3, FP_EXTEND, 100);
    send_empty(FP_ESTOP, 3);
    CHECK(dev.state == FP_SAFE && dev.latched && dev.flag_estop, "latched");
    CHECK(dev.outputs.mode[0] == FP_LOCK, "safe at once");
    send_cmd(3, FP_EXTEND, 100);
    CHECK(dev.outputs.mode[0] == FP_LOCK, "CMD ignored");
    open_session(4);
    CHECK(dev.state == FP_CONFIGURED && !dev.latched && !dev.flag_estop, "HELLO clears");
}

static void test_late_flag_counts_samples_without_a_valid_cmd(void) {
    boot();
    arm(1);
    run_for_us(5000); /* first sample after ARM: not late */
    run_for_us(5000); /* second: late */
    CHECK(dev.counters.late_cmds == 1, "late_cmds %u", dev.counters.late_cmds);
    const fp_frame_t *s = last_of(FP_STATE);
    CHECK(s && (s->msg.state.flags & FP_F_LATE), "LATE flag");
    send_cmd(1, FP_LOCK, 0);
    run_for_us(5000);
    s = last_of(FP_STATE);
    CHECK(s && !(s->msg.state.flags & FP_F_LATE), "answered sample not late");
}

static void test_corrupt_frames_are_counted_and_never_actuate(void) {
    boot();
    arm(1);
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    m.cmd.valves.mode[0] = FP_EXTEND;
    m.cmd.valves.duty[0] = 100;
    uint8_t out[FP_MAX_ENCODED];
    uint8_t n = fp_encode(FP_CMD, 1, host_seq++, &m, out);
    out[5] ^= 0x10;
    fp_device_rx(&dev, out, n, now);
    CHECK(dev.counters.crc_errors == 1 && dev.outputs.mode[0] == FP_LOCK, "crc");
    static const uint8_t garbage[] = {0x05, 0x11, 0x22, 0x00, 0x01, 0x00};
    fp_device_rx(&dev, garbage, sizeof garbage, now);
    CHECK(dev.counters.framing_errors >= 1, "framing %u", dev.counters.framing_errors);
    send_empty(FP_GET_COUNTERS, 1);
    const fp_frame_t *c = last_of(FP_COUNTERS);
    CHECK(c && c->msg.counters.crc_errors == 1 && c->msg.counters.frames_rx == 3 &&
              c->msg.counters.seq_gaps == 1,
          "COUNTERS reply (rx %u gaps %u)", c ? c->msg.counters.frames_rx : 0,
          c ? c->msg.counters.seq_gaps : 0);
}

static void test_device_header_seq_counts_every_frame_sent(void) {
    boot();
    open_session(9);
    run_for_us(20000);
    for (int i = 1; i < host.n; i++) {
        CHECK(host.frames[i].seq == (uint16_t)(host.frames[i - 1].seq + 1), "seq at %d", i);
    }
    CHECK(dev.counters.frames_tx == (uint32_t)host.n, "frames_tx");
}

static void test_disarm_returns_to_configured_with_safe_outputs(void) {
    boot();
    arm(1);
    send_cmd(1, FP_EXTEND, 100);
    send_empty(FP_DISARM, 1);
    CHECK(dev.state == FP_CONFIGURED && dev.outputs.mode[0] == FP_LOCK, "disarmed");
    CHECK(last_of(FP_ACK)->msg.ack.ref_type == FP_DISARM, "acked");
}

/* Issue 12 item 4: latched SAFE is left only by ARM (or a HELLO); DISARM there is
 * acknowledged and changes nothing, so the next host still sees the fault. */
static void test_disarm_in_latched_safe_keeps_the_fault_visible_until_arm(void) {
    for (int cause = 0; cause < 2; cause++) {
        boot();
        arm(1);
        send_cmd(1, FP_EXTEND, 100);
        if (cause == 0) {
            send_empty(FP_ESTOP, 1);
        } else {
            run_for_us(100100); /* no CMD for T2: the watchdog trips */
        }
        uint8_t flag = cause == 0 ? FP_F_ESTOP : FP_F_WATCHDOG;
        CHECK(dev.state == FP_SAFE && dev.latched, "cause %d: latched", cause);
        int acks = count_of(FP_ACK);
        send_empty(FP_DISARM, 1);
        const fp_frame_t *a = last_of(FP_ACK);
        CHECK(count_of(FP_ACK) == acks + 1 && a && a->msg.ack.ref_type == FP_DISARM &&
                  a->msg.ack.status == 0,
              "cause %d: DISARM acked OK", cause);
        run_for_us(10000);
        const fp_frame_t *s = last_of(FP_STATE);
        CHECK(s && s->msg.state.state == FP_SAFE &&
                  (s->msg.state.flags & (FP_F_LATCHED | flag)) == (FP_F_LATCHED | flag),
              "cause %d: still SAFE, LATCHED and its flag after DISARM (state %d flags 0x%x)",
              cause, s ? s->msg.state.state : -1, s ? s->msg.state.flags : 0);
        CHECK(s && s->msg.state.applied.mode[0] == FP_LOCK, "cause %d: outputs safe", cause);
        send_empty(FP_ARM, 1);
        run_for_us(5000);
        s = last_of(FP_STATE);
        CHECK(s && s->msg.state.state == FP_ARMED &&
                  !(s->msg.state.flags & (FP_F_LATCHED | FP_F_ESTOP | FP_F_WATCHDOG)),
              "cause %d: ARM leaves it", cause);
    }
    /* DISARM from CONFIGURED and STALE goes to CONFIGURED with safe outputs */
    boot();
    arm(1);
    send_cmd(1, FP_EXTEND, 100);
    run_for_us(25000);
    CHECK(dev.state == FP_STALE, "stale");
    send_empty(FP_DISARM, 1);
    CHECK(dev.state == FP_CONFIGURED && !dev.latched && dev.outputs.mode[0] == FP_LOCK,
          "stale -> configured");
    send_empty(FP_DISARM, 1);
    CHECK(dev.state == FP_CONFIGURED, "configured stays configured");
}

/* ------------------------------------------------------------------ protocol 1.1 */
static int count_since(int from, uint8_t type) {
    int c = 0;
    for (int i = from; i < host.n; i++) {
        c += host.frames[i].type == type;
    }
    return c;
}

static void test_a_1_1_session_streams_compact_samples_and_full_ones_when_due(void) {
    boot();
    open_session_1_1(3);
    const fp_frame_t *c = last_of(FP_CAPS);
    CHECK(c && c->msg.caps.proto_minor == 1 && c->msg.caps.schema_hash == FP_SCHEMA_HASH_1_1,
          "CAPS of 1.1");
    run_for_us(1300000); /* 260 samples at 200 Hz */
    int n_full = count_of(FP_STATE), n_compact = count_of(FP_STATE_COMPACT);
    CHECK(n_full == 2 && n_compact >= 257, "%d full (samples 0 and 256), %d compact", n_full,
          n_compact);
    CHECK(host.frames[1].type == FP_STATE && host.frames[1].msg.state.sample_seq == 0,
          "sample 0 is full");
    const fp_frame_t *k = last_of(FP_STATE_COMPACT);
    CHECK(k && k->msg.compact.adc[15] == 1023 && k->msg.compact.di == 0x0A5 &&
              k->msg.compact.safe_out == 1 && k->msg.compact.state == FP_CONFIGURED &&
              k->msg.compact.digest == fp_valve_digest(&dev.outputs) &&
              k->msg.compact.t_us24 == ((dev.next_sample_us - dev.period_us) & 0xFFFFFFu),
          "compact fields in CONFIGURED");
    /* an accepted CONFIG and a GET_STATE each make the next sample full */
    fp_msg_t m;
    fp_config_defaults(&m.config);
    int from = host.n;
    send_msg(FP_CONFIG, 3, &m);
    run_for_us(10000);
    CHECK(count_since(from, FP_STATE) == 1 && count_since(from, FP_STATE_COMPACT) == 1,
          "full after CONFIG");
    from = host.n;
    send_empty(FP_GET_STATE, 3);
    run_for_us(10000);
    CHECK(count_since(from, FP_STATE) == 1 && count_since(from, FP_STATE_COMPACT) == 1,
          "full after GET_STATE");
    /* armed: the outputs are a CMD's, confirmed by cmd_seq, its age and the digest */
    send_empty(FP_ARM, 3);
    run_for_us(5000);
    k = last_of(FP_STATE_COMPACT);
    CHECK(k && k->msg.compact.safe_out == 1 && k->msg.compact.state == FP_ARMED,
          "armed before any CMD: safe outputs");
    send_cmd(3, FP_CONTRACT, 40);
    run_for_us(5000);
    k = last_of(FP_STATE_COMPACT);
    uint64_t sampled = dev.next_sample_us - dev.period_us;
    CHECK(k && k->msg.compact.safe_out == 0 && k->msg.compact.cmd_seq == host_seq - 1 &&
              k->msg.compact.digest == fp_valve_digest(&dev.outputs) &&
              k->msg.compact.cmd_age_us == sampled - dev.cmd_t_us &&
              k->msg.compact.cmd_age_us > 0 && (k->msg.compact.flags & FP_F_CMD_APPLIED),
          "compact readback of the CMD (age %u)", k ? k->msg.compact.cmd_age_us : 0);
    run_for_us(100100);
    k = last_of(FP_STATE_COMPACT);
    CHECK(k && k->msg.compact.state == FP_SAFE && k->msg.compact.safe_out == 1 &&
              k->msg.compact.cmd_age_us == FP_CMD_AGE_UNKNOWN,
          "watchdog: safe outputs, the CMD's age saturated");
    /* below 16 Hz every sample goes full */
    send_empty(FP_ARM, 3);
    send_empty(FP_DISARM, 3);
    m.config.rate_hz = 10;
    send_msg(FP_CONFIG, 3, &m);
    from = host.n;
    run_for_us(1000000);
    CHECK(count_since(from, FP_STATE) == 10 && count_since(from, FP_STATE_COMPACT) == 0,
          "10 Hz: all full");
}

static void test_counters_ext_answers_in_1_1_and_get_state_is_unknown_in_1_0(void) {
    boot();
    open_session_1_1(2);
    send_empty(FP_GET_COUNTERS, 2);
    CHECK(last_of(FP_COUNTERS_EXT) && !last_of(FP_COUNTERS), "COUNTERS_EXT in 1.1");
    open_session(2);
    send_empty(FP_GET_COUNTERS, 2);
    CHECK(last_of(FP_COUNTERS), "COUNTERS in 1.0");
    uint32_t framing = dev.counters.framing_errors;
    send_empty(FP_GET_STATE, 2);
    CHECK(dev.counters.framing_errors == framing + 1, "GET_STATE dropped in a 1.0 session");
}

static void test_the_link_budget_matches_the_golden_rows_and_bounds_config(void) {
    FILE *f = tl_open_vectors("link_rates.json");
    tl_line_t l;
    int rows = 0;
    while (tl_next_object(f, &l)) {
        uint64_t bps, minor, scan, want;
        tl_get_u64(&l, "bits_per_s", &bps);
        tl_get_u64(&l, "minor", &minor);
        tl_get_u64(&l, "scan_max_hz", &scan);
        tl_get_u64(&l, "max_rate_hz", &want);
        uint16_t got = fp_link_max_rate((uint32_t)bps, (uint8_t)minor, (uint16_t)scan);
        CHECK(got == want, "%llu bit/s 1.%llu: %u, want %llu", (unsigned long long)bps,
              (unsigned long long)minor, got, (unsigned long long)want);
        rows++;
    }
    fclose(f);
    CHECK(rows >= 20, "only %d rows", rows);
    /* a 57600 baud build (the AVR's 57142 bit/s) */
    fp_hal_t hal = {host_send, host_room, &host};
    memset(&host, 0, sizeof host);
    fp_decoder_init(&host.dec);
    fp_device_init(&dev, &hal, 1, 1, 500, 57142);
    open_session(4);
    CHECK(last_of(FP_CAPS)->msg.caps.max_rate_hz == 57, "1.0 at 57600: 57 Hz");
    open_session_1_1(4);
    CHECK(last_of(FP_CAPS)->msg.caps.max_rate_hz == 113, "1.1 at 57600: 113 Hz");
    fp_msg_t m;
    fp_config_defaults(&m.config);
    m.config.rate_hz = 114;
    send_msg(FP_CONFIG, 4, &m);
    const fp_frame_t *e = last_of(FP_ERROR);
    const char *want = "rate_hz 114 outside 1..113 (CAPS max_rate_hz)";
    CHECK(e && e->msg.error.code == FP_E_BAD_CONFIG && e->msg.error.text_len == strlen(want) &&
              memcmp(e->msg.error.text, want, strlen(want)) == 0,
          "BAD_CONFIG names the field and the limit: %.*s", e ? e->msg.error.text_len : 0,
          e ? e->msg.error.text : "");
    m.config.rate_hz = 113;
    send_msg(FP_CONFIG, 4, &m);
    CHECK(last_of(FP_ACK)->msg.ack.ref_type == FP_CONFIG && dev.config.rate_hz == 113,
          "113 Hz accepted");
}

static void test_a_full_transmit_buffer_drops_states_counted_never_a_command(void) {
    boot();
    arm(1);
    send_cmd(1, FP_EXTEND, 100);
    run_for_us(20000);
    int states = count_of(FP_STATE);
    tx_room = FP_STATE_FRAME_BYTES + FP_TX_RESERVE - 1; /* the host stopped reading */
    send_cmd(1, FP_CONTRACT, 60);
    CHECK(dev.outputs.mode[0] == FP_CONTRACT && dev.outputs.duty[0] == 60,
          "a CMD applies at once whatever the transmit buffer");
    run_for_us(20000);
    CHECK(count_of(FP_STATE) == states && dev.counters.tx_dropped == 4,
          "4 samples dropped and counted (%u)", dev.counters.tx_dropped);
    CHECK(dev.sample_seq == (uint32_t)states + 4u, "sample_seq moved on");
    send_cmd(1, FP_CONTRACT, 60);
    tx_room = 0xFFFF;
    run_for_us(5000);
    const fp_frame_t *s = last_of(FP_STATE);
    CHECK(s && s->msg.state.sample_seq == (uint32_t)states + 4u, "streaming again");
    CHECK(s && s->seq != (uint16_t)(host.frames[host.n - 2].seq + 1), "the host sees a gap");
}

/* ------------------------------------------------------------------ PWM */
/* Expand the edge-driven scheduler into per-tick masks, as the tick interrupt does. */
typedef struct {
    fp_pwm_t pwm;
    uint16_t countdown;
    uint32_t mask;
    uint16_t pos; /* position of the current tick in the period */
} ticker_t;

static void ticker_start(ticker_t *t, const fp_pwm_plan_t *plan) {
    t->pos = 0;
    t->mask = fp_pwm_seek(&t->pwm, plan, 0, &t->countdown);
}

static uint32_t ticker_step(ticker_t *t) {
    uint32_t m = t->mask; /* the mask during this tick */
    if (++t->pos >= t->pwm.plan->period) {
        t->pos = 0;
    }
    if (--t->countdown == 0) {
        t->mask = fp_pwm_edge(&t->pwm, &t->countdown);
    }
    return m;
}

static void ticker_switch(ticker_t *t, const fp_pwm_plan_t *plan) {
    t->mask = fp_pwm_seek(&t->pwm, plan, t->pos, &t->countdown);
}

static void test_pwm_duty_is_the_on_fraction_and_coils_never_both_on(void) {
    fp_valves_t v;
    for (int i = 0; i < 16; i++) {
        v.mode[i] = (uint8_t)(i % 3);
        v.duty[i] = (uint8_t)(i * 7);
    }
    v.duty[15] = 100;
    v.duty[4] = v.duty[7]; /* two channels switching off at the same tick */
    fp_pwm_plan_t plan; /* one plan re-planned at every period: its duty table follows */
    memset(&plan, 0, sizeof plan);
    for (uint16_t period = 1; period <= 201; period += 20) {
        fp_pwm_plan(&plan, &v, period);
        ticker_t tk;
        ticker_start(&tk, &plan);
        int on[32] = {0};
        for (int t = 0; t < period * 3; t++) {
            uint32_t m = ticker_step(&tk);
            for (int ch = 0; ch < 16; ch++) {
                CHECK(!((m & FP_PWM_EXTEND(ch)) && (m & FP_PWM_CONTRACT(ch))), "both at %d", t);
            }
            for (int b = 0; b < 32; b++) {
                on[b] += (m >> b) & 1u;
            }
        }
        for (int ch = 0; ch < 16; ch++) {
            int want = v.mode[ch] == FP_LOCK ? 0 : (v.duty[ch] * period + 50) / 100 * 3;
            int got = v.mode[ch] == FP_CONTRACT ? on[16 + ch] : on[ch];
            CHECK(got == want, "period %u ch %d on %d want %d", period, ch, got, want);
            int other = v.mode[ch] == FP_CONTRACT ? on[ch] : on[16 + ch];
            CHECK(other == 0, "ch %d other coil on", ch);
        }
    }
}

static void test_pwm_change_applies_at_once_keeping_the_phase(void) {
    fp_valves_t v = {{0}, {0}};
    v.mode[0] = FP_EXTEND;
    v.duty[0] = 50;
    fp_pwm_plan_t a, b, c;
    memset(&a, 0, sizeof a);
    memset(&b, 0, sizeof b);
    memset(&c, 0, sizeof c);
    fp_pwm_plan(&a, &v, 20);
    ticker_t tk;
    ticker_start(&tk, &a);
    for (int t = 0; t < 5; t++) {
        CHECK(ticker_step(&tk) & 1u, "on at %d", t);
    }
    v.mode[0] = FP_CONTRACT;
    fp_pwm_plan(&b, &v, 20);
    ticker_switch(&tk, &b);
    uint32_t m = ticker_step(&tk);
    CHECK(m == FP_PWM_CONTRACT(0), "switched at tick 5: 0x%08x", m);
    v.duty[0] = 20; /* 4 ticks: already past at tick 6 -> off now */
    fp_pwm_plan(&c, &v, 20);
    ticker_switch(&tk, &c);
    CHECK(ticker_step(&tk) == 0, "short duty already elapsed");
    for (int t = 7; t < 20; t++) {
        CHECK(ticker_step(&tk) == 0, "off until the period ends (%d)", t);
    }
    CHECK(ticker_step(&tk) == FP_PWM_CONTRACT(0), "on again at the next period");
}

/* The pins a command's raw valve block gives at once (fp_pwm_mask_block at the tick's
 * fp_pwm_ended) are exactly what its plan gives at that position; a bad block none. */
static void test_the_immediate_mask_of_a_command_equals_its_plan(void) {
    uint32_t rng = 0x2468ACE1u;
    fp_pwm_plan_t plan;
    memset(&plan, 0, sizeof plan);
    for (int round = 0; round < 3000; round++) {
        rng ^= rng << 13;
        rng ^= rng >> 17;
        rng ^= rng << 5;
        uint16_t period = (uint16_t)(1u + rng % 400u);
        fp_valves_t v;
        uint8_t block[20];
        uint32_t modes = 0;
        for (int ch = 0; ch < 16; ch++) {
            rng = rng * 1103515245u + 12345u;
            v.mode[ch] = (uint8_t)((rng >> 16) % 3u);
            v.duty[ch] = (uint8_t)((rng >> 8) % 4u == 0 ? 100 : (rng >> 20) % 101u);
            modes |= (uint32_t)v.mode[ch] << (2 * ch);
            block[4 + ch] = v.duty[ch];
        }
        memcpy(block, &modes, 4); /* little-endian host */
        fp_pwm_plan(&plan, &v, period);
        uint16_t pos = (uint16_t)((rng >> 4) % period);
        fp_pwm_t pwm;
        uint16_t to_next;
        uint32_t want = fp_pwm_seek(&pwm, &plan, pos, &to_next);
        uint8_t ended = fp_pwm_ended(&plan, pos);
        uint32_t got = 0;
        CHECK(fp_pwm_mask_block(block, ended, &got) && got == want,
              "round %d period %u pos %u: mask 0x%08x, plan 0x%08x", round, period, pos, got,
              want);
        /* the tick's running `ended`: from 0 at the period start, up by the duties whose
         * on-ticks equal the position */
        uint8_t e = fp_pwm_ended(&plan, 0);
        for (uint16_t q = 1; q <= pos; q++) {
            while (e < 99u && plan.ticks[e + 1u] <= q) {
                e++;
            }
        }
        CHECK(e == ended, "round %d: running ended %u, searched %u", round, e, ended);
    }
    uint8_t bad[20] = {0x03, 0, 0, 0};
    uint32_t m = 0x12345678u;
    CHECK(!fp_pwm_mask_block(bad, 0, &m) && m == 0x12345678u, "a mode of 3 moves nothing");
    memset(bad, 0, sizeof bad);
    bad[4 + 7] = 101;
    CHECK(!fp_pwm_mask_block(bad, 0, &m) && m == 0x12345678u, "a duty of 101 moves nothing");
}

static void test_debounce_needs_consecutive_samples(void) {
    fp_debounce_t d;
    fp_debounce_init(&d, 0);
    CHECK(fp_debounce_update(&d, 1, 3) == 0, "1st");
    CHECK(fp_debounce_update(&d, 0, 3) == 0, "bounce resets");
    CHECK(fp_debounce_update(&d, 1, 3) == 0, "1");
    CHECK(fp_debounce_update(&d, 1, 3) == 0, "2");
    CHECK(fp_debounce_update(&d, 1, 3) == 1, "3 consecutive");
    CHECK(fp_debounce_update(&d, 0x800, 0) == 0x800, "ms 0 passes through");
    CHECK(fp_debounce_update(&d, 0xF000, 0) == 0, "only 12 bits");
}

/* The command path's check (fp_device_cmd_block, then fp_pwm_mask_block on its block, as
 * the AVR's receive interrupt does before the core sees the frame) says "actuate now"
 * exactly when the core then applies the CMD (fp_device_rx_frame at the same time): over
 * random sessions, states, watchdog ages, seqs and valve blocks.  A "yes" the core would
 * refuse would move the pins for a command that must not actuate. */
static uint32_t rng = 0x2545F491u;
static uint32_t rnd(uint32_t n) {
    rng ^= rng << 13;
    rng ^= rng >> 17;
    rng ^= rng << 5;
    return rng % n;
}

static void test_the_fast_command_check_agrees_with_the_core(void) {
    boot();
    int checked = 0, applied_n = 0, refused_n = 0, bad = 0;
    uint16_t session = 5;
    for (int step = 0; step < 20000 && !bad; step++) {
        uint32_t what = rnd(100);
        fp_msg_t m;
        memset(&m, 0, sizeof m);
        if (what < 3) {
            session = (uint16_t)(1 + rnd(3));
            send_hello_v(1, (uint8_t)rnd(2), session,
                         host_seq & 1 ? FP_SCHEMA_HASH_1_1 : FP_SCHEMA_HASH_1_0);
            /* (a hash that is not the minor's is refused: the session stays as it was) */
        } else if (what < 6) {
            m.config.rate_hz = 100;
            m.config.t1_stale_ms = (uint16_t)(5 + rnd(20));
            m.config.t2_watchdog_ms = (uint16_t)(m.config.t1_stale_ms + 1 + rnd(40));
            m.config.pwm_period_ms = 20;
            m.config.debounce_ms = 5;
            send_msg(FP_CONFIG, session, &m);
        } else if (what < 12) {
            send_empty(FP_ARM, session);
        } else if (what < 14) {
            send_empty(FP_DISARM, session);
        } else if (what < 15) {
            send_empty(FP_ESTOP, session);
        } else if (what < 40) {
            run_for_us(100u * (1u + rnd(what < 20 ? 400 : 30)));
        } else {
            uint16_t sess = rnd(8) ? session : (uint16_t)(1 + rnd(4));
            uint16_t seq = rnd(6) ? host_seq : (uint16_t)(host_seq - 1u - rnd(3));
            for (int i = 0; i < 16; i++) {
                m.cmd.valves.mode[i] = (uint8_t)(rnd(40) ? rnd(3) : 3);
                m.cmd.valves.duty[i] = (uint8_t)(rnd(40) ? rnd(101) : 101 + rnd(100));
            }
            uint8_t body[FP_MTU];
            uint8_t n = fp_encode_body(FP_CMD, sess, seq, &m, body);
            uint32_t crc = fp_crc32c(body, n, 0);
            for (int i = 0; i < 4; i++) {
                body[n++] = (uint8_t)(crc >> (8 * i));
            }
            host_seq++;
            /* between two steps of the shell, or after a long one (the main loop has not
             * polled the watchdog since, and the receive interrupt does not wait for it) */
            now += rnd(3) ? rnd(50) : rnd(60000);
            const uint8_t *block = fp_device_cmd_block(&dev, body, n, (uint32_t)now);
            uint32_t mask;
            int fast = block && fp_pwm_mask_block(block, 0, &mask);
            uint16_t before_seq = dev.cmd_seq;
            uint64_t before_t = dev.cmd_t_us;
            fp_device_rx_frame(&dev, FP_ST_OK, body, n, now);
            int applied = dev.state == FP_ARMED && dev.cmd_seq == seq && dev.cmd_t_us == now &&
                          (dev.cmd_seq != before_seq || dev.cmd_t_us != before_t);
            checked++;
            applied_n += applied;
            refused_n += !applied;
            if (fast != applied) {
                bad = 1;
                CHECK(0, "step %d: fast path says %d, the core %s the CMD (state %d, seq %u)",
                      step, fast, applied ? "applied" : "refused", dev.state, seq);
            }
        }
    }
    CHECK(checked > 5000 && applied_n > 500 && refused_n > 500,
          "a useful mix: %d checked, %d applied, %d refused", checked, applied_n, refused_n);
}

int main(void) {
    RUN(test_device_boots_safe_without_session_and_streams_nothing);
    RUN(test_messages_before_hello_get_no_session_except_ping_and_estop);
    RUN(test_hello_answers_caps_and_starts_streaming_at_the_default_rate);
    RUN(test_hello_with_another_major_or_schema_or_session_zero_is_refused);
    RUN(test_config_is_validated_and_names_the_bad_field);
    RUN(test_nothing_actuates_before_arm_and_a_valid_cmd_applies_at_once);
    RUN(test_old_or_foreign_cmds_are_rejected_without_reply);
    RUN(test_watchdog_goes_stale_after_t1_and_latched_safe_after_t2);
    RUN(test_estop_latches_from_any_state_and_only_arm_or_hello_leave_it);
    RUN(test_late_flag_counts_samples_without_a_valid_cmd);
    RUN(test_corrupt_frames_are_counted_and_never_actuate);
    RUN(test_device_header_seq_counts_every_frame_sent);
    RUN(test_disarm_returns_to_configured_with_safe_outputs);
    RUN(test_disarm_in_latched_safe_keeps_the_fault_visible_until_arm);
    RUN(test_a_1_1_session_streams_compact_samples_and_full_ones_when_due);
    RUN(test_counters_ext_answers_in_1_1_and_get_state_is_unknown_in_1_0);
    RUN(test_the_link_budget_matches_the_golden_rows_and_bounds_config);
    RUN(test_a_full_transmit_buffer_drops_states_counted_never_a_command);
    RUN(test_pwm_duty_is_the_on_fraction_and_coils_never_both_on);
    RUN(test_pwm_change_applies_at_once_keeping_the_phase);
    RUN(test_the_immediate_mask_of_a_command_equals_its_plan);
    RUN(test_debounce_needs_consecutive_samples);
    RUN(test_the_fast_command_check_agrees_with_the_core);
    printf("device: %d passed, %d failed\n", tl_passed, tl_failed);
    return tl_failed ? 1 : 0;
}
