/* test_codec.c - the C codec against the golden vectors (protocol 1.0 and 1.1), plus fault
 * injection and fuzz of the incremental decoder (differential: against the all-at-once
 * block decoder). */
#include "../fp_codec.h"
#include "testlib.h"

static int type_by_name(const char *name) {
    static const struct {
        const char *name;
        int type;
    } names[] = {{"HELLO", FP_HELLO},   {"CONFIG", FP_CONFIG}, {"ARM", FP_ARM},
                 {"DISARM", FP_DISARM}, {"ESTOP", FP_ESTOP},   {"CMD", FP_CMD},
                 {"PING", FP_PING},     {"GET_COUNTERS", FP_GET_COUNTERS},
                 {"CAPS", FP_CAPS},     {"ACK", FP_ACK},       {"STATE", FP_STATE},
                 {"COUNTERS", FP_COUNTERS}, {"PONG", FP_PONG}, {"ERROR", FP_ERROR},
                 {"GET_STATE", FP_GET_STATE}, {"STATE_COMPACT", FP_STATE_COMPACT},
                 {"COUNTERS_EXT", FP_COUNTERS_EXT}};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        if (strcmp(names[i].name, name) == 0) {
            return names[i].type;
        }
    }
    return -1;
}

/* Fields as integers in wire order (generate.py `flat`) <-> the C message structs. */
static int flat_to_msg(int type, const uint64_t *v, int n, fp_msg_t *m) {
    int k = 0;
#define NEXT() (k < n ? v[k++] : (k++, 0))
    memset(m, 0, sizeof *m);
    switch (type) {
    case FP_HELLO:
        m->hello.proto_major = (uint8_t)NEXT();
        m->hello.proto_minor = (uint8_t)NEXT();
        m->hello.session = (uint16_t)NEXT();
        m->hello.schema_hash = (uint32_t)NEXT();
        break;
    case FP_CAPS: {
        fp_caps_t *c = &m->caps;
        c->proto_major = (uint8_t)NEXT();
        c->proto_minor = (uint8_t)NEXT();
        c->fw_major = (uint8_t)NEXT();
        c->fw_minor = (uint8_t)NEXT();
        c->fw_patch = (uint8_t)NEXT();
        c->reset_cause = (uint8_t)NEXT();
        c->n_valves = (uint8_t)NEXT();
        c->n_adc = (uint8_t)NEXT();
        c->n_di = (uint8_t)NEXT();
        c->adc_bits = (uint8_t)NEXT();
        c->max_rate_hz = (uint16_t)NEXT();
        c->mtu = (uint16_t)NEXT();
        c->schema_hash = (uint32_t)NEXT();
        c->boot_count = (uint32_t)NEXT();
        break;
    }
    case FP_CONFIG:
        m->config.rate_hz = (uint16_t)NEXT();
        m->config.t1_stale_ms = (uint16_t)NEXT();
        m->config.t2_watchdog_ms = (uint16_t)NEXT();
        m->config.pwm_period_ms = (uint16_t)NEXT();
        m->config.debounce_ms = (uint8_t)NEXT();
        for (int i = 0; i < 16; i++) {
            m->config.safe_modes[i] = (uint8_t)NEXT();
        }
        break;
    case FP_ARM:
    case FP_DISARM:
    case FP_ESTOP:
    case FP_GET_COUNTERS:
    case FP_GET_STATE:
        break;
    case FP_STATE_COMPACT: {
        fp_compact_t *c = &m->compact;
        c->t_us24 = (uint32_t)NEXT();
        c->seq8 = (uint8_t)NEXT();
        for (int i = 0; i < 16; i++) {
            c->adc[i] = (uint16_t)NEXT();
        }
        c->di = (uint16_t)NEXT();
        c->state = (uint8_t)NEXT();
        c->flags = (uint8_t)NEXT();
        c->safe_out = (uint8_t)NEXT();
        c->cmd_seq = (uint16_t)NEXT();
        c->cmd_age_us = (uint16_t)NEXT();
        c->digest = (uint16_t)NEXT();
        break;
    }
    case FP_CMD:
        m->cmd.answers = (uint32_t)NEXT();
        for (int i = 0; i < 16; i++) {
            m->cmd.valves.mode[i] = (uint8_t)NEXT();
        }
        for (int i = 0; i < 16; i++) {
            m->cmd.valves.duty[i] = (uint8_t)NEXT();
        }
        break;
    case FP_PING:
        m->ping.host_t_us = NEXT();
        break;
    case FP_STATE: {
        fp_state_t *s = &m->state;
        s->t_us = NEXT();
        s->sample_seq = (uint32_t)NEXT();
        for (int i = 0; i < 16; i++) {
            s->adc[i] = (uint16_t)NEXT();
        }
        s->di = (uint16_t)NEXT();
        s->cmd_seq = (uint16_t)NEXT();
        s->cmd_t_us = NEXT();
        for (int i = 0; i < 16; i++) {
            s->applied.mode[i] = (uint8_t)NEXT();
        }
        for (int i = 0; i < 16; i++) {
            s->applied.duty[i] = (uint8_t)NEXT();
        }
        s->state = (uint8_t)NEXT();
        s->flags = (uint8_t)NEXT();
        break;
    }
    case FP_ACK:
        m->ack.ref_type = (uint8_t)NEXT();
        m->ack.ref_seq = (uint16_t)NEXT();
        m->ack.status = (uint8_t)NEXT();
        break;
    case FP_COUNTERS:
    case FP_COUNTERS_EXT: {
        uint32_t *c[11] = {&m->counters.frames_rx,     &m->counters.frames_tx,
                           &m->counters.crc_errors,    &m->counters.framing_errors,
                           &m->counters.seq_gaps,      &m->counters.late_cmds,
                           &m->counters.wdt_trips,     &m->counters.rx_overflows,
                           &m->counters.rejected_cmds, &m->counters.worst_loop_us,
                           &m->counters.tx_dropped};
        for (int i = 0; i < (type == FP_COUNTERS ? 10 : 11); i++) {
            *c[i] = (uint32_t)NEXT();
        }
        break;
    }
    case FP_PONG:
        m->pong.host_t_us = NEXT();
        m->pong.device_rx_us = NEXT();
        m->pong.device_tx_us = NEXT();
        break;
    case FP_ERROR:
        m->error.code = (uint8_t)NEXT();
        m->error.ref_type = (uint8_t)NEXT();
        while (k < n && m->error.text_len < FP_ERROR_TEXT_MAX) {
            m->error.text[m->error.text_len++] = (char)NEXT();
        }
        break;
    default:
        return -1;
    }
#undef NEXT
    return k;
}

