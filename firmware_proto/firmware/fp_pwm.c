/* fp_pwm.c - valve/PWM scheduler (see fp_pwm.h). */
#include "fp_pwm.h"

void fp_pwm_plan(fp_pwm_plan_t *plan, const fp_valves_t *valves, uint16_t period_ticks) {
    uint16_t period = period_ticks ? period_ticks : 1u;
    plan->period = period;
    plan->on = 0;
    plan->n = 0;
    /* on_ticks = round(duty * period / 100) in fixed point, without a division per
     * channel (the AVR divides in software): k = ceil(period * 2^16 / 100); the rounding
     * margin (>= 0.01 * 2^16) exceeds the error of k (< 100). */
    uint32_t k = ((uint32_t)period * 65536UL + 99u) / 100u;
    for (uint8_t ch = 0; ch < FP_N_VALVES; ch++) {
        uint8_t mode = valves->mode[ch];
        uint8_t duty = valves->duty[ch] > 100 ? 100 : valves->duty[ch];
        if (mode != FP_EXTEND && mode != FP_CONTRACT) {
            continue;
        }
        uint32_t on_ticks = ((uint32_t)duty * k + 32768UL) >> 16;
        if (on_ticks == 0) {
            continue;
        }
        uint32_t bit = mode == FP_EXTEND ? FP_PWM_EXTEND(ch) : FP_PWM_CONTRACT(ch);
        plan->on |= bit;
        if (on_ticks >= period) {
            continue; /* full duty: never switched off */
        }
        uint16_t at = (uint16_t)on_ticks;
        uint8_t i = 0;
        while (i < plan->n && plan->at[i] < at) {
            i++;
        }
        if (i < plan->n && plan->at[i] == at) {
            plan->clear[i] |= bit;
            continue;
        }
        for (uint8_t j = plan->n; j > i; j--) {
            plan->at[j] = plan->at[j - 1];
            plan->clear[j] = plan->clear[j - 1];
        }
        plan->at[i] = at;
        plan->clear[i] = bit;
        plan->n++;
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
