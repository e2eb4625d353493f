/* main.c - the ATmega2560 target (Arduino Mega 2560, 16 MHz): the thin I/O shell around
 * the portable core.  Pin map: ../PINMAP.md.
 *
 * Timer2 CTC at 5 kHz is the time base (device microseconds) and the software-PWM tick:
 * its ISR writes the 32 coil pins.  The A/D scans channels 0..15, one interrupt per
 * conversion, timed to end just before each sample.  UART0 is interrupt-driven: the
 * receive interrupt decodes each byte as it arrives (COBS and CRC-32C, fp_decoder_step)
 * into one of four frame slots, so that at a frame's delimiter only the checks remain;
 * the transmit side is a 512-byte ring that never blocks (a frame that does not fit is
 * not queued, and a STATE is not even built without room: the core counts it).  The
 * main loop handles each decoded frame at once (and re-plans the PWM right after a CMD
 * changed the outputs), polls the watchdog every tick, debounces the inputs every
 * millisecond, takes the samples the core asks for, and sleeps (idle) until the next
 * interrupt.
 *
 * GPIOR0 marks code sections for the simavr harness's cycle counter (1 = STATE sample and
 * encode, 2 = a received frame decoded and handled); writing it costs one cycle and does
 * nothing on the real board.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "../fp_debounce.h"
#include "../fp_device.h"
#include "../fp_pwm.h"

#ifndef FP_BAUD
#define FP_BAUD 1000000UL /* build with FP_BAUD=115200 for the slow link */
#endif
#define UBRR_VALUE ((F_CPU + 4UL * FP_BAUD) / (8UL * FP_BAUD) - 1UL) /* U2X: 1 at 1 Mbaud */
#define LINE_BITS_PER_S (F_CPU / (8UL * (UBRR_VALUE + 1UL))) /* the real rate: 57142 at 57600 */
#define TICK_US 200u
#define TICKS_PER_MS (1000u / TICK_US)
#ifndef FP_MAX_RATE_HZ
#define FP_MAX_RATE_HZ 500u /* the scan's limit: a 16-channel scan takes 1.66 ms */
#endif
#define MAX_RATE_HZ FP_MAX_RATE_HZ
#define BOOT_COUNT_ADDR ((uint32_t *)0)

/* ------------------------------------------------------------------ reset cause */
uint8_t mcusr_at_boot __attribute__((section(".noinit")));

void fp_early_init(void) __attribute__((naked, used, section(".init3")));
void fp_early_init(void) {
    mcusr_at_boot = MCUSR;
    MCUSR = 0;
    wdt_disable(); /* a watchdog reset leaves it on at the shortest timeout */
}

/* ------------------------------------------------------------------ UART0 */
#define TX_SIZE 512u /* transmit ring (a power of two) */
static volatile uint8_t rx_buf[256];
static volatile uint8_t rx_head, rx_tail, rx_lost;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint16_t tx_head, tx_tail;
static volatile uint8_t wake; /* set by the interrupts the main loop must act on */

/* Store each received byte, hand-written (5 registers saved: ~35 cycles of the 160 a
 * byte takes at 1 Mbaud).  The main loop decodes it at once: its sleep loop never sleeps
 * with a byte waiting (see rx_decode). */
ISR(USART0_RX_vect, ISR_NAKED) {
    __asm__ __volatile__(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r25\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "lds r25, %[ucsra]\n\t"
        "lds r24, %[udr]\n\t"
        "sbrs r25, %[dor]\n\t"
        "rjmp 1f\n\t"
        "lds r25, %[lost]\n\t" /* the UART itself lost a byte */
        "inc r25\n\t"
        "sts %[lost], r25\n"
        "1:\n\t"
        "lds r30, %[head]\n\t"
        "mov r25, r30\n\t"
        "inc r25\n\t"
        "lds r31, %[tail]\n\t"
        "cp r25, r31\n\t"
        "breq 2f\n\t"
        "ldi r31, 0\n\t"
        "subi r30, lo8(-(%[buf]))\n\t"
        "sbci r31, hi8(-(%[buf]))\n\t"
        "st Z, r24\n\t"
        "sts %[head], r25\n\t"
        "rjmp 3f\n"
        "2:\n\t"
        "lds r25, %[lost]\n\t" /* ring full */
        "inc r25\n\t"
        "sts %[lost], r25\n"
        "3:\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "pop r25\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        :
        : [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)), [udr] "n"(_SFR_MEM_ADDR(UDR0)),
          [dor] "n"(DOR0), [lost] "i"(&rx_lost), [head] "i"(&rx_head), [tail] "i"(&rx_tail),
          [buf] "i"(rx_buf));
}