static void test_crc_vectors(void) {
    FILE *f = tl_open_vectors("crc.json");
    tl_line_t l;
    int count = 0;
    while (tl_next_object(f, &l)) {
        char hex[4096], name[128];
        uint8_t data[2048];
        uint64_t want;
        tl_get_str(&l, "name", name, sizeof name);
        tl_get_str(&l, "data_hex", hex, sizeof hex);
        tl_get_u64(&l, "crc32c", &want);
        size_t n = tl_unhex(hex, data, sizeof data);
        uint32_t got = fp_crc32c(data, n, 0);
        CHECK(got == want, "%s: crc 0x%08X want 0x%08llX", name, got, (unsigned long long)want);
        count++;
    }
    fclose(f);
    CHECK(count >= 2, "only %d crc vectors", count);
    CHECK(fp_crc32c((const uint8_t *)"123456789", 9, 0) == 0xE3069283UL, "check value");
    /* continuing a CRC equals one pass */
    CHECK(fp_crc32c((const uint8_t *)"6789", 4, fp_crc32c((const uint8_t *)"12345", 5, 0)) ==
              0xE3069283UL,
          "continued crc");
}

static void test_cobs_vectors(void) {
    FILE *f = tl_open_vectors("cobs.json");
    tl_line_t l;
    int count = 0;
    while (tl_next_object(f, &l)) {
        char rawhex[2048], cobshex[2048], name[128];
        uint8_t raw[1024], want[1024], got[1100];
        tl_get_str(&l, "name", name, sizeof name);
        tl_get_str(&l, "raw_hex", rawhex, sizeof rawhex);
        tl_get_str(&l, "cobs_hex", cobshex, sizeof cobshex);
        size_t nr = tl_unhex(rawhex, raw, sizeof raw);
        size_t nc = tl_unhex(cobshex, want, sizeof want);
        size_t ne = fp_cobs_encode(raw, nr, got);
        CHECK(ne == nc && memcmp(got, want, nc) == 0, "%s: encode differs", name);
        uint8_t back[1024];
        int nd = fp_cobs_decode(want, nc, back, sizeof back);
        CHECK(nd == (int)nr && memcmp(back, raw, nr) == 0, "%s: decode differs (%d)", name, nd);
        count++;
    }
    fclose(f);
    CHECK(count >= 5, "only %d cobs vectors", count);
}

