/* fp_codec.c - COBS, CRC-32C, payload layouts and framing (spec.md sections 2-4). */
#include "fp_codec.h"

#include <string.h>

/* CRC-32C table, reflected polynomial 0x82F63B78, as a list: X(entry) for each. */
#define FP_CRC_TABLE(X) \
    X(0x00000000UL) X(0xF26B8303UL) X(0xE13B70F7UL) X(0x1350F3F4UL) X(0xC79A971FUL) \
    X(0x35F1141CUL) X(0x26A1E7E8UL) X(0xD4CA64EBUL) X(0x8AD958CFUL) X(0x78B2DBCCUL) \
    X(0x6BE22838UL) X(0x9989AB3BUL) X(0x4D43CFD0UL) X(0xBF284CD3UL) X(0xAC78BF27UL) \
    X(0x5E133C24UL) X(0x105EC76FUL) X(0xE235446CUL) X(0xF165B798UL) X(0x030E349BUL) \
    X(0xD7C45070UL) X(0x25AFD373UL) X(0x36FF2087UL) X(0xC494A384UL) X(0x9A879FA0UL) \
    X(0x68EC1CA3UL) X(0x7BBCEF57UL) X(0x89D76C54UL) X(0x5D1D08BFUL) X(0xAF768BBCUL) \
    X(0xBC267848UL) X(0x4E4DFB4BUL) X(0x20BD8EDEUL) X(0xD2D60DDDUL) X(0xC186FE29UL) \
    X(0x33ED7D2AUL) X(0xE72719C1UL) X(0x154C9AC2UL) X(0x061C6936UL) X(0xF477EA35UL) \
    X(0xAA64D611UL) X(0x580F5512UL) X(0x4B5FA6E6UL) X(0xB93425E5UL) X(0x6DFE410EUL) \
    X(0x9F95C20DUL) X(0x8CC531F9UL) X(0x7EAEB2FAUL) X(0x30E349B1UL) X(0xC288CAB2UL) \
    X(0xD1D83946UL) X(0x23B3BA45UL) X(0xF779DEAEUL) X(0x05125DADUL) X(0x1642AE59UL) \
    X(0xE4292D5AUL) X(0xBA3A117EUL) X(0x4851927DUL) X(0x5B016189UL) X(0xA96AE28AUL) \
    X(0x7DA08661UL) X(0x8FCB0562UL) X(0x9C9BF696UL) X(0x6EF07595UL) X(0x417B1DBCUL) \
    X(0xB3109EBFUL) X(0xA0406D4BUL) X(0x522BEE48UL) X(0x86E18AA3UL) X(0x748A09A0UL) \
    X(0x67DAFA54UL) X(0x95B17957UL) X(0xCBA24573UL) X(0x39C9C670UL) X(0x2A993584UL) \
    X(0xD8F2B687UL) X(0x0C38D26CUL) X(0xFE53516FUL) X(0xED03A29BUL) X(0x1F682198UL) \
    X(0x5125DAD3UL) X(0xA34E59D0UL) X(0xB01EAA24UL) X(0x42752927UL) X(0x96BF4DCCUL) \
    X(0x64D4CECFUL) X(0x77843D3BUL) X(0x85EFBE38UL) X(0xDBFC821CUL) X(0x2997011FUL) \
    X(0x3AC7F2EBUL) X(0xC8AC71E8UL) X(0x1C661503UL) X(0xEE0D9600UL) X(0xFD5D65F4UL) \
    X(0x0F36E6F7UL) X(0x61C69362UL) X(0x93AD1061UL) X(0x80FDE395UL) X(0x72966096UL) \
    X(0xA65C047DUL) X(0x5437877EUL) X(0x4767748AUL) X(0xB50CF789UL) X(0xEB1FCBADUL) \
    X(0x197448AEUL) X(0x0A24BB5AUL) X(0xF84F3859UL) X(0x2C855CB2UL) X(0xDEEEDFB1UL) \
    X(0xCDBE2C45UL) X(0x3FD5AF46UL) X(0x7198540DUL) X(0x83F3D70EUL) X(0x90A324FAUL) \
    X(0x62C8A7F9UL) X(0xB602C312UL) X(0x44694011UL) X(0x5739B3E5UL) X(0xA55230E6UL) \
    X(0xFB410CC2UL) X(0x092A8FC1UL) X(0x1A7A7C35UL) X(0xE811FF36UL) X(0x3CDB9BDDUL) \
    X(0xCEB018DEUL) X(0xDDE0EB2AUL) X(0x2F8B6829UL) X(0x82F63B78UL) X(0x709DB87BUL) \
    X(0x63CD4B8FUL) X(0x91A6C88CUL) X(0x456CAC67UL) X(0xB7072F64UL) X(0xA457DC90UL) \
    X(0x563C5F93UL) X(0x082F63B7UL) X(0xFA44E0B4UL) X(0xE9141340UL) X(0x1B7F9043UL) \
    X(0xCFB5F4A8UL) X(0x3DDE77ABUL) X(0x2E8E845FUL) X(0xDCE5075CUL) X(0x92A8FC17UL) \
    X(0x60C37F14UL) X(0x73938CE0UL) X(0x81F80FE3UL) X(0x55326B08UL) X(0xA759E80BUL) \
    X(0xB4091BFFUL) X(0x466298FCUL) X(0x1871A4D8UL) X(0xEA1A27DBUL) X(0xF94AD42FUL) \
    X(0x0B21572CUL) X(0xDFEB33C7UL) X(0x2D80B0C4UL) X(0x3ED04330UL) X(0xCCBBC033UL) \
    X(0xA24BB5A6UL) X(0x502036A5UL) X(0x4370C551UL) X(0xB11B4652UL) X(0x65D122B9UL) \
    X(0x97BAA1BAUL) X(0x84EA524EUL) X(0x7681D14DUL) X(0x2892ED69UL) X(0xDAF96E6AUL) \
    X(0xC9A99D9EUL) X(0x3BC21E9DUL) X(0xEF087A76UL) X(0x1D63F975UL) X(0x0E330A81UL) \
    X(0xFC588982UL) X(0xB21572C9UL) X(0x407EF1CAUL) X(0x532E023EUL) X(0xA145813DUL) \
    X(0x758FE5D6UL) X(0x87E466D5UL) X(0x94B49521UL) X(0x66DF1622UL) X(0x38CC2A06UL) \
    X(0xCAA7A905UL) X(0xD9F75AF1UL) X(0x2B9CD9F2UL) X(0xFF56BD19UL) X(0x0D3D3E1AUL) \
    X(0x1E6DCDEEUL) X(0xEC064EEDUL) X(0xC38D26C4UL) X(0x31E6A5C7UL) X(0x22B65633UL) \
    X(0xD0DDD530UL) X(0x0417B1DBUL) X(0xF67C32D8UL) X(0xE52CC12CUL) X(0x1747422FUL) \
    X(0x49547E0BUL) X(0xBB3FFD08UL) X(0xA86F0EFCUL) X(0x5A048DFFUL) X(0x8ECEE914UL) \
    X(0x7CA56A17UL) X(0x6FF599E3UL) X(0x9D9E1AE0UL) X(0xD3D3E1ABUL) X(0x21B862A8UL) \
    X(0x32E8915CUL) X(0xC083125FUL) X(0x144976B4UL) X(0xE622F5B7UL) X(0xF5720643UL) \
    X(0x07198540UL) X(0x590AB964UL) X(0xAB613A67UL) X(0xB831C993UL) X(0x4A5A4A90UL) \
    X(0x9E902E7BUL) X(0x6CFBAD78UL) X(0x7FAB5E8CUL) X(0x8DC0DD8FUL) X(0xE330A81AUL) \
    X(0x115B2B19UL) X(0x020BD8EDUL) X(0xF0605BEEUL) X(0x24AA3F05UL) X(0xD6C1BC06UL) \
    X(0xC5914FF2UL) X(0x37FACCF1UL) X(0x69E9F0D5UL) X(0x9B8273D6UL) X(0x88D28022UL) \
    X(0x7AB90321UL) X(0xAE7367CAUL) X(0x5C18E4C9UL) X(0x4F48173DUL) X(0xBD23943EUL) \
    X(0xF36E6F75UL) X(0x0105EC76UL) X(0x12551F82UL) X(0xE03E9C81UL) X(0x34F4F86AUL) \
    X(0xC69F7B69UL) X(0xD5CF889DUL) X(0x27A40B9EUL) X(0x79B737BAUL) X(0x8BDCB4B9UL) \
    X(0x988C474DUL) X(0x6AE7C44EUL) X(0xBE2DA0A5UL) X(0x4C4623A6UL) X(0x5F16D052UL) \
    X(0xAD7D5351UL)