/* One byte per UDRE interrupt (every 10 us at 1 Mbaud while sending), hand-written: it
 * saves 4 registers where the compiler's version saves 8 (45 of these per STATE). */
ISR(USART0_UDRE_vect, ISR_NAKED) {
    __asm__ __volatile__(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r25\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "lds r30, %[tail]\n\t"
        "lds r31, %[tail]+1\n\t"
        "lds r24, %[head]\n\t"
        "lds r25, %[head]+1\n\t"
        "cp r30, r24\n\t"
        "cpc r31, r25\n\t"
        "breq 1f\n\t"
        "movw r24, r30\n\t"
        "subi r30, lo8(-(%[buf]))\n\t"
        "sbci r31, hi8(-(%[buf]))\n\t"
        "ld r30, Z\n\t"
        "sts %[udr], r30\n\t"
        "adiw r24, 1\n\t"
        "andi r25, %[hmask]\n\t"
        "sts %[tail]+1, r25\n\t"
        "sts %[tail], r24\n\t"
        "rjmp 2f\n"
        "1:\n\t"
        "lds r24, %[ucsrb]\n\t"
        "andi r24, %[mask]\n\t"
        "sts %[ucsrb], r24\n"
        "2:\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "pop r25\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        :
        : [tail] "i"(&tx_tail), [head] "i"(&tx_head), [buf] "i"(tx_buf),
          [udr] "n"(_SFR_MEM_ADDR(UDR0)), [ucsrb] "n"(_SFR_MEM_ADDR(UCSR0B)),
          [mask] "n"(0xFF & ~(1 << UDRIE0)), [hmask] "n"((TX_SIZE - 1u) >> 8));
}

/* Free bytes in the transmit ring. */
static uint16_t uart_room(void *ctx) {
    (void)ctx;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = tx_tail; }
    return (uint16_t)((t - tx_head - 1u) & (TX_SIZE - 1u));
}

/* Queue a whole frame, or nothing if it does not fit: never wait (the core counts it). */
static uint8_t uart_send(void *ctx, const uint8_t *frame, uint8_t len) {
    if (len > uart_room(ctx)) {
        return 0;
    }
    uint16_t h = tx_head;
    uint8_t *buf = (uint8_t *)tx_buf; /* only the UDRE interrupt reads it, behind tx_head */
    while (len--) {
        buf[h] = *frame++;
        h = (uint16_t)((h + 1u) & (TX_SIZE - 1u));
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        tx_head = h;
        UCSR0B |= _BV(UDRIE0);
    }
    return 1;
}

static void uart_init(void) {
    UCSR0A = _BV(U2X0); /* before UBRR0: simavr derives its byte time at the UBRR write */
    UBRR0 = (uint16_t)UBRR_VALUE;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

/* ------------------------------------------------------------------ time base + PWM */
static volatile uint32_t ticks;
static fp_pwm_plan_t plans[2];
static fp_pwm_t pwm;
static uint8_t plan_cur;
static volatile uint16_t pwm_countdown; /* ticks to the next PWM edge */
static volatile uint32_t wake_at;       /* the tick at which the main loop has work */

static void coils_write(uint32_t m) {
    PORTA = (uint8_t)m;         /* extend ch 0..7 */
    PORTC = (uint8_t)(m >> 8);  /* extend ch 8..15 */
    PORTL = (uint8_t)(m >> 16); /* contract ch 0..7 */
    PORTB = (uint8_t)(m >> 24); /* contract ch 8..15 */
}

static void __attribute__((noinline)) pwm_on_edge(void) {
    uint16_t n;
    coils_write(fp_pwm_edge(&pwm, &n));
    pwm_countdown = n;
}

/* The tick: count time, and switch the coils at a PWM edge (at most 17 per period). */
ISR(TIMER2_COMPA_vect) {
    uint32_t t = ticks + 1u;
    ticks = t;
    if ((int32_t)(t - wake_at) >= 0) {
        wake = 1;
    }
    if (--pwm_countdown == 0) {
        pwm_on_edge();
    }
}

static void timer_init(void) {
    TCCR2A = _BV(WGM21);                              /* CTC */
    OCR2A = (uint8_t)(F_CPU / 32UL / 5000UL - 1UL);   /* 99: 5 kHz at clk/32 */
    TIMSK2 = _BV(OCIE2A);
    TCCR2B = _BV(CS21) | _BV(CS20);                   /* clk/32: 2 us per count */
}

/* Device microseconds since boot: a 64-bit base kept by the main loop plus the 32-bit
 * tick count since (the tick interrupt stays free of 64-bit arithmetic). */
static uint64_t clk_base_us;
static uint32_t clk_base_ticks;

static uint64_t now_us(void) {
    uint32_t t;
    uint8_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        t = ticks;
        count = TCNT2;
        if (TIFR2 & _BV(OCF2A)) { /* wrapped, ISR not run yet */
            count = TCNT2;
            t++;
        }
    }
    uint32_t d = t - clk_base_ticks;
    if (d >= 256u) { /* keeps d * TICK_US + count * 2 within 16 bits */
        clk_base_us += (uint32_t)d * TICK_US;
        clk_base_ticks = t;
        d = 0;
    }
    return clk_base_us + (uint16_t)((uint16_t)d * TICK_US + (uint16_t)(count << 1));
}

