/* fp_debounce.h - debouncing of the 12 digital inputs (mercury switches bounce).
 *
 * Call fp_debounce_update once per millisecond with the raw input bits: an input's
 * debounced value follows the raw one after it has differed for `ms` consecutive
 * updates (ms = 0 or 1: at the first update).
 */
#ifndef FP_DEBOUNCE_H
#define FP_DEBOUNCE_H

#include <stdint.h>

#include "fp_codec.h"

typedef struct {
    uint16_t state;
    uint8_t count[FP_N_DI];
    uint8_t counting; /* some input differs from its debounced value */
} fp_debounce_t;

void fp_debounce_init(fp_debounce_t *d, uint16_t raw);
uint16_t fp_debounce_update(fp_debounce_t *d, uint16_t raw, uint8_t ms);

#endif /* FP_DEBOUNCE_H */
