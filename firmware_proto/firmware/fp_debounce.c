/* fp_debounce.c - per-input consecutive-sample debouncer (see fp_debounce.h). */
#include "fp_debounce.h"

void fp_debounce_init(fp_debounce_t *d, uint16_t raw) {
    d->state = (uint16_t)(raw & ((1u << FP_N_DI) - 1u));
    d->counting = 0;
    for (uint8_t i = 0; i < FP_N_DI; i++) {
        d->count[i] = 0;
    }
}

uint16_t fp_debounce_update(fp_debounce_t *d, uint16_t raw, uint8_t ms) {
    uint16_t diff = (uint16_t)((raw ^ d->state) & ((1u << FP_N_DI) - 1u));
    if (!diff && !d->counting) {
        return d->state; /* the common case: nothing moving */
    }
    d->counting = 0;
    uint16_t bit = 1;
    for (uint8_t i = 0; i < FP_N_DI; i++, bit = (uint16_t)(bit << 1)) {
        if (diff & bit) {
            d->counting = 1;
            if (++d->count[i] >= ms) {
                d->state ^= bit;
                d->count[i] = 0;
            }
        } else {
            d->count[i] = 0;
        }
    }
    return d->state;
}