/* Hand a new plan to the tick interrupt: built in the spare buffer, switched with
 * interrupts off at the current position of the period (a few microseconds), and the
 * coils set at once. */
static void pwm_load(const fp_valves_t *v, uint16_t period_ms) {
    uint8_t spare = (uint8_t)(plan_cur ^ 1u);
    fp_pwm_plan(&plans[spare], v, (uint16_t)(period_ms * TICKS_PER_MS));
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        uint16_t next = pwm.pos ? pwm.pos : pwm.plan->period;
        uint16_t n;
        coils_write(fp_pwm_seek(&pwm, &plans[spare], (uint16_t)(next - pwm_countdown), &n));
        pwm_countdown = n;
    }
    plan_cur = spare;
}

/* The tick at which the core's next sample falls (so the loop reads the clock only
 * when there is something to do). */
static uint32_t sample_tick_after(uint32_t t, uint64_t now, const fp_device_t *d) {
    if (!d->session) {
        return t + 0x7FFFFFFFUL; /* far away: ~5 days */
    }
    if (d->next_sample_us <= now) {
        return t;
    }
    uint64_t dt = d->next_sample_us - now;
    if (dt >= 200000UL) { /* a slow rate: come back in 0.2 s and look again */
        return t + 200000UL / TICK_US;
    }
    return t + (uint16_t)((uint32_t)dt >> 3) / (uint16_t)(TICK_US >> 3); /* 16-bit divide */
}

/* ------------------------------------------------------------------ A/D scan */
/* One scan converts channels 0..15 (13 A/D clocks of 8 us each: 1.66 ms).  Scans are
 * started so that one ends just before each sample (back to back above ~600 Hz), so the
 * values a STATE reports are fresh and the A/D interrupt runs only as often as needed. */
#define SCAN_TICKS 9u /* 1.8 ms: one scan, rounded up to whole ticks */
static volatile uint16_t adc_val[FP_N_ADC];
static volatile uint8_t adc_ch;
static volatile uint8_t adc_busy;

static void adc_select(uint8_t ch) {
    ADMUX = (uint8_t)(_BV(REFS0) | (ch & 7u));
    if (ch & 8u) {
        ADCSRB |= _BV(MUX5);
    } else {
        ADCSRB &= (uint8_t)~_BV(MUX5);
    }
}

ISR(ADC_vect) {
    uint16_t v = ADC;
    uint8_t ch = adc_ch;
    adc_val[ch] = v;
    ch = (uint8_t)((ch + 1u) & 15u);
    adc_ch = ch;
    adc_select(ch);
    if (ch) {
        ADCSRA |= _BV(ADSC);
    } else {
        adc_busy = 0; /* scan complete */
    }
}

static void adc_start_scan(void) {
    adc_busy = 1;
    ADCSRA |= _BV(ADSC); /* adc_ch is 0 and selected */
}

static void adc_init(void) {
    DIDR0 = 0xFF;
    DIDR2 = 0xFF;
    ADCSRB = 0;
    adc_ch = 0;
    adc_select(0); /* AVcc reference, channel 0 */
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0); /* 125 kHz */
    adc_start_scan();
}