#define FP_CRC_U32(v) v,
const uint32_t fp_crc_table[256] FP_ROM = {FP_CRC_TABLE(FP_CRC_U32)};

#if defined(__AVR__)
/* The AVR loop: the table split into four byte planes, 256-aligned in flash (below 64 KiB:
 * lpm reaches it), so that the index needs no arithmetic: 26 cycles a byte instead of ~34
 * for the C loop, and no RAM. */
#define FP_CRC_B0(v) (uint8_t)((v) & 0xFFu),
#define FP_CRC_B1(v) (uint8_t)(((v) >> 8) & 0xFFu),
#define FP_CRC_B2(v) (uint8_t)(((v) >> 16) & 0xFFu),
#define FP_CRC_B3(v) (uint8_t)(((v) >> 24) & 0xFFu),
const uint8_t fp_crc_planes[4][256] FP_ROM __attribute__((aligned(256))) = {
    {FP_CRC_TABLE(FP_CRC_B0)},
    {FP_CRC_TABLE(FP_CRC_B1)},
    {FP_CRC_TABLE(FP_CRC_B2)},
    {FP_CRC_TABLE(FP_CRC_B3)},
};

void fp_crc_init(void) {}

uint32_t fp_crc32c(const uint8_t *data, size_t n, uint32_t crc) {
    uint32_t c = crc ^ 0xFFFFFFFFUL;
    if (n) {
        uint16_t count = (uint16_t)n;
        __asm__ __volatile__(
            "1:\n\t"
            "ld r30, X+\n\t"
            "eor r30, %A[c]\n\t"
            "mov r31, %[hi]\n\t"
            "lpm %A[c], Z\n\t"
            "eor %A[c], %B[c]\n\t"
            "inc r31\n\t"
            "lpm %B[c], Z\n\t"
            "eor %B[c], %C[c]\n\t"
            "inc r31\n\t"
            "lpm %C[c], Z\n\t"
            "eor %C[c], %D[c]\n\t"
            "inc r31\n\t"
            "lpm %D[c], Z\n\t"
            "subi %A[n], 1\n\t"
            "sbci %B[n], 0\n\t"
            "brne 1b\n\t"
            : [c] "+r"(c), [n] "+d"(count), "+x"(data)
            : [hi] "r"((uint8_t)((uint16_t)&fp_crc_planes[0][0] >> 8))
            : "r30", "r31", "memory");
    }
    return c ^ 0xFFFFFFFFUL;
}
#else
void fp_crc_init(void) {}