static void check_schema(const char *file, uint32_t want) {
    FILE *f = tl_open_vectors(file);
    tl_line_t l;
    char text[4096] = "";
    uint64_t hash = 0;
    while (fgets(l.line, sizeof l.line, f)) {
        char buf[4096];
        uint64_t h;
        if (tl_get_str(&l, "schema_text", buf, sizeof buf)) {
            strcpy(text, buf);
        }
        if (tl_get_u64(&l, "schema_hash", &h)) {
            hash = h;
        }
    }
    fclose(f);
    CHECK(hash == want, "%s: schema hash 0x%08llX", file, (unsigned long long)hash);
    CHECK(fp_crc32c((const uint8_t *)text, strlen(text), 0) == want, "%s: crc of text", file);
}

static void test_schema_hashes_match_the_schema_texts(void) {
    check_schema("schema.json", FP_SCHEMA_HASH_1_0);
    check_schema("schema_1_1.json", FP_SCHEMA_HASH_1_1);
    CHECK(FP_SCHEMA_HASH == FP_SCHEMA_HASH_1_1, "the newest schema is 1.1");
}

static int check_message_vectors(const char *file) {
    FILE *f = tl_open_vectors(file);
    tl_line_t l;
    int count = 0;
    while (tl_next_object(f, &l)) {
        char name[128], tname[32], phex[512], fhex[512];
        uint64_t flat[128], session, seq;
        uint8_t payload[256], frame[256], out[FP_MAX_ENCODED + 8];
        tl_get_str(&l, "name", name, sizeof name);
        tl_get_str(&l, "type", tname, sizeof tname);
        tl_get_u64(&l, "session", &session);
        tl_get_u64(&l, "seq", &seq);
        int nflat = tl_get_list(&l, "flat", flat, 128);
        tl_get_str(&l, "payload_hex", phex, sizeof phex);
        tl_get_str(&l, "frame_hex", fhex, sizeof fhex);
        size_t np = tl_unhex(phex, payload, sizeof payload);
        size_t nf = tl_unhex(fhex, frame, sizeof frame);
        int type = type_by_name(tname);
        CHECK(type > 0, "%s: type %s", name, tname);
        fp_msg_t m;
        CHECK(flat_to_msg(type, flat, nflat, &m) == nflat, "%s: flat length %d", name, nflat);
        uint8_t pl[FP_MAX_PAYLOAD];
        int n = fp_payload_pack((uint8_t)type, &m, pl);
        CHECK(n == (int)np && memcmp(pl, payload, np) == 0, "%s: payload differs", name);
        uint8_t e = fp_encode((uint8_t)type, (uint16_t)session, (uint16_t)seq, &m, out);
        CHECK(e == nf && memcmp(out, frame, nf) == 0, "%s: frame differs", name);
        /* decode the frame_hex block (without delimiter) back to the same fields */
        fp_frame_t fr;
        fp_status_t st = fp_decode_block(frame, nf - 1, &fr);
        CHECK(st == FP_ST_OK, "%s: decode status %d", name, st);
        if (st == FP_ST_OK) {
            CHECK(fr.type == type && fr.session == session && fr.seq == seq, "%s: header", name);
            uint8_t re[FP_MAX_PAYLOAD];
            int n2 = fp_payload_pack(fr.type, &fr.msg, re);
            CHECK(n2 == (int)np && memcmp(re, payload, np) == 0, "%s: decoded fields", name);
            fp_msg_t want;
            flat_to_msg(type, flat, nflat, &want);
            uint8_t w[FP_MAX_PAYLOAD];
            fp_payload_pack((uint8_t)type, &want, w);
            CHECK(memcmp(w, re, np) == 0, "%s: round trip", name);
        }
        /* and through the streaming decoder */
        fp_decoder_t d;
        fp_decoder_init(&d);
        int got = 0;
        for (size_t i = 0; i < nf; i++) {
            fp_status_t s2 = fp_decoder_push(&d, frame[i], &fr);
            if (i + 1 < nf) {
                CHECK(s2 == FP_ST_PENDING, "%s: early status at %zu", name, i);
            } else {
                got = s2 == FP_ST_OK;
            }
        }
        CHECK(got, "%s: streaming decode", name);
        count++;
    }
    fclose(f);
    return count;
}

