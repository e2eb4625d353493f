/* fp_pwm.c - valve/PWM scheduler (see fp_pwm.h). */
#include "fp_pwm.h"

/* on_ticks = round(duty * period / 100) in fixed point, without a division per duty
 * (the AVR divides in software): k = ceil(period * 2^16 / 100); the rounding margin
 * (>= 0.01 * 2^16) exceeds the error of k (< 100). */
static void make_ticks(fp_pwm_plan_t *plan, uint16_t period) {
    uint32_t k = ((uint32_t)period * 65536UL + 99u) / 100u;
    uint32_t acc = 32768UL;
    for (uint8_t d = 0; d <= 100; d++, acc += k) {
        plan->ticks[d] = (uint16_t)(acc >> 16);
    }
    plan->ticks_period = period;
}

void fp_pwm_plan(fp_pwm_plan_t *plan, const fp_valves_t *valves, uint16_t period_ticks) {
    uint16_t period = period_ticks ? period_ticks : 1u;
    if (plan->ticks_period != period) {
        make_ticks(plan, period);
    }
    plan->period = period;
    plan->on = 0;
    plan->n = 0;
    /* the channels switched off within the period, sorted by duty (8-bit keys: the
     * on-ticks grow with the duty), then merged into events by their tick */
    uint8_t duty_of[FP_N_VALVES];
    uint32_t bit_of[FP_N_VALVES];
    uint8_t n = 0;
    /* the coil bits move along with ch (the AVR shifts by a variable one bit a cycle) */
    uint32_t extend_bit = FP_PWM_EXTEND(0), contract_bit = FP_PWM_CONTRACT(0);
    for (uint8_t ch = 0; ch < FP_N_VALVES; ch++, extend_bit <<= 1, contract_bit <<= 1) {
        uint8_t mode = valves->mode[ch];
        uint8_t duty = valves->duty[ch] > 100 ? 100 : valves->duty[ch];
        if (mode != FP_EXTEND && mode != FP_CONTRACT) {
            continue;
        }
        uint16_t on_ticks = plan->ticks[duty];
        if (on_ticks == 0) {
            continue;
        }
        uint32_t bit = mode == FP_EXTEND ? extend_bit : contract_bit;
        plan->on |= bit;
        if (on_ticks >= period) {
            continue; /* full duty: never switched off */
        }
        uint8_t i = n++;
        while (i > 0 && duty_of[i - 1u] > duty) {
            duty_of[i] = duty_of[i - 1u];
            bit_of[i] = bit_of[i - 1u];
            i--;
        }
        duty_of[i] = duty;
        bit_of[i] = bit;
    }
    for (uint8_t k = 0; k < n; k++) {
        uint16_t at = plan->ticks[duty_of[k]];
        if (plan->n && plan->at[plan->n - 1u] == at) {
            plan->clear[plan->n - 1u] |= bit_of[k];
        } else {
            plan->at[plan->n] = at;
            plan->clear[plan->n] = bit_of[k];
            plan->n++;
        }
    }
}

/* Mask at position pos (events with at <= pos applied) and the next edge. */
static uint32_t settle(fp_pwm_t *pwm, uint16_t pos, uint16_t *to_next) {
    const fp_pwm_plan_t *plan = pwm->plan;
    uint32_t mask = plan->on;
    uint8_t ev = 0;
    while (ev < plan->n && plan->at[ev] <= pos) {
        mask &= ~plan->clear[ev++];
    }
    uint16_t next = ev < plan->n ? plan->at[ev] : plan->period;
    *to_next = (uint16_t)(next - pos);
    pwm->pos = next >= plan->period ? 0 : next;
    pwm->ev = ev;
    pwm->mask = mask;
    return mask;
}

uint32_t fp_pwm_seek(fp_pwm_t *pwm, const fp_pwm_plan_t *plan, uint16_t pos,
                     uint16_t *to_next) {
    pwm->plan = plan;
    if (pos >= plan->period) {
        pos = (uint16_t)(pos % plan->period);
    }
    return settle(pwm, pos, to_next);
}

uint32_t fp_pwm_edge(fp_pwm_t *pwm, uint16_t *to_next) {
    const fp_pwm_plan_t *plan = pwm->plan;
    uint16_t pos = pwm->pos;
    if (pos == 0) {
        return settle(pwm, 0, to_next);
    }
    uint32_t mask = pwm->mask;
    uint8_t ev = pwm->ev;
    while (ev < plan->n && plan->at[ev] == pos) {
        mask &= ~plan->clear[ev++];
    }
    uint16_t next = ev < plan->n ? plan->at[ev] : plan->period;
    *to_next = (uint16_t)(next - pos);
    pwm->pos = next >= plan->period ? 0 : next;
    pwm->ev = ev;
    pwm->mask = mask;
    return mask;
}