uint32_t fp_crc32c(const uint8_t *data, size_t n, uint32_t crc) {
    uint32_t c = crc ^ 0xFFFFFFFFUL;
    while (n--) {
        c = fp_crc_step(c, *data++);
    }
    return c ^ 0xFFFFFFFFUL;
}
#endif

size_t fp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    /* pointers, one branch a byte: the AVR encodes every frame it sends with this */
    uint8_t *code_at = out, *o = out + 1;
    uint8_t code = 1;
    while (n--) {
        uint8_t b = *in++;
        if (b) {
            *o++ = b;
            if (++code != 0xFF) {
                continue; /* the block goes on */
            }
        }
        *code_at = code; /* a zero, or 254 bytes: the block ends (a new one begins) */
        code_at = o++;
        code = 1;
    }
    *code_at = code;
    return (size_t)(o - out);
}

int fp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0;
    if (n == 0) {
        return -1;
    }
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) {
            return -1;
        }
        i++;
        for (uint8_t k = 1; k < code; k++) {
            uint8_t b = in[i++];
            if (b == 0) {
                return -1;
            }
            if (o >= cap) {
                return -2;
            }
            out[o++] = b;
        }
        if (code != 0xFF && i < n) {
            if (o >= cap) {
                return -2;
            }
            out[o++] = 0;
        }
    }
    return (int)o;
}