static void test_every_message_vector_encodes_and_decodes_bit_exactly(void) {
    int n10 = check_message_vectors("messages.json");
    int n11 = check_message_vectors("messages_1_1.json");
    CHECK(n10 >= 20 && n11 >= 8, "only %d + %d message vectors", n10, n11);
}

static fp_status_t expected_status(const char *reason, int *alt) {
    *alt = -1;
    if (!strcmp(reason, "crc")) return FP_ST_CRC;
    if (!strcmp(reason, "cobs")) {
        *alt = FP_ST_SHORT;
        return FP_ST_COBS;
    }
    if (!strcmp(reason, "type")) return FP_ST_TYPE;
    if (!strcmp(reason, "version")) return FP_ST_VERSION;
    if (!strcmp(reason, "payload")) return FP_ST_PAYLOAD;
    if (!strcmp(reason, "oversize")) return FP_ST_OVERSIZE;
    return FP_ST_OK;
}

/* A known-good frame to check resynchronisation after garbage. */
static uint8_t good_frame[FP_MAX_ENCODED];
static uint8_t good_len;

static void make_good_frame(void) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    m.ping.host_t_us = 0x0123456789ABCDEFULL;
    good_len = fp_encode(FP_PING, 7, 99, &m, good_frame);
}

/* Feed bytes, then the good frame; returns statuses seen (bitmask) and whether the good
 * frame was decoded intact. */
static unsigned feed_then_good(fp_decoder_t *d, const uint8_t *data, size_t n, int *good) {
    unsigned seen = 0;
    fp_frame_t fr;
    for (size_t i = 0; i < n; i++) {
        fp_status_t s = fp_decoder_push(d, data[i], &fr);
        seen |= 1u << s;
    }
    *good = 0;
    /* a delimiter first, as a sender does after garbage: ends any partial frame */
    seen |= 1u << fp_decoder_push(d, 0, &fr);
    for (uint8_t i = 0; i < good_len; i++) {
        fp_status_t s = fp_decoder_push(d, good_frame[i], &fr);
        if (s == FP_ST_OK) {
            *good = fr.type == FP_PING && fr.session == 7 && fr.seq == 99 &&
                    fr.msg.ping.host_t_us == 0x0123456789ABCDEFULL;
        }
    }
    return seen;
}