uint8_t fp_pwm_ended(const fp_pwm_plan_t *plan, uint16_t pos) {
    const uint16_t *ticks = plan->ticks; /* grows with the duty; ticks[0] = 0 */
    if (pos >= plan->ticks_period) {
        pos = (uint16_t)(pos % plan->ticks_period);
    }
    uint8_t lo = 0, hi = 99;
    while (lo < hi) {
        uint8_t mid = (uint8_t)((lo + hi + 1u) >> 1);
        if (ticks[mid] <= pos) {
            lo = mid;
        } else {
            hi = (uint8_t)(mid - 1u);
        }
    }
    return lo;
}

uint8_t fp_pwm_mask_block(const uint8_t *block, uint8_t ended, uint32_t *mask) {
    uint8_t bad = 0;
    for (uint8_t i = 0; i < 4; i++) { /* a mode of 3: both bits of a channel set */
        uint8_t m = block[i];
        bad |= (uint8_t)(m & (uint8_t)(m >> 1) & 0x55u);
    }
    union {
        uint32_t w;
        uint8_t b[4]; /* little-endian: extend 0-7, extend 8-15, contract 0-7, contract 8-15 */
    } out;
    out.w = 0;
#if defined(__AVR__)
    /* unrolled, ~9 cycles a channel (the compiler's loop takes ~40): a command's path */
    const uint8_t *duty = block + 4;
    uint8_t m0 = block[0], m1 = block[1], m2 = block[2], m3 = block[3];
    uint8_t e0 = 0, e1 = 0, c0 = 0, c1 = 0;
#define FP_CH(mb, j, e, c, bit)                                                        \
    "ld r24, Z+\n\t"                                                                   \
    "cpi r24, 101\n\t"                                                                 \
    "brlo .+2\n\t"                                                                     \
    "ldi %[bad], 1\n\t"                                                                \
    "cp %[ended], r24\n\t"                                                             \
    "brsh .+8\n\t"                                                                     \
    "sbrc %[" #mb "], 2 * " #j "\n\t"                                                  \
    "ori %[" #e "], " #bit "\n\t"                                                      \
    "sbrc %[" #mb "], 2 * " #j " + 1\n\t"                                              \
    "ori %[" #c "], " #bit "\n\t"
    __asm__ __volatile__(
        FP_CH(m0, 0, e0, c0, 0x01) FP_CH(m0, 1, e0, c0, 0x02) FP_CH(m0, 2, e0, c0, 0x04)
        FP_CH(m0, 3, e0, c0, 0x08) FP_CH(m1, 0, e0, c0, 0x10) FP_CH(m1, 1, e0, c0, 0x20)
        FP_CH(m1, 2, e0, c0, 0x40) FP_CH(m1, 3, e0, c0, 0x80)
        FP_CH(m2, 0, e1, c1, 0x01) FP_CH(m2, 1, e1, c1, 0x02) FP_CH(m2, 2, e1, c1, 0x04)
        FP_CH(m2, 3, e1, c1, 0x08) FP_CH(m3, 0, e1, c1, 0x10) FP_CH(m3, 1, e1, c1, 0x20)
        FP_CH(m3, 2, e1, c1, 0x40) FP_CH(m3, 3, e1, c1, 0x80)
        : [e0] "+d"(e0), [e1] "+d"(e1), [c0] "+d"(c0), [c1] "+d"(c1), [bad] "+d"(bad),
          [duty] "+z"(duty)
        : [m0] "r"(m0), [m1] "r"(m1), [m2] "r"(m2), [m3] "r"(m3), [ended] "r"(ended)
        : "r24");
#undef FP_CH
    out.b[0] = e0;
    out.b[1] = e1;
    out.b[2] = c0;
    out.b[3] = c1;
#else
    const uint8_t *duty = block + 4;
    for (uint8_t half = 0; half < 2; half++) {
        uint8_t bit = 1;
        for (uint8_t q = 0; q < 2; q++) {
            uint8_t mb = block[2u * half + q]; /* 4 channels: EXTEND is 01, CONTRACT 10 */
            for (uint8_t j = 0; j < 4; j++, mb >>= 2, bit = (uint8_t)(bit << 1)) {
                uint8_t d = *duty++;
                bad |= (uint8_t)(d > 100u);
                if (d > ended) {
                    if (mb & 1u) {
                        out.b[half] |= bit;
                    } else if (mb & 2u) {
                        out.b[2u + half] |= bit;
                    }
                }
            }
        }
    }
#endif
    if (bad) {
        return 0;
    }
    *mask = out.w;
    return 1;
}