/* ------------------------------------------------------------------ little-endian */
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
/* the AVR and x86 are little-endian: a field is its memory image */
static uint8_t *put16(uint8_t *p, uint16_t v) {
    memcpy(p, &v, 2);
    return p + 2;
}
static uint8_t *put32(uint8_t *p, uint32_t v) {
    memcpy(p, &v, 4);
    return p + 4;
}
static uint8_t *put64(uint8_t *p, uint64_t v) {
    memcpy(p, &v, 8);
    return p + 8;
}
static uint16_t get16(const uint8_t *p) {
    uint16_t v;
    memcpy(&v, p, 2);
    return v;
}
static uint32_t get32(const uint8_t *p) {
    uint32_t v;
    memcpy(&v, p, 4);
    return v;
}
static uint64_t get64(const uint8_t *p) {
    uint64_t v;
    memcpy(&v, p, 8);
    return v;
}
#else
static uint8_t *put16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}
static uint8_t *put32(uint8_t *p, uint32_t v) {
    p = put16(p, (uint16_t)v);
    return put16(p, (uint16_t)(v >> 16));
}
static uint8_t *put64(uint8_t *p, uint64_t v) {
    p = put32(p, (uint32_t)v);
    return put32(p, (uint32_t)(v >> 32));
}
static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static uint32_t get32(const uint8_t *p) {
    return (uint32_t)get16(p) | ((uint32_t)get16(p + 2) << 16);
}
static uint64_t get64(const uint8_t *p) {
    return (uint64_t)get32(p) | ((uint64_t)get32(p + 4) << 32);
}
#endif

/* 16 two-bit modes, channel 0 in bits 0-1 (built byte by byte: no variable shifts,
 * which the AVR does one bit per instruction). */
static uint32_t pack_modes(const uint8_t *modes) {
    uint8_t b[4];
    for (uint8_t k = 0; k < 4; k++) {
        const uint8_t *m = modes + 4 * k;
        b[k] = (uint8_t)((m[0] & 3u) | ((m[1] & 3u) << 2) | ((m[2] & 3u) << 4) |
                         ((m[3] & 3u) << 6));
    }
    return get32(b);
}

/* 0 if every mode is lock/extend/contract.  Byte by byte, unrolled (a command's path). */
static uint8_t unpack_mode_bytes(const uint8_t *b, uint8_t *modes) {
    uint8_t bad = 0;
    for (uint8_t k = 0; k < 4; k++) {
        uint8_t v = *b++;
        bad |= (uint8_t)(v & (v >> 1) & 0x55u); /* a channel with both bits set: mode 3 */
        modes[0] = v & 3u;
        modes[1] = (v >> 2) & 3u;
        modes[2] = (v >> 4) & 3u;
        modes[3] = (uint8_t)(v >> 6);
        modes += 4;
    }
    return bad;
}

static int unpack_modes(uint32_t w, uint8_t *modes) {
    uint8_t b[4];
    put32(b, w);
    return unpack_mode_bytes(b, modes);
}

static uint8_t *put_valves(uint8_t *p, const fp_valves_t *v) {
    p = put32(p, pack_modes(v->mode));
    memcpy(p, v->duty, FP_N_VALVES);
    return p + FP_N_VALVES;
}

static int get_valves(const uint8_t *p, fp_valves_t *v) {
    uint8_t bad = unpack_mode_bytes(p, v->mode);
    const uint8_t *d = p + 4;
    for (uint8_t i = 0; i < FP_N_VALVES; i++) {
        uint8_t x = d[i];
        v->duty[i] = x;
        bad |= (uint8_t)(x > 100u);
    }
    return bad;
}

/* STATE_COMPACT: t_us24 u24 | seq8 u8 | adc 16 x 10 bits | word u24 (di 12, state 2,
 * flags 6, safe_out 1, 3 reserved zero bits) | cmd_seq u16 | cmd_age_us u16 | digest u16 */