static int check_corrupt_vectors(const char *file) {
    FILE *f = tl_open_vectors(file);
    tl_line_t l;
    int count = 0;
    make_good_frame();
    while (tl_next_object(f, &l)) {
        char name[128], hex[1024], reason[32];
        uint8_t frame[512];
        tl_get_str(&l, "name", name, sizeof name);
        tl_get_str(&l, "frame_hex", hex, sizeof hex);
        tl_get_str(&l, "reason", reason, sizeof reason);
        size_t n = tl_unhex(hex, frame, sizeof frame);
        int alt;
        fp_status_t want = expected_status(reason, &alt);
        fp_decoder_t d;
        fp_decoder_init(&d);
        fp_frame_t fr;
        unsigned seen = 0;
        for (size_t i = 0; i < n; i++) {
            seen |= 1u << fp_decoder_push(&d, frame[i], &fr);
        }
        CHECK(!(seen & (1u << FP_ST_OK)), "%s: decoded a corrupt frame", name);
        CHECK((seen & (1u << want)) || (alt >= 0 && (seen & (1u << alt))),
              "%s: reason %s not reported (seen 0x%x)", name, reason, seen);
        int good;
        feed_then_good(&d, NULL, 0, &good);
        CHECK(good, "%s: no resync", name);
        count++;
    }
    fclose(f);
    return count;
}

static void test_corrupt_vectors_are_dropped_with_the_right_reason(void) {
    int n10 = check_corrupt_vectors("corrupt.json");
    int n11 = check_corrupt_vectors("corrupt_1_1.json");
    CHECK(n10 >= 10 && n11 >= 4, "only %d + %d corrupt vectors", n10, n11);
}

/* Every message vector, truncated at every offset and with every bit flipped: dropped,
 * and the next good frame decodes. */
static long truncations_and_flips(const char *file) {
    FILE *f = tl_open_vectors(file);
    tl_line_t l;
    long cases = 0;
    make_good_frame();
    while (tl_next_object(f, &l)) {
        char name[128], fhex[512];
        uint8_t frame[256], buf[256];
        tl_get_str(&l, "name", name, sizeof name);
        tl_get_str(&l, "frame_hex", fhex, sizeof fhex);
        size_t nf = tl_unhex(fhex, frame, sizeof frame);
        for (size_t cut = 0; cut + 1 < nf; cut++) {
            fp_decoder_t d;
            fp_decoder_init(&d);
            int good;
            unsigned seen = feed_then_good(&d, frame, cut, &good);
            CHECK(!(seen & (1u << FP_ST_OK)), "%s: truncated at %zu decoded", name, cut);
            CHECK(good, "%s: no resync after truncation at %zu", name, cut);
            cases++;
        }
        for (size_t i = 0; i + 1 < nf; i++) {
            for (int b = 0; b < 8; b++) {
                memcpy(buf, frame, nf);
                buf[i] ^= (uint8_t)(1u << b);
                fp_decoder_t d;
                fp_decoder_init(&d);
                int good;
                unsigned seen = feed_then_good(&d, buf, nf, &good);
                CHECK(!(seen & (1u << FP_ST_OK)), "%s: flip %zu.%d decoded", name, i, b);
                CHECK(good, "%s: no resync after flip %zu.%d", name, i, b);
                cases++;
            }
        }
    }
    fclose(f);
    return cases;
}

static void test_every_truncation_and_bit_flip_is_dropped_and_resynchronised(void) {
    long cases = truncations_and_flips("messages.json") + truncations_and_flips("messages_1_1.json");
    CHECK(cases > 8000, "only %ld fault cases", cases);
}

static uint32_t rng_state = 0x12345678u;
static uint32_t xorshift(void) {
    uint32_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return rng_state = x;
}

static void test_random_bytes_never_crash_and_the_stream_resynchronises(void) {
    make_good_frame();
    fp_decoder_t d;
    fp_decoder_init(&d);
    uint8_t chunk[512];
    for (int round = 0; round < 2000; round++) {
        size_t n = xorshift() % sizeof chunk;
        for (size_t i = 0; i < n; i++) {
            uint32_t r = xorshift();
            /* sometimes long runs without a zero, sometimes many zeros */
            chunk[i] = (round & 1) ? (uint8_t)(r | 1u) : (uint8_t)(r % 7u == 0 ? 0 : r);
        }
        int good;
        feed_then_good(&d, chunk, n, &good);
        CHECK(good, "round %d: no resync", round);
        /* random blocks straight into the block decoder too */
        fp_frame_t fr;
        (void)fp_decode_block(chunk, n, &fr);
    }
}

