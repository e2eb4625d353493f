/* fp_pwm.h - the valve/PWM scheduler: 16 channels, each an extend and a contract coil.
 *
 * A plan is computed from the applied outputs (main loop).  The scheduler is
 * edge-driven: the tick interrupt only counts down to the next edge, and at an edge
 * calls fp_pwm_edge, which returns the new 32-bit coil mask for the pins and the number
 * of ticks to the following edge (at most 17 edges per period).  Coil bit `ch` is the
 * extend coil of channel ch, bit `16 + ch` its contract coil; a channel's mode selects at
 * most one of the two, so both coils of a channel are never on together.
 */
#ifndef FP_PWM_H
#define FP_PWM_H

#include <stdint.h>

#include "fp_codec.h"

#define FP_PWM_COILS 32u
#define FP_PWM_EXTEND(ch) (1UL << (ch))
#define FP_PWM_CONTRACT(ch) (1UL << (16u + (ch)))

typedef struct {
    uint16_t period;              /* ticks per PWM period, >= 1 */
    uint32_t on;                  /* coils switched on at tick 0 */
    uint8_t n;                    /* switch-off events, sorted by tick */
    uint16_t at[FP_N_VALVES];     /* tick of event i (0 < at < period) */
    uint32_t clear[FP_N_VALVES];  /* coils switched off at that tick */
    uint16_t ticks_period;        /* the period ticks[] was made for (0: none yet) */
    uint16_t ticks[101];          /* on-ticks of each duty 0..100 at that period */
} fp_pwm_plan_t;

typedef struct {
    const fp_pwm_plan_t *plan;
    uint16_t pos;  /* position in the period of the next edge */
    uint8_t ev;    /* next event */
    uint32_t mask; /* coils on now */
} fp_pwm_t;

/* Plan `valves` with a period of `period_ticks` (0 is taken as 1).  A channel at duty d
 * is on for round(d * period / 100) ticks from the start of each period.  The on-ticks
 * of every duty are computed once per period and kept in the plan (a re-plan at the same
 * period costs 16 table look-ups and the sorting). Zero the plan before its first use. */
void fp_pwm_plan(fp_pwm_plan_t *plan, const fp_valves_t *valves, uint16_t period_ticks);

/* Start using `plan` at once at position `pos` of the period (taken modulo the period;
 * the phase is kept across plan changes); returns the mask for now and sets *to_next to
 * the ticks until the next edge. */
uint32_t fp_pwm_seek(fp_pwm_t *pwm, const fp_pwm_plan_t *plan, uint16_t pos,
                     uint16_t *to_next);

/* The largest duty whose on-time is over at position `pos` of the period (0..99), from
 * the duty table of `plan`: a channel at duty d is on at pos iff d > fp_pwm_ended(pos).
 * (A shell can keep it up to date tick by tick: it grows by the duties whose on-ticks
 * equal the new position, and is fp_pwm_ended(plan, 0) at the start of a period.) */
uint8_t fp_pwm_ended(const fp_pwm_plan_t *plan, uint16_t pos);

/* The coil mask a raw valve block (as on the wire: modes u32 LE, duty u8[16]) gives at a
 * position of the period whose fp_pwm_ended is `ended`: exactly what fp_pwm_plan +
 * fp_pwm_seek would give there, without planning, for driving the pins the moment a
 * command arrives.  Returns 0 (and leaves *mask) if the block is invalid (a mode of 3 or
 * a duty above 100): such a command must not move a pin. */
uint8_t fp_pwm_mask_block(const uint8_t *block, uint8_t ended, uint32_t *mask);

/* The edge due now: returns the new mask and sets *to_next (>= 1). */
uint32_t fp_pwm_edge(fp_pwm_t *pwm, uint16_t *to_next);

#endif /* FP_PWM_H */