static uint8_t *put_compact_fields(uint8_t *p, uint32_t t_us24, uint8_t seq8,
                                   const uint16_t *adc, uint16_t di, uint8_t state,
                                   uint8_t flags, uint8_t safe_out, uint16_t cmd_seq,
                                   uint16_t cmd_age_us, uint16_t digest) {
    p[0] = (uint8_t)t_us24;
    p[1] = (uint8_t)(t_us24 >> 8);
    p[2] = (uint8_t)(t_us24 >> 16);
    p[3] = seq8;
    p += 4;
    for (uint8_t k = 0; k < FP_N_ADC; k += 4, p += 5) { /* 4 channels in 5 bytes */
        const uint16_t *a = adc + k;
        p[0] = (uint8_t)a[0];
        p[1] = (uint8_t)((a[0] >> 8) & 3u) | (uint8_t)(a[1] << 2);
        p[2] = (uint8_t)((a[1] >> 6) & 15u) | (uint8_t)(a[2] << 4);
        p[3] = (uint8_t)((a[2] >> 4) & 63u) | (uint8_t)(a[3] << 6);
        p[4] = (uint8_t)(a[3] >> 2);
    }
    p[0] = (uint8_t)di;
    p[1] = (uint8_t)(((di >> 8) & 15u) | ((state & 3u) << 4) | ((flags & 3u) << 6));
    p[2] = (uint8_t)(((flags >> 2) & 15u) | ((safe_out & 1u) << 4));
    p = put16(p + 3, cmd_seq);
    p = put16(p, cmd_age_us);
    return put16(p, digest);
}

static uint8_t *put_compact(uint8_t *p, const fp_compact_t *c) {
    return put_compact_fields(p, c->t_us24, c->seq8, c->adc, c->di, c->state, c->flags,
                              c->safe_out, c->cmd_seq, c->cmd_age_us, c->digest);
}

uint8_t fp_encode_compact_body(const fp_state_t *s, uint8_t safe_out, uint16_t digest,
                               uint16_t session, uint16_t seq, uint8_t *body) {
    uint32_t age = (uint32_t)s->t_us - (uint32_t)s->cmd_t_us; /* (exact below 2^32 us) */
    if (s->t_us - s->cmd_t_us >= FP_CMD_AGE_UNKNOWN) {
        age = FP_CMD_AGE_UNKNOWN;
    }
    body[0] = FP_FRAME_VERSION;
    body[1] = FP_STATE_COMPACT;
    put16(body + 2, session);
    put16(body + 4, seq);
    put_compact_fields(body + FP_HEADER_SIZE, (uint32_t)s->t_us & 0xFFFFFFUL,
                       (uint8_t)s->sample_seq, s->adc, s->di, s->state, s->flags, safe_out,
                       s->cmd_seq, (uint16_t)age, digest);
    return FP_HEADER_SIZE + FP_COMPACT_SIZE;
}

/* 0 if the reserved bits are zero. */
static int get_compact(const uint8_t *p, fp_compact_t *c) {
    c->t_us24 = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16);
    c->seq8 = p[3];
    p += 4;
    for (uint8_t k = 0; k < FP_N_ADC; k += 4, p += 5) {
        uint16_t *a = c->adc + k;
        a[0] = (uint16_t)(p[0] | ((uint16_t)(p[1] & 3u) << 8));
        a[1] = (uint16_t)((p[1] >> 2) | ((uint16_t)(p[2] & 15u) << 6));
        a[2] = (uint16_t)((p[2] >> 4) | ((uint16_t)(p[3] & 63u) << 4));
        a[3] = (uint16_t)((p[3] >> 6) | ((uint16_t)p[4] << 2));
    }
    c->di = (uint16_t)(p[0] | ((uint16_t)(p[1] & 15u) << 8));
    c->state = (uint8_t)((p[1] >> 4) & 3u);
    c->flags = (uint8_t)((p[1] >> 6) | ((p[2] & 15u) << 2));
    c->safe_out = (uint8_t)((p[2] >> 4) & 1u);
    c->cmd_seq = get16(p + 3);
    c->cmd_age_us = get16(p + 5);
    c->digest = get16(p + 7);
    return (p[2] & 0xE0u) != 0;
}

uint16_t fp_valve_digest(const fp_valves_t *v) {
    uint8_t block[4 + FP_N_VALVES];
    put_valves(block, v);
    return (uint16_t)fp_crc32c(block, sizeof block, 0);
}