/* Differential fuzz: on random streams the incremental decoder gives, frame for frame,
 * what the all-at-once block decoder gives on the same blocks (status and fields). */
static void test_the_incremental_decoder_agrees_with_the_block_decoder(void) {
    make_good_frame();
    uint8_t stream[600];
    long frames = 0, good = 0;
    for (int round = 0; round < 4000; round++) {
        size_t n = 0;
        while (n + FP_MAX_ENCODED + 8 < sizeof stream) { /* good frames, mutated */
            fp_msg_t m;
            memset(&m, 0, sizeof m);
            uint8_t type = (xorshift() & 1) ? FP_STATE_COMPACT : FP_CMD;
            if (type == FP_CMD) {
                m.cmd.answers = xorshift();
                for (int i = 0; i < 16; i++) {
                    m.cmd.valves.mode[i] = (uint8_t)(xorshift() % 3u);
                    m.cmd.valves.duty[i] = (uint8_t)(xorshift() % 101u);
                }
            } else {
                for (int i = 0; i < 16; i++) {
                    m.compact.adc[i] = (uint16_t)(xorshift() & 1023u);
                }
                m.compact.t_us24 = xorshift() & 0xFFFFFFu;
                m.compact.digest = (uint16_t)xorshift();
            }
            uint8_t len = fp_encode(type, (uint16_t)xorshift(), (uint16_t)xorshift(), &m,
                                    stream + n);
            switch (xorshift() % 6u) {
            case 0: /* a flipped bit */
                stream[n + xorshift() % (len - 1u)] ^= (uint8_t)(1u << (xorshift() & 7u));
                break;
            case 1: /* truncated */
                len = (uint8_t)(1u + xorshift() % (len - 1u));
                stream[n + len - 1u] = 0;
                break;
            case 2: /* random bytes instead */
                for (uint8_t i = 0; i + 1u < len; i++) {
                    stream[n + i] = (uint8_t)xorshift();
                }
                break;
            default:
                break;
            }
            n += len;
        }
        stream[n++] = 0;
        fp_decoder_t d;
        fp_decoder_init(&d);
        size_t start = 0;
        for (size_t i = 0; i < n; i++) {
            fp_frame_t a, b;
            fp_status_t sa = fp_decoder_push(&d, stream[i], &a);
            if (stream[i] != 0) {
                CHECK(sa == FP_ST_PENDING || sa == FP_ST_OVERSIZE, "round %d: %d mid-frame",
                      round, sa);
                continue;
            }
            size_t blen = i - start;
            start = i + 1;
            if (blen == 0) {
                CHECK(sa == FP_ST_PENDING, "round %d: idle delimiter gave %d", round, sa);
                continue;
            }
            fp_status_t sb = fp_decode_block(stream + i - blen, blen, &b);
            frames++;
            if (sb == FP_ST_OVERSIZE) {
                CHECK(sa == FP_ST_PENDING, "round %d: oversize then %d", round, sa);
                continue;
            }
            int same = sa == sb || (sa == FP_ST_SHORT && sb == FP_ST_COBS) ||
                       (sa == FP_ST_COBS && sb == FP_ST_SHORT);
            CHECK(same, "round %d: incremental %d, block %d", round, sa, sb);
            if (sa == FP_ST_OK && sb == FP_ST_OK) {
                uint8_t pa[FP_MAX_PAYLOAD], pb[FP_MAX_PAYLOAD];
                int na = fp_payload_pack(a.type, &a.msg, pa);
                int nb = fp_payload_pack(b.type, &b.msg, pb);
                CHECK(a.type == b.type && a.session == b.session && a.seq == b.seq &&
                          na == nb && memcmp(pa, pb, (size_t)na) == 0,
                      "round %d: frames differ", round);
                good++;
            }
        }
    }
    CHECK(frames > 20000 && good > 5000, "only %ld frames, %ld good", frames, good);
}