/* ------------------------------------------------------------------ pins */
static void pins_init(void) {
    PORTA = 0;
    PORTC = 0;
    PORTL = 0;
    PORTB = 0;
    DDRA = 0xFF;
    DDRC = 0xFF;
    DDRL = 0xFF;
    DDRB = 0xFF;
    /* digital inputs with pull-ups: PD0-3, PD7, PG0-2, PH3-6 (a closed switch reads 0) */
    DDRD &= (uint8_t)~0x8Fu;
    PORTD |= 0x8Fu;
    DDRG &= (uint8_t)~0x07u;
    PORTG |= 0x07u;
    DDRH &= (uint8_t)~0x78u;
    PORTH |= 0x78u;
}

/* The 12 raw digital inputs, 1 = switch closed. */
static uint16_t read_di(void) {
    uint8_t d = PIND, g = PING, h = PINH;
    uint16_t level = (uint16_t)((d & 0x0Fu) | ((uint16_t)((d >> 7) & 1u) << 4) |
                                ((uint16_t)(g & 0x07u) << 5) |
                                ((uint16_t)((h >> 3) & 0x0Fu) << 8));
    return (uint16_t)(~level & 0x0FFFu);
}

/* ------------------------------------------------------------------ main */
static fp_device_t dev;
static fp_debounce_t debounce;
static fp_decoder_t rxd;
static uint16_t seen_gen, seen_period;
static uint8_t frames_handled; /* since the main loop last looked */

/* Decode the bytes received so far (COBS and CRC advance byte by byte), and handle a
 * frame the moment its delimiter arrives: a CMD's outputs go to the pins from here.
 * Returns 1 if a frame was handled (t0: the device time it was handled at). */
static uint8_t rx_decode(uint64_t *t0, uint8_t *have_t0) {
    uint8_t handled = 0;
    while (rx_tail != rx_head) {
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)(rx_tail + 1u);
        fp_status_t st = fp_decoder_step(&rxd, b);
        if (st == FP_ST_PENDING) {
            continue;
        }
        if (st == FP_ST_OVERSIZE) { /* reported mid-frame; the rest is skipped */
            dev.counters.framing_errors++;
            continue;
        }
        if (!*have_t0) {
            *t0 = now_us();
            *have_t0 = 1;
        }
        GPIOR0 = 2;
        fp_device_rx_frame(&dev, st, rxd.body, rxd.len, *t0);
        if (dev.outputs_gen != seen_gen || dev.config.pwm_period_ms != seen_period) {
            seen_gen = dev.outputs_gen; /* a CMD changed the outputs: to the pins now */
            seen_period = dev.config.pwm_period_ms;
            pwm_load(&dev.outputs, seen_period);
        }
        GPIOR0 = 0;
        handled = frames_handled = 1;
    }
    return handled;
}

static uint32_t boot_count_increment(void) {
    uint32_t n = eeprom_read_dword(BOOT_COUNT_ADDR);
    if (n == 0xFFFFFFFFUL) {
        n = 0; /* erased EEPROM */
    }
    n++;
    eeprom_update_dword(BOOT_COUNT_ADDR, n);
    return n;
}