void fp_compact_of(const fp_state_t *s, uint8_t safe_out, uint16_t digest, fp_compact_t *c) {
    uint64_t age = s->t_us - s->cmd_t_us;
    c->t_us24 = (uint32_t)s->t_us & 0xFFFFFFUL;
    c->seq8 = (uint8_t)s->sample_seq;
    memcpy(c->adc, s->adc, sizeof c->adc);
    c->di = s->di;
    c->state = s->state;
    c->flags = s->flags;
    c->safe_out = safe_out;
    c->cmd_seq = s->cmd_seq;
    c->cmd_age_us = age >= FP_CMD_AGE_UNKNOWN ? FP_CMD_AGE_UNKNOWN : (uint16_t)age;
    c->digest = digest;
}

/* ------------------------------------------------------------------ payloads */
int fp_payload_size(uint8_t type) {
    switch (type) {
    case FP_HELLO: return 8;
    case FP_CONFIG: return 13;
    case FP_ARM:
    case FP_DISARM:
    case FP_ESTOP:
    case FP_GET_COUNTERS:
    case FP_GET_STATE: return 0;
    case FP_CMD: return 24;
    case FP_PING: return 8;
    case FP_CAPS: return 22;
    case FP_ACK: return 4;
    case FP_STATE: return 78;
    case FP_COUNTERS: return 4 * FP_N_COUNTERS;
    case FP_PONG: return 24;
    case FP_ERROR: return 2;
    case FP_STATE_COMPACT: return FP_COMPACT_SIZE;
    case FP_COUNTERS_EXT: return 4 * FP_N_COUNTERS_EXT;
    default: return -1;
    }
}

int fp_payload_pack(uint8_t type, const fp_msg_t *m, uint8_t *out) {
    uint8_t *p = out;
    switch (type) {
    case FP_HELLO:
        *p++ = m->hello.proto_major;
        *p++ = m->hello.proto_minor;
        p = put16(p, m->hello.session);
        p = put32(p, m->hello.schema_hash);
        break;
    case FP_CONFIG:
        p = put16(p, m->config.rate_hz);
        p = put16(p, m->config.t1_stale_ms);
        p = put16(p, m->config.t2_watchdog_ms);
        p = put16(p, m->config.pwm_period_ms);
        *p++ = m->config.debounce_ms;
        p = put32(p, pack_modes(m->config.safe_modes));
        break;
    case FP_ARM:
    case FP_DISARM:
    case FP_ESTOP:
    case FP_GET_COUNTERS:
    case FP_GET_STATE:
        break;
    case FP_CMD:
        p = put32(p, m->cmd.answers);
        p = put_valves(p, &m->cmd.valves);
        break;
    case FP_PING:
        p = put64(p, m->ping.host_t_us);
        break;
    case FP_CAPS: {
        const fp_caps_t *c = &m->caps;
        *p++ = c->proto_major;
        *p++ = c->proto_minor;
        *p++ = c->fw_major;
        *p++ = c->fw_minor;
        *p++ = c->fw_patch;
        *p++ = c->reset_cause;
        *p++ = c->n_valves;
        *p++ = c->n_adc;
        *p++ = c->n_di;
        *p++ = c->adc_bits;
        p = put16(p, c->max_rate_hz);
        p = put16(p, c->mtu);
        p = put32(p, c->schema_hash);
        p = put32(p, c->boot_count);
        break;
    }
    case FP_ACK:
        *p++ = m->ack.ref_type;
        p = put16(p, m->ack.ref_seq);
        *p++ = m->ack.status;
        break;
    case FP_STATE: {
        const fp_state_t *s = &m->state;
        p = put64(p, s->t_us);
        p = put32(p, s->sample_seq);
        for (uint8_t i = 0; i < FP_N_ADC; i++) {
            p = put16(p, s->adc[i]);
        }
        p = put16(p, s->di);
        p = put16(p, s->cmd_seq);
        p = put64(p, s->cmd_t_us);
        p = put_valves(p, &s->applied);
        *p++ = s->state;
        *p++ = s->flags;
        break;
    }
    case FP_COUNTERS:
    case FP_COUNTERS_EXT: {
        const fp_counters_t *cs = &m->counters;
        const uint32_t v[FP_N_COUNTERS_EXT] = {
            cs->frames_rx,   cs->frames_tx,     cs->crc_errors,    cs->framing_errors,
            cs->seq_gaps,    cs->late_cmds,     cs->wdt_trips,     cs->rx_overflows,
            cs->rejected_cmds, cs->worst_loop_us, cs->tx_dropped};
        uint8_t n = type == FP_COUNTERS ? FP_N_COUNTERS : FP_N_COUNTERS_EXT;
        for (uint8_t i = 0; i < n; i++) {
            p = put32(p, v[i]);
        }
        break;
    }
    case FP_STATE_COMPACT:
        p = put_compact(p, &m->compact);
        break;
    case FP_PONG:
        p = put64(p, m->pong.host_t_us);
        p = put64(p, m->pong.device_rx_us);
        p = put64(p, m->pong.device_tx_us);
        break;
    case FP_ERROR: {
        uint8_t n = m->error.text_len > FP_ERROR_TEXT_MAX ? FP_ERROR_TEXT_MAX : m->error.text_len;
        *p++ = m->error.code;
        *p++ = m->error.ref_type;
        memcpy(p, m->error.text, n);
        p += n;
        break;
    }
    default:
        return -1;
    }
    return (int)(p - out);
}