/* Packing a sample's compact frame straight from it equals fp_compact_of + fp_encode. */
static void test_the_direct_compact_packer_equals_the_generic_one(void) {
    for (uint32_t r = 0; r < 500; r++) {
        fp_state_t s;
        memset(&s, 0, sizeof s);
        s.t_us = ((uint64_t)xorshift() << 20) ^ xorshift();
        s.cmd_t_us = s.t_us - (xorshift() % 3u == 0 ? xorshift() : xorshift() % 70000u);
        s.sample_seq = xorshift();
        for (int i = 0; i < 16; i++) {
            s.adc[i] = (uint16_t)(xorshift() & 1023u);
        }
        s.di = (uint16_t)(xorshift() & 0xFFFu);
        s.cmd_seq = (uint16_t)xorshift();
        s.state = (uint8_t)(xorshift() & 3u);
        s.flags = (uint8_t)(xorshift() & 0x3Fu);
        uint8_t safe = (uint8_t)(xorshift() & 1u);
        uint16_t digest = (uint16_t)xorshift();
        fp_msg_t m;
        fp_compact_of(&s, safe, digest, &m.compact);
        uint8_t a[FP_MTU], b[FP_MTU];
        uint8_t na = fp_encode_body(FP_STATE_COMPACT, 3, (uint16_t)r, &m, a);
        uint8_t nb = fp_encode_compact_body(&s, safe, digest, 3, (uint16_t)r, b);
        CHECK(na == nb && memcmp(a, b, na) == 0, "round %u differs", r);
    }
}

static void test_a_compact_state_packs_ten_bit_channels_and_the_flag_word(void) {
    fp_msg_t m;
    memset(&m, 0, sizeof m);
    m.compact.adc[0] = 1;
    m.compact.adc[1] = 0x3FF;
    m.compact.adc[15] = 0x201;
    m.compact.di = 0xABC;
    m.compact.state = FP_STALE;
    m.compact.flags = 0x3F;
    m.compact.safe_out = 1;
    uint8_t p[FP_MAX_PAYLOAD];
    CHECK(fp_payload_pack(FP_STATE_COMPACT, &m, p) == 33, "33 bytes");
    CHECK(p[4] == 1 && p[5] == 0xFC && p[6] == 0x0F, "channels 0 and 1: %02x %02x %02x", p[4],
          p[5], p[6]);
    CHECK(p[22] == 0x40 && p[23] == 0x80, "channel 15: %02x %02x", p[22], p[23]);
    CHECK(p[24] == 0xBC && p[25] == (0x0A | 0x30 | 0xC0) && p[26] == (0x0F | 0x10),
          "word %02x %02x %02x", p[24], p[25], p[26]);
    fp_msg_t back;
    memset(&back, 0, sizeof back);
    CHECK(fp_payload_unpack(FP_STATE_COMPACT, p, 33, &back) == FP_ST_OK &&
              memcmp(&back.compact, &m.compact, sizeof m.compact) == 0,
          "round trip");
    p[26] |= 0x20;
    CHECK(fp_payload_unpack(FP_STATE_COMPACT, p, 33, &back) == FP_ST_PAYLOAD, "reserved bit");
    fp_valves_t v;
    memset(&v, 0, sizeof v);
    uint8_t block[20] = {0};
    CHECK(fp_valve_digest(&v) == (uint16_t)fp_crc32c(block, 20, 0), "digest of LOCKED");
}

int main(void) {
    RUN(test_crc_vectors);
    RUN(test_cobs_vectors);
    RUN(test_schema_hashes_match_the_schema_texts);
    RUN(test_every_message_vector_encodes_and_decodes_bit_exactly);
    RUN(test_corrupt_vectors_are_dropped_with_the_right_reason);
    RUN(test_every_truncation_and_bit_flip_is_dropped_and_resynchronised);
    RUN(test_random_bytes_never_crash_and_the_stream_resynchronises);
    RUN(test_the_incremental_decoder_agrees_with_the_block_decoder);
    RUN(test_a_compact_state_packs_ten_bit_channels_and_the_flag_word);
    RUN(test_the_direct_compact_packer_equals_the_generic_one);
    printf("codec: %d passed, %d failed\n", tl_passed, tl_failed);
    return tl_failed ? 1 : 0;
}