int main(void) {
    uint8_t cause = mcusr_at_boot & 0x1Fu;
    pins_init();
    uint32_t boots = boot_count_increment();
    fp_hal_t hal = {uart_send, uart_room, 0};
    fp_device_init(&dev, &hal, boots, cause, MAX_RATE_HZ, LINE_BITS_PER_S);
    fp_decoder_init(&rxd);
    fp_pwm_plan(&plans[0], &dev.outputs, (uint16_t)(dev.config.pwm_period_ms * TICKS_PER_MS));
    uint16_t to_next;
    coils_write(fp_pwm_seek(&pwm, &plans[0], 0, &to_next));
    pwm_countdown = to_next;
    uart_init();
    /* one idle delimiter: ends a frame a reset may have cut short on the line, so the
     * host's decoder does not glue it to our first frame (spec.md section 2, idle fill) */
    static const uint8_t idle = 0;
    uart_send(0, &idle, 1);
    timer_init();
    adc_init();
    fp_debounce_init(&debounce, read_di());
    wdt_enable(WDTO_120MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();

    seen_gen = dev.outputs_gen;
    seen_period = dev.config.pwm_period_ms;
    uint32_t last_tick = 0, last_ms_tick = 0;
    uint16_t di = debounce.state;
    uint32_t worst = 0;

    uint32_t sample_tick = 0x7FFFFFFFUL;
    uint32_t scan_for = sample_tick;
    uint64_t seen_next_sample = 0;
    sleep_enable();
    for (;;) {
        wake = 0;
        wdt_reset();
        uint8_t worked = 0, frame_done = 0;
        uint64_t t0 = 0;
        uint32_t t;
        rx_decode(&t0, &worked);
        frame_done = frames_handled; /* here, or in the sleep loop below */
        frames_handled = 0;
        if (frame_done && dev.next_sample_us != seen_next_sample) { /* a HELLO */
            seen_next_sample = dev.next_sample_us;
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks; }
            sample_tick = sample_tick_after(t, t0, &dev);
        }
        if (rx_lost) {
            uint8_t lost;
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
                lost = rx_lost;
                rx_lost = 0;
            }
            dev.counters.rx_overflows += lost;
        }
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks; }
        if (t != last_tick) {
            last_tick = t;
            if ((uint32_t)(t - last_ms_tick) >= TICKS_PER_MS) {
                uint64_t now = now_us();
                if (!worked) {
                    t0 = now;
                    worked = 1;
                }
                fp_device_poll(&dev, now);
                do {
                    last_ms_tick += TICKS_PER_MS;
                    di = fp_debounce_update(&debounce, read_di(), dev.config.debounce_ms);
                } while ((uint32_t)(t - last_ms_tick) >= TICKS_PER_MS);
            }
            if (!adc_busy && scan_for != sample_tick &&
                (int32_t)(t - (sample_tick - SCAN_TICKS)) >= 0) {
                scan_for = sample_tick;
                adc_start_scan();
            }
            if ((int32_t)(t - sample_tick) >= 0) {
                uint64_t now = now_us();
                if (!worked) {
                    t0 = now;
                    worked = 1;
                }
                if (fp_device_sample_due(&dev, now)) {
                    uint16_t adc[FP_N_ADC];
                    GPIOR0 = 1;
                    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
                        for (uint8_t i = 0; i < FP_N_ADC; i++) {
                            adc[i] = adc_val[i];
                        }
                    }
                    fp_device_sample(&dev, now, adc, di);
                    GPIOR0 = 0;
                }
                seen_next_sample = dev.next_sample_us;
                sample_tick = sample_tick_after(t, now, &dev);
                if (sample_tick == t) {
                    sample_tick = t + 1u;
                }
            }
        }
        if (worked) {
            if (dev.outputs_gen != seen_gen || dev.config.pwm_period_ms != seen_period) {
                seen_gen = dev.outputs_gen;
                seen_period = dev.config.pwm_period_ms;
                pwm_load(&dev.outputs, seen_period);
            }
            uint32_t dt = (uint32_t)(now_us() - t0);
            if (dt > worst) {
                worst = dt;
                dev.counters.worst_loop_us = worst;
            }
        }
        {
            /* the next tick with work: a millisecond, an A/D scan to start, a sample */
            uint32_t at = last_ms_tick + TICKS_PER_MS;
            uint32_t scan_at = sample_tick - SCAN_TICKS;
            if (!adc_busy && scan_for != sample_tick && (int32_t)(scan_at - at) < 0) {
                at = scan_at;
            }
            if ((int32_t)(sample_tick - at) < 0) {
                at = sample_tick;
            }
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
                wake_at = at;
                if ((int32_t)(ticks - at) >= 0) {
                    wake = 1;
                }
            }
        }
        /* sleep until a tick with work or a whole frame; a byte is decoded as it arrives
         * (and a frame handled at its delimiter) without leaving this loop; the other
         * interrupts (A/D, UART transmit) go straight back to sleep.  `sei; sleep` is
         * atomic: no byte and no wake-up is missed. */
        for (;;) {
            cli();
            if (wake) {
                sei();
                break;
            }
            if (rx_tail != rx_head) {
                sei();
                uint64_t t;
                uint8_t have_t = 0;
                if (rx_decode(&t, &have_t)) {
                    break; /* a frame was handled: its replies and bookkeeping next */
                }
                continue;
            }
            sei();
            sleep_cpu();
            /* a window for pending interrupts before the next cli (simavr services
             * them two instructions after sei; the real part after one) */
            __asm__ __volatile__("nop\n\tnop");
        }
    }
}