fp_status_t fp_payload_unpack(uint8_t type, const uint8_t *p, size_t n, fp_msg_t *m) {
    int size = fp_payload_size(type);
    if (size < 0) {
        return FP_ST_TYPE;
    }
    if (type == FP_ERROR) {
        if (n < 2 || n > 2 + FP_ERROR_TEXT_MAX) {
            return FP_ST_PAYLOAD;
        }
    } else if (n != (size_t)size) {
        return FP_ST_PAYLOAD;
    }
    switch (type) {
    case FP_HELLO:
        m->hello.proto_major = p[0];
        m->hello.proto_minor = p[1];
        m->hello.session = get16(p + 2);
        m->hello.schema_hash = get32(p + 4);
        break;
    case FP_CONFIG:
        m->config.rate_hz = get16(p);
        m->config.t1_stale_ms = get16(p + 2);
        m->config.t2_watchdog_ms = get16(p + 4);
        m->config.pwm_period_ms = get16(p + 6);
        m->config.debounce_ms = p[8];
        if (unpack_modes(get32(p + 9), m->config.safe_modes)) {
            return FP_ST_PAYLOAD;
        }
        break;
    case FP_ARM:
    case FP_DISARM:
    case FP_ESTOP:
    case FP_GET_COUNTERS:
    case FP_GET_STATE:
        break;
    case FP_CMD:
        m->cmd.answers = get32(p);
        if (get_valves(p + 4, &m->cmd.valves)) {
            return FP_ST_PAYLOAD;
        }
        break;
    case FP_PING:
        m->ping.host_t_us = get64(p);
        break;
    case FP_CAPS: {
        fp_caps_t *c = &m->caps;
        c->proto_major = p[0];
        c->proto_minor = p[1];
        c->fw_major = p[2];
        c->fw_minor = p[3];
        c->fw_patch = p[4];
        c->reset_cause = p[5];
        c->n_valves = p[6];
        c->n_adc = p[7];
        c->n_di = p[8];
        c->adc_bits = p[9];
        c->max_rate_hz = get16(p + 10);
        c->mtu = get16(p + 12);
        c->schema_hash = get32(p + 14);
        c->boot_count = get32(p + 18);
        break;
    }
    case FP_ACK:
        m->ack.ref_type = p[0];
        m->ack.ref_seq = get16(p + 1);
        m->ack.status = p[3];
        break;
    case FP_STATE: {
        fp_state_t *s = &m->state;
        s->t_us = get64(p);
        s->sample_seq = get32(p + 8);
        for (uint8_t i = 0; i < FP_N_ADC; i++) {
            s->adc[i] = get16(p + 12 + 2 * i);
        }
        s->di = get16(p + 44);
        s->cmd_seq = get16(p + 46);
        s->cmd_t_us = get64(p + 48);
        if (get_valves(p + 56, &s->applied)) {
            return FP_ST_PAYLOAD;
        }
        s->state = p[76];
        s->flags = p[77];
        if (s->state > FP_STALE) {
            return FP_ST_PAYLOAD;
        }
        break;
    }
    case FP_COUNTERS:
    case FP_COUNTERS_EXT: {
        fp_counters_t *c = &m->counters;
        uint32_t *v[FP_N_COUNTERS_EXT] = {
            &c->frames_rx,     &c->frames_tx,     &c->crc_errors, &c->framing_errors,
            &c->seq_gaps,      &c->late_cmds,     &c->wdt_trips,  &c->rx_overflows,
            &c->rejected_cmds, &c->worst_loop_us, &c->tx_dropped};
        uint8_t k = type == FP_COUNTERS ? FP_N_COUNTERS : FP_N_COUNTERS_EXT;
        c->tx_dropped = 0;
        for (uint8_t i = 0; i < k; i++) {
            *v[i] = get32(p + 4 * i);
        }
        break;
    }
    case FP_STATE_COMPACT:
        if (get_compact(p, &m->compact)) {
            return FP_ST_PAYLOAD;
        }
        break;
    case FP_PONG:
        m->pong.host_t_us = get64(p);
        m->pong.device_rx_us = get64(p + 8);
        m->pong.device_tx_us = get64(p + 16);
        break;
    case FP_ERROR:
        m->error.code = p[0];
        m->error.ref_type = p[1];
        m->error.text_len = (uint8_t)(n - 2);
        memcpy(m->error.text, p + 2, n - 2);
        break;
    default:
        return FP_ST_TYPE;
    }
    return FP_ST_OK;
}

/* ------------------------------------------------------------------ frames */
uint8_t fp_encode_body(uint8_t type, uint16_t session, uint16_t seq, const fp_msg_t *msg,
                       uint8_t *body) {
    body[0] = FP_FRAME_VERSION;
    body[1] = type;
    put16(body + 2, session);
    put16(body + 4, seq);
    int n = fp_payload_pack(type, msg, body + FP_HEADER_SIZE);
    return n < 0 ? 0 : (uint8_t)(FP_HEADER_SIZE + (size_t)n);
}

uint8_t fp_encode(uint8_t type, uint16_t session, uint16_t seq, const fp_msg_t *msg,
                  uint8_t *out) {
    uint8_t body[FP_MTU];
    size_t len = fp_encode_body(type, session, seq, msg, body);
    if (len == 0) {
        return 0;
    }
    put32(body + len, fp_crc32c(body, len, 0));
    len += FP_CRC_SIZE;
    size_t e = fp_cobs_encode(body, len, out);
    out[e++] = 0;
    return (uint8_t)e;
}

fp_status_t fp_decode_body(const uint8_t *raw, uint8_t len, fp_frame_t *out) {
    out->ver = raw[0];
    out->type = raw[1];
    out->session = get16(raw + 2);
    out->seq = get16(raw + 4);
    if (out->ver != FP_FRAME_VERSION) {
        return FP_ST_VERSION;
    }
    return fp_payload_unpack(out->type, raw + FP_HEADER_SIZE,
                             (size_t)len - FP_HEADER_SIZE - FP_CRC_SIZE, &out->msg);
}

fp_status_t fp_decode_block(const uint8_t *block, size_t n, fp_frame_t *out) {
    uint8_t raw[FP_MTU];
    if (n > FP_MAX_COBS) {
        return FP_ST_OVERSIZE;
    }
    int len = fp_cobs_decode(block, n, raw, sizeof raw);
    if (len == -2) {
        return FP_ST_OVERSIZE;
    }
    if (len < 0) {
        return FP_ST_COBS;
    }
    if ((size_t)len < FP_HEADER_SIZE + FP_CRC_SIZE) {
        return FP_ST_SHORT;
    }
    size_t body = (size_t)len - FP_CRC_SIZE;
    if (fp_crc32c(raw, body, 0) != get32(raw + body)) {
        return FP_ST_CRC;
    }
    return fp_decode_body(raw, (uint8_t)len, out);
}

void fp_decoder_init(fp_decoder_t *d) {
    fp_crc_init();
    d->len = 0;
    d->left = 0;
    d->zero = 0;
    d->crc = 0xFFFFFFFFUL;
    d->state = FP_DEC_IDLE;
}

fp_status_t fp_decoder_push(fp_decoder_t *d, uint8_t byte, fp_frame_t *out) {
    fp_status_t st = fp_decoder_step(d, byte);
    if (st != FP_ST_OK) {
        return st;
    }
    return fp_decode_body(d->body, d->len, out);
}
