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
#include <string.h>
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

static fp_decoder_t rxd;              /* the received frame being decoded */
static volatile uint8_t dec_busy;     /* the main loop handles the frame in rxd */
static volatile uint8_t rx_oversize;  /* frames dropped past the MTU (framing errors) */
static volatile uint8_t fast_running; /* rx_isr_decode is running (it drains the ring) */
static volatile uint8_t fast_pending; /* it decoded a frame the main loop has to handle */
static volatile uint8_t ro_pending;   /* a read-only request copied out for the main loop */
void rx_isr_decode(void) __attribute__((used, externally_visible)); /* (called from asm) */

/* Decode each received byte as it arrives, hand-written.  A code or data byte, when the
 * ring is empty and no frame waits in rxd, is decoded right here (stored in the frame,
 * folded into its CRC-32C: ~130 cycles of the 176 a byte takes at 1 Mbaud in simavr).
 * Any other byte goes through the ring: a delimiter, or a byte behind others, is decoded
 * by rx_isr_decode (the registers a C function may clobber saved too), which at a
 * delimiter moves a valid command's pins at once, whatever the main loop is busy with;
 * while a frame waits in rxd (fast_pending, dec_busy) bytes wait in the ring.  Every
 * decoding step, here or in C, runs with interrupts off, so a step never interrupts
 * another: a byte arriving between two steps of the C loop is decoded here if the ring
 * is empty (if the C loop decoded those too, at ~170 cycles a byte with the interrupt's
 * own, it could fall into step with the line and lag to the end of the frame).
 * On the way out it also gives the transmitter its next byte if the data register is
 * empty: while a command streams in, the receive interrupt (the higher priority) is due
 * again ~40 cycles after it returns, and simavr services a pending interrupt only a few
 * instructions after a return, so the UDRE interrupt alone could wait several bytes. */
ISR(USART0_RX_vect, ISR_NAKED) {
    __asm__ __volatile__(
        "push r24\n\t" /* the byte first (simavr clocks the next one from this read) */
        "push r25\n\t"
        "lds r25, %[ucsra]\n\t" /* (its status before the byte) */
        "lds r24, %[udr]\n\t"
        "push r30\n\t"
        "in r30, __SREG__\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "sbrs r25, %[dor]\n\t"
        "rjmp 1f\n\t"
        "lds r25, %[lost]\n\t" /* the UART itself lost a byte */
        "inc r25\n\t"
        "sts %[lost], r25\n"
        "1:\n\t"
        /* the quick case: nobody else decodes, nothing waits in the ring, not a delimiter:
         * a code byte or a data byte, as fp_decoder_step handles them */
        "lds r30, %[dbusy]\n\t"
        "lds r31, %[pending]\n\t"
        "or r30, r31\n\t"
        "breq .+2\n\t"
        "rjmp 4f\n\t"
        "lds r30, %[head]\n\t"
        "lds r31, %[tail]\n\t"
        "cp r30, r31\n\t"
        "breq .+2\n\t"
        "rjmp 4f\n\t"
        "tst r24\n\t"
        "brne .+2\n\t"
        "rjmp 4f\n\t"
        "lds r30, %[dstate]\n\t"
        "cpi r30, %[body_state]\n\t"
        "breq 5f\n\t"
        "cpi r30, %[idle_state]\n\t"
        "breq 6f\n\t"
        "rjmp 4f\n"
        "5:\n\t"
        "lds r25, %[dleft]\n\t"
        "tst r25\n\t"
        "breq 6f\n\t"
        "dec r25\n\t" /* a data byte */
        "sts %[dleft], r25\n\t"
        "rjmp 7f\n"
        "6:\n\t" /* a code byte: its block's length, and whether a zero ends it */
        "lds r31, %[dzero]\n\t"
        "mov r25, r24\n\t"
        "dec r25\n\t"
        "sts %[dleft], r25\n\t"
        "ldi r25, 1\n\t"
        "cpi r24, 0xFF\n\t"
        "brne .+2\n\t"
        "ldi r25, 0\n\t"
        "sts %[dzero], r25\n\t"
        "ldi r25, %[body_state]\n\t"
        "sts %[dstate], r25\n\t"
        "tst r31\n\t"
        "brne .+2\n\t"
        "rjmp 3f\n\t"
        "clr r24\n" /* the previous block's implied zero is data now */
        "7:\n\t" /* r24 goes into the frame and its CRC */
        "lds r30, %[dlen]\n\t"
        "cpi r30, %[mtu]\n\t"
        "brlo 8f\n\t"
        "ldi r25, %[skip_state]\n\t" /* past the MTU: drop it up to its delimiter */
        "sts %[dstate], r25\n\t"
        "lds r25, %[oversize]\n\t"
        "inc r25\n\t"
        "sts %[oversize], r25\n\t"
        "rjmp 3f\n"
        "8:\n\t"
        "mov r25, r30\n\t"
        "inc r25\n\t"
        "sts %[dlen], r25\n\t"
        "ldi r31, 0\n\t"
        "subi r30, lo8(-(%[dbody]))\n\t"
        "sbci r31, hi8(-(%[dbody]))\n\t"
        "st Z, r24\n\t"
        "push r18\n\t"
        "push r19\n\t"
        "push r20\n\t"
        "push r21\n\t"
        "lds r18, %[dcrc]\n\t"
        "lds r19, %[dcrc]+1\n\t"
        "lds r20, %[dcrc]+2\n\t"
        "lds r21, %[dcrc]+3\n\t"
        "eor r24, r18\n\t" /* the table index; the planes are 256-aligned, in flash */
        "mov r30, r24\n\t"
        "ldi r31, hi8(%[planes])\n\t"
        "lpm r18, Z\n\t"
        "eor r18, r19\n\t"
        "inc r31\n\t"
        "lpm r19, Z\n\t"
        "eor r19, r20\n\t"
        "inc r31\n\t"
        "lpm r20, Z\n\t"
        "eor r20, r21\n\t"
        "inc r31\n\t"
        "lpm r21, Z\n\t"
        "sts %[dcrc], r18\n\t"
        "sts %[dcrc]+1, r19\n\t"
        "sts %[dcrc]+2, r20\n\t"
        "sts %[dcrc]+3, r21\n\t"
        "pop r21\n\t"
        "pop r20\n\t"
        "pop r19\n\t"
        "pop r18\n\t"
        "rjmp 3f\n"
        "4:\n\t"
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
        "lds r24, %[dbusy]\n\t" /* decode now unless someone holds the decoder */
        "lds r25, %[running]\n\t"
        "or r24, r25\n\t"
        "lds r25, %[pending]\n\t"
        "or r24, r25\n\t"
        "brne 3f\n\t"
        "push r0\n\t"
        "push r1\n\t"
        "clr r1\n\t"
        "push r18\n\t"
        "push r19\n\t"
        "push r20\n\t"
        "push r21\n\t"
        "push r22\n\t"
        "push r23\n\t"
        "push r26\n\t"
        "push r27\n\t"
        "call rx_isr_decode\n\t"
        "pop r27\n\t"
        "pop r26\n\t"
        "pop r23\n\t"
        "pop r22\n\t"
        "pop r21\n\t"
        "pop r20\n\t"
        "pop r19\n\t"
        "pop r18\n\t"
        "pop r1\n\t"
        "pop r0\n\t"
        "rjmp 3f\n"
        "2:\n\t"
        "lds r25, %[lost]\n\t" /* ring full */
        "inc r25\n\t"
        "sts %[lost], r25\n"
        "3:\n\t" /* and the transmitter's next byte, if it can take one (see below) */
        "lds r25, %[ucsra]\n\t"
        "sbrs r25, %[udre]\n\t"
        "rjmp 9f\n\t"
        "lds r30, %[ttail]\n\t"
        "lds r31, %[ttail]+1\n\t"
        "lds r24, %[thead]\n\t"
        "lds r25, %[thead]+1\n\t"
        "cp r30, r24\n\t"
        "cpc r31, r25\n\t"
        "breq 9f\n\t"
        "movw r24, r30\n\t"
        "subi r30, lo8(-(%[tbuf]))\n\t"
        "sbci r31, hi8(-(%[tbuf]))\n\t"
        "ld r30, Z\n\t"
        "sts %[udr], r30\n\t"
        "adiw r24, 1\n\t"
        "andi r25, %[hmask]\n\t"
        "sts %[ttail]+1, r25\n\t"
        "sts %[ttail], r24\n"
        "9:\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "out __SREG__, r30\n\t"
        "pop r30\n\t"
        "pop r25\n\t"
        "pop r24\n\t"
        "reti\n\t"
        :
        : [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)), [udr] "n"(_SFR_MEM_ADDR(UDR0)),
          [udre] "n"(UDRE0), [ttail] "i"(&tx_tail), [thead] "i"(&tx_head), [tbuf] "i"(tx_buf),
          [hmask] "n"((TX_SIZE - 1u) >> 8),
          [dor] "n"(DOR0), [lost] "i"(&rx_lost), [head] "i"(&rx_head), [tail] "i"(&rx_tail),
          [buf] "i"(rx_buf), [dbusy] "i"(&dec_busy), [running] "i"(&fast_running),
          [pending] "i"(&fast_pending), [dstate] "i"(&rxd.state), [dleft] "i"(&rxd.left),
          [dlen] "i"(&rxd.len), [dbody] "i"(rxd.body), [dcrc] "i"(&rxd.crc),
          [planes] "i"(fp_crc_planes), [body_state] "n"(FP_DEC_BODY),
          [idle_state] "n"(FP_DEC_IDLE), [skip_state] "n"(FP_DEC_SKIP), [mtu] "n"(FP_MTU),
          [dzero] "i"(&rxd.zero), [oversize] "i"(&rx_oversize));
}

/* One byte per UDRE interrupt (every 11 us at 1 Mbaud while sending), hand-written: it
 * saves 4 registers where the compiler's version saves 8 (45 of these per STATE).  If the
 * data register is not empty (simavr: the receive interrupt sent a byte since this one
 * was raised), it leaves the byte for the next one. */
ISR(USART0_UDRE_vect, ISR_NAKED) {
    __asm__ __volatile__(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r25\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "lds r24, %[ucsra]\n\t" /* (simavr: a byte the receive interrupt sent meanwhile) */
        "sbrs r24, %[udre]\n\t"
        "rjmp 2f\n\t"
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
          [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)), [udre] "n"(UDRE0),
          [mask] "n"(0xFF & ~(1 << UDRIE0)), [hmask] "n"((TX_SIZE - 1u) >> 8));
}

/* Free bytes in the transmit ring. */
static uint16_t uart_room(void *ctx) {
    (void)ctx;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = tx_tail; }
    return (uint16_t)((t - tx_head - 1u) & (TX_SIZE - 1u));
}

/* ------------------------------------------------------------------ transmit job */
/* A sample's frame is built, CRC'd and COBS-encoded into the transmit ring a step at a
 * time (job_step), so that a command arriving meanwhile waits one step, not a frame. */
#define JOB_CRC_STEP 24u
enum { JOB_IDLE = 0, JOB_DIGEST, JOB_PACK, JOB_CRC, JOB_COBS, JOB_COPY };
static fp_sample_t job_smp;
static uint8_t job_body[FP_MTU];
static uint8_t job_wire[FP_MAX_ENCODED];
static uint8_t job_len, job_pos, job_phase;
static uint32_t job_crc;
static uint16_t job_head; /* where the job writes (published to tx_head block by block) */
static uint16_t digest, digest_gen;
static uint8_t digest_valid;
static uint8_t reply_buf[FP_MAX_ENCODED]; /* a reply waiting for the job (uart_send) */
static uint8_t reply_len;
static void ring_put(const uint8_t *frame, uint8_t len);

static void job_start(void) {
    job_phase = job_smp.type == FP_STATE_COMPACT ? JOB_DIGEST : JOB_PACK;
}

/* One step: the digest of the outputs, packing the body, CRC of up to JOB_CRC_STEP bytes,
 * COBS, or the copy into the ring (published at once). */
static void job_step(void) {
    if (job_phase == JOB_IDLE) {
        return; /* (a reply finished it meanwhile: job_finish) */
    }
    if (job_phase == JOB_DIGEST) {
        if (!digest_valid || digest_gen != job_smp.outputs_gen) {
            digest = fp_valve_digest(&job_smp.msg.state.applied);
            digest_gen = job_smp.outputs_gen;
            digest_valid = 1;
        }
        job_phase = JOB_PACK;
        return;
    }
    if (job_phase == JOB_PACK) {
        job_len = fp_sample_body(&job_smp, digest, job_body);
        job_pos = 0;
        job_crc = 0;
        job_head = tx_head;
        job_phase = JOB_CRC;
        return;
    }
    if (job_phase == JOB_CRC) {
        uint8_t k = (uint8_t)(job_len - job_pos);
        if (k > JOB_CRC_STEP) {
            k = JOB_CRC_STEP;
        }
        job_crc = fp_crc32c(job_body + job_pos, k, job_crc);
        job_pos = (uint8_t)(job_pos + k);
        if (job_pos == job_len) {
            for (uint8_t i = 0; i < 4; i++) {
                job_body[job_len++] = (uint8_t)(job_crc >> (8 * i));
            }
            job_pos = 0;
            job_phase = JOB_COBS;
        }
        return;
    }
    if (job_phase == JOB_COBS) { /* the whole frame at once (~45 bytes: short) */
        job_len = (uint8_t)fp_cobs_encode(job_body, job_len, job_wire);
        job_wire[job_len++] = 0;
        job_phase = JOB_COPY;
        return;
    }
    uint8_t *buf = (uint8_t *)tx_buf; /* the UDRE interrupt reads only up to tx_head */
    uint16_t h = job_head;
    uint16_t first = (uint16_t)(TX_SIZE - h); /* up to the end of the ring, then from 0 */
    if (first > job_len) {
        first = job_len;
    }
    memcpy(buf + h, job_wire, first);
    memcpy(buf, job_wire + first, (size_t)(job_len - first));
    h = (uint16_t)((h + job_len) & (TX_SIZE - 1u));
    job_phase = JOB_IDLE;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        tx_head = h;
        UCSR0B |= _BV(UDRIE0);
    }
    if (reply_len) { /* the reply that came while this STATE was being encoded */
        ring_put(reply_buf, reply_len);
        reply_len = 0;
    }
}

static void job_finish(void) {
    while (job_phase) {
        job_step();
    }
}

/* Copy a frame into the ring behind tx_head and publish it (room checked by the caller). */
static void ring_put(const uint8_t *frame, uint8_t len) {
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
}

/* Queue a whole frame, or nothing if it does not fit: never wait (the core counts it).  A
 * reply goes after the STATE being encoded (its seq is the later one): it waits in
 * reply_buf for the job's last step, so that the frame handled next (a command behind a
 * PING, say) does not wait for the job too; a second reply meanwhile finishes the job. */
static uint8_t uart_send(void *ctx, const uint8_t *frame, uint8_t len) {
    if (job_phase != JOB_IDLE && !reply_len &&
        (uint16_t)len + FP_MAX_ENCODED <= uart_room(ctx)) {
        memcpy(reply_buf, frame, len);
        reply_len = len;
        return 1;
    }
    job_finish();
    if (len > uart_room(ctx)) {
        return 0;
    }
    ring_put(frame, len);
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

/* The four ports are written one after the other: first with only the coils that stay on
 * (every coil going off goes off), then with the new mask (every coil going on goes on),
 * so that a channel reversing (extend to contract) never has both coils on, not even for
 * the cycles between two port writes.  Interrupts off (the tick writes them too). */
static uint32_t coils_now;

static void coils_write(uint32_t m) {
    uint32_t keep = m & coils_now;
    PORTA = (uint8_t)keep; /* extend ch 0..7 */
    PORTC = (uint8_t)(keep >> 8); /* extend ch 8..15 */
    PORTL = (uint8_t)(keep >> 16); /* contract ch 0..7 */
    PORTB = (uint8_t)(keep >> 24); /* contract ch 8..15 */
    PORTA = (uint8_t)m;
    PORTC = (uint8_t)(m >> 8);
    PORTL = (uint8_t)(m >> 16);
    PORTB = (uint8_t)(m >> 24);
    coils_now = m;
}

static void __attribute__((noinline)) pwm_on_edge(void) {
    uint16_t n;
    coils_write(fp_pwm_edge(&pwm, &n));
    pwm_countdown = n;
}

/* The position of this tick in the PWM period and the largest duty whose on-time is over
 * there (fp_pwm_ended), kept by the tick: a command arriving needs them at once. */
static volatile uint16_t pwm_tick_pos;
static volatile uint8_t pwm_ended;
static const uint16_t *volatile pwm_ticks; /* the duty table of the plan in force */
static volatile uint16_t pwm_period_ticks;

/* The tick: count time, and switch the coils at a PWM edge (at most 17 per period). */
ISR(TIMER2_COMPA_vect) {
    uint32_t t = ticks + 1u;
    ticks = t;
    if ((int32_t)(t - wake_at) >= 0) {
        wake = 1;
    }
    uint16_t p = (uint16_t)(pwm_tick_pos + 1u);
    uint8_t e = pwm_ended;
    if (p >= pwm_period_ticks) {
        p = 0;
        e = 0;
    }
    pwm_tick_pos = p;
    const uint16_t *tk = pwm_ticks;
    while (tk && e < 99u && tk[e + 1u] <= p) { /* (no table before the first plan) */
        e++;
    }
    pwm_ended = e;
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

/* Device microseconds since boot: a 64-bit base kept by the main loop (as two 32-bit
 * halves: the AVR's generic 64-bit addition is slow) plus the 32-bit tick count since
 * (the tick interrupt stays free of 64-bit arithmetic). */
static uint32_t clk_base_lo, clk_base_hi;
static uint32_t clk_base_ticks;

/* Interrupts stay off throughout: the receive interrupt reads the clock too. */
static uint64_t now_us(void) {
    union {
        uint64_t v;
        uint32_t half[2]; /* little-endian: low half first (no 64-bit shift: a libgcc call) */
    } r;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        uint32_t t = ticks;
        uint8_t count = TCNT2;
        if (TIFR2 & _BV(OCF2A)) { /* wrapped, ISR not run yet */
            count = TCNT2;
            t++;
        }
        uint32_t d = t - clk_base_ticks;
        if (d >= 256u) { /* keeps d * TICK_US + count * 2 within 16 bits */
            uint32_t add = d * TICK_US;
            clk_base_lo += add;
            clk_base_hi += clk_base_lo < add;
            clk_base_ticks = t;
            d = 0;
        }
        uint16_t small = (uint16_t)((uint16_t)d * TICK_US + (uint16_t)(count << 1));
        r.half[0] = clk_base_lo + small;
        r.half[1] = clk_base_hi + (r.half[0] < small);
    }
    return r.v;
}

/* The low 32 bits of now_us() without its 64-bit work (the command path: ~40 cycles where
 * now_us takes ~170), and the whole time from them (widen_us).  Both read the clock base
 * that only now_us moves, in the main loop with interrupts off: an interrupt calling both
 * sees the same base. */
static uint32_t now_us_lo(void) {
    uint32_t t;
    uint8_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        t = ticks;
        count = TCNT2;
        if (TIFR2 & _BV(OCF2A)) { /* wrapped, ISR not run yet (as in now_us) */
            count = TCNT2;
            t++;
        }
    }
    uint32_t d = t - clk_base_ticks;
    uint32_t off = d < 256u ? (uint16_t)((uint16_t)d * TICK_US) : d * TICK_US;
    return clk_base_lo + off + (uint16_t)(count << 1);
}

static uint64_t widen_us(uint32_t lo) {
    union {
        uint64_t v;
        uint32_t half[2];
    } r;
    uint32_t off = lo - clk_base_lo;
    r.half[0] = lo;
    r.half[1] = clk_base_hi + (lo < off); /* (a carry out of the low half) */
    return r.v;
}

/* The pins of a valid CMD the moment it arrived (pwm_fast): the tick interrupt's edges
 * are held until its plan is installed (pwm_apply, right after the core applied it). */
static volatile uint8_t pwm_frozen;
static volatile uint8_t fast_gen; /* +1 per pwm_fast: a plan made before it is stale */

/* Drive the coils to a command's raw valve block now, at the current position of the
 * period (the mask its plan will give there), and hold the tick interrupt's edges until
 * its plan is installed.  An invalid block moves nothing. */
static void pwm_fast(const uint8_t *block) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        uint32_t mask;
        if (fp_pwm_mask_block(block, pwm_ended, &mask)) {
            coils_write(mask);
            pwm_frozen = 1;
            pwm_countdown = 0xFFFFu;
            fast_gen++;
        }
    }
}

/* The plan the main loop is asked for (pwm_request, inside the core) and makes outside
 * it (pwm_apply), so that the next command never waits for a plan. */
static fp_valves_t plan_out;
static uint16_t plan_out_gen, plan_period_ms, seen_gen, seen_period;
static uint8_t plan_want; /* 0 nothing, 1 resume the plan in force, 2 a new plan */

/* Inside the core: what the outputs need now. */
static void pwm_request(const fp_device_t *d) {
    if (d->outputs_gen != seen_gen || d->config.pwm_period_ms != seen_period) {
        plan_out = d->outputs;
        plan_out_gen = d->outputs_gen;
        plan_period_ms = d->config.pwm_period_ms;
        plan_want = 2;
    } else if (pwm_frozen && !plan_want) {
        plan_want = 1; /* a command gave the same outputs: the plan in force holds */
    }
}

/* Outside the core: build the plan asked for in the spare buffer and hand it to the tick
 * interrupt at the current position of the period (a few microseconds with interrupts
 * off), the coils set at once - unless a newer command's pins went out meanwhile (its
 * own request follows: the core has not applied it yet). */
static void pwm_apply(void) {
    while (plan_want) {
        uint8_t want = plan_want, gen = fast_gen, spare = plan_cur;
        plan_want = 0;
        if (want == 2) {
            spare = (uint8_t)(plan_cur ^ 1u);
            fp_pwm_plan(&plans[spare], &plan_out, (uint16_t)(plan_period_ms * TICKS_PER_MS));
        }
        const fp_pwm_plan_t *plan = &plans[spare];
        uint16_t pos0;
        uint32_t tick0;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            pos0 = pwm_tick_pos;
            tick0 = ticks;
        }
        uint16_t p0 = pos0 >= plan->period ? (uint16_t)(pos0 % plan->period) : pos0;
        uint8_t ended = fp_pwm_ended(plan, p0); /* (outside: a search of the duty table) */
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            if (gen == fast_gen) {
                uint16_t n, pos = p0;
                for (uint32_t k = ticks - tick0; k; k--) { /* the ticks since */
                    if (++pos >= plan->period) {
                        pos = 0;
                        ended = 0;
                    }
                    while (ended < 99u && plan->ticks[ended + 1u] <= pos) {
                        ended++;
                    }
                }
                coils_write(fp_pwm_seek(&pwm, plan, pos, &n));
                pwm_countdown = n;
                pwm_frozen = 0;
                pwm_tick_pos = pos;
                pwm_period_ticks = plan->period;
                pwm_ticks = plan->ticks;
                pwm_ended = ended;
                plan_cur = spare;
                if (want == 2) {
                    seen_gen = plan_out_gen;
                    seen_period = plan_period_ms;
                }
            }
        }
    }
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
static uint8_t frames_handled; /* since the main loop last looked */
static fp_status_t fast_st;       /* the frame rx_isr_decode decoded (pending) */
static uint64_t fast_t0;          /* and the device time its pins moved at */
/* A PING, GET_COUNTERS or GET_STATE changes nothing a command's checks read, so
 * rx_isr_decode copies it out (ro_pending) and decodes on: a command right behind it has
 * its pins moved at its own delimiter, not after the main loop answered the request. */
static uint8_t ro_body[FP_HEADER_SIZE + 8u + FP_CRC_SIZE];
static uint8_t ro_len;
static uint64_t ro_t0;

static uint8_t is_read_only(uint8_t type, uint8_t len) {
    return (type == FP_PING || type == FP_GET_COUNTERS || type == FP_GET_STATE) &&
           len <= sizeof ro_body;
}

/* The frame in rxd ended with status st at device time t0 (its pins moved already if it
 * is a valid CMD): the core applies it for good and asks for its PWM plan (made when the
 * main loop calls pwm_apply: the next command never waits for a plan).  Only the main
 * loop calls this, while the receive interrupt does not decode (a frame is pending, or
 * the main loop holds the decoder), so the interrupt never reads the core meanwhile. */
static void rx_handle_body(fp_status_t st, const uint8_t *body, uint8_t len, uint64_t t0) {
    GPIOR0 = 2;
    fp_device_rx_frame(&dev, st, body, len, t0);
    pwm_request(&dev);
    GPIOR0 = 0;
    frames_handled = 1;
}

static void rx_handle(fp_status_t st, uint64_t t0) {
    rx_handle_body(st, rxd.body, rxd.len, t0);
}

/* The command path: the moment a frame's delimiter is decoded, a valid CMD's pins move
 * (only the checks stood between the delimiter and the pins).  fp_device_cmd_block only
 * reads the core: the receive interrupt calls this while the main loop may be polling
 * the watchdog or taking a sample (neither changes what it reads, but the state byte,
 * whose change it foresees: it decides as the watchdog at t0 would). */
static void __attribute__((noinline)) rx_ended(fp_status_t st, uint32_t t0) {
    const uint8_t *block =
        st == FP_ST_OK ? fp_device_cmd_block(&dev, rxd.body, rxd.len, t0) : 0;
    if (block) {
        pwm_fast(block);
    }
}

/* The main loop decodes what the interrupt left in the ring while a frame waited: a step
 * at a time with interrupts off (a step never interrupts the interrupt's own), the frames
 * it ends handled with interrupts on (dec_busy: the interrupt only queues meanwhile). */
static void rx_backlog(void) {
    for (;;) {
        cli();
        if (rx_tail == rx_head || fast_pending || ro_pending) {
            sei();
            return; /* (the frames before come first: the main loop comes back) */
        }
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)(rx_tail + 1u);
        fp_status_t st = fp_decoder_step(&rxd, b); /* interrupts off: see rx_isr_decode */
        if (st == FP_ST_PENDING) {
            sei();
            continue;
        }
        if (st == FP_ST_OVERSIZE) { /* reported mid-frame; the rest is skipped */
            sei();
            dev.counters.framing_errors++;
            continue;
        }
        dec_busy = 1; /* rxd holds a frame: the interrupt only queues bytes meanwhile */
        uint64_t t0 = now_us();
        sei();
        rx_ended(st, (uint32_t)t0);
        rx_handle(st, t0);
        dec_busy = 0;
    }
}

/* The frames the receive interrupt decoded (and whose pins it moved), handled in order at
 * their own times (a read-only request copied out came first), then whatever waited. */
static void handle_pending(void) {
    if (ro_pending) {
        rx_handle_body(FP_ST_OK, ro_body, ro_len, ro_t0);
        ro_pending = 0;
    }
    if (fast_pending) {
        rx_handle(fast_st, fast_t0);
        fast_pending = 0; /* (the interrupt decodes again from here) */
    }
    rx_backlog();
}

/* Device time for the core (the watchdog, a sample): read after every frame decoded so
 * far was handled, with interrupts off, so that the core sees everything in time order
 * (a frame the interrupt decodes later has a later time). */
static uint64_t core_now(void) {
    for (;;) {
        cli();
        if (!fast_pending && !ro_pending) {
            uint64_t t = now_us(); /* (keeps interrupts off: ATOMIC_RESTORESTATE) */
            sei();
            return t;
        }
        sei();
        handle_pending();
    }
}

/* Called by rx_isr_decode (interrupts on, fast_pending set) at the end of a frame: move a
 * valid CMD's pins and leave the frame to the main loop. */
static void __attribute__((noinline)) rx_isr_frame(fp_status_t st) {
    uint32_t t0 = now_us_lo();
    rx_ended(st, t0);
    fast_st = st;
    fast_t0 = widen_us(t0);
    wake = 1; /* (fast_pending is set: the main loop runs only after this returns) */
}

/* Called by the receive interrupt with interrupts off, when no frame waits and no other
 * rx_isr_decode runs: decode what is in the ring, a step at a time with interrupts off
 * (on between steps), and at the end of a frame move a valid CMD's pins (interrupts on:
 * a byte arriving meanwhile joins the ring) and leave the frame to the main loop. */
void rx_isr_decode(void) {
    fast_running = 1;
    for (;;) {
        if (rx_tail == rx_head) {
            fast_running = 0;
            return;
        }
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)(rx_tail + 1u);
        fp_status_t st = fp_decoder_step(&rxd, b);
        if (st == FP_ST_PENDING || st == FP_ST_OVERSIZE) {
            if (st == FP_ST_OVERSIZE) {
                rx_oversize++;
            }
            sei(); /* between two steps: the interrupts (this one's next byte too) */
            __asm__ __volatile__("nop");
            cli();
            continue;
        }
        if (st == FP_ST_OK && !ro_pending && is_read_only(rxd.body[1], rxd.len)) {
            ro_pending = 1; /* (only this function writes ro_body; rxd waits in DONE for its
                             * next step, so neither interrupt path touches it meanwhile) */
            sei();
            memcpy(ro_body, (const uint8_t *)rxd.body, rxd.len);
            ro_len = rxd.len;
            ro_t0 = widen_us(now_us_lo());
            wake = 1;
            cli();
            continue;
        }
        fast_pending = 1; /* before interrupts are on: rxd is the frame's until handled */
        sei();
        rx_isr_frame(st);
        cli();
        fast_running = 0;
        return; /* the frame in rxd is handled before another byte is decoded */
    }
}

/* The main loop's share of receiving: the frame the interrupt decoded, what it left. */
static void rx_decode_work(void);

static inline __attribute__((always_inline)) void rx_decode(void) {
    if (fast_pending || ro_pending || rx_tail != rx_head || rx_oversize || plan_want) {
        rx_decode_work();
    }
}

/* An 8-bit count the RX ISR adds to, read and cleared in one step. */
static inline uint8_t take_isr_count(volatile uint8_t *count) {
    uint8_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        n = *count;
        *count = 0;
    }
    return n;
}

static void __attribute__((noinline)) rx_decode_work(void) {
    handle_pending(); /* (and the backlog) */
    if (rx_oversize) {
        dev.counters.framing_errors += take_isr_count(&rx_oversize);
    }
    pwm_apply();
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
    /* the time base first, so that device time counts from the reset, not from the end of
     * the initialisation (the CRC tables, the EEPROM); the tick interrupt does nothing
     * else until the PWM plan is in place (its countdown starts at 0: 13 s away) */
    timer_init();
    sei();
    uint32_t boots = boot_count_increment();
    fp_hal_t hal = {uart_send, uart_room, 0};
    fp_device_init(&dev, &hal, boots, cause, MAX_RATE_HZ, LINE_BITS_PER_S);
    fp_decoder_init(&rxd);
    fp_pwm_plan(&plans[0], &dev.outputs, (uint16_t)(dev.config.pwm_period_ms * TICKS_PER_MS));
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        uint16_t to_next;
        coils_write(fp_pwm_seek(&pwm, &plans[0], 0, &to_next));
        pwm_countdown = to_next;
        pwm_tick_pos = 0;
        pwm_period_ticks = plans[0].period;
        pwm_ticks = plans[0].ticks;
        pwm_ended = fp_pwm_ended(&plans[0], 0);
    }
    uart_init();
    /* one idle delimiter: ends a frame a reset may have cut short on the line, so the
     * host's decoder does not glue it to our first frame (spec.md section 2, idle fill) */
    static const uint8_t idle = 0;
    uart_send(0, &idle, 1);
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
        uint8_t worked = 0;
        uint64_t t0 = 0;
        uint32_t t;
        rx_decode(); /* (a frame the interrupt decoded is handled here) */
        if (frames_handled) {
            frames_handled = 0;
            t0 = now_us();
            worked = 1;
            if (dev.next_sample_us != seen_next_sample) { /* a HELLO */
                seen_next_sample = dev.next_sample_us;
                scan_for = 0xFFFFFFFFUL; /* sample 0 of the new session gets its own scan */
                ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks; }
                sample_tick = sample_tick_after(t, t0, &dev);
            }
        }
        if (rx_lost) {
            dev.counters.rx_overflows += take_isr_count(&rx_lost);
        }
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks; }
        if (t != last_tick) {
            last_tick = t;
            if ((uint32_t)(t - last_ms_tick) >= TICKS_PER_MS) {
                uint64_t now = core_now();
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
            if (!adc_busy && scan_for != dev.sample_seq &&
                (int32_t)(t - (sample_tick - SCAN_TICKS)) >= 0) {
                scan_for = dev.sample_seq; /* one scan per sample (however its tick moves) */
                adc_start_scan();
            }
            if ((int32_t)(t - sample_tick) >= 0) {
                job_finish(); /* (the previous sample's frame, if still being encoded) */
                uint64_t now = core_now();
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
                    if (fp_device_sample_take(&dev, now, adc, di, &job_smp)) {
                        job_start(); /* built and encoded below, a step at a time */
                    }
                    GPIOR0 = 0;
                }
                seen_next_sample = dev.next_sample_us;
                sample_tick = sample_tick_after(t, now, &dev);
                if (sample_tick == t) {
                    sample_tick = t + 1u;
                }
            }
        }
        while (job_phase) { /* the sample's frame, a step at a time (the receive interrupt
                             * decodes and moves pins meanwhile) */
            rx_decode();
            job_step();
        }
        if (worked) {
            rx_decode();
            pwm_request(&dev); /* (the watchdog may have made the outputs safe) */
            pwm_apply();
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
            if (!adc_busy && scan_for != dev.sample_seq && (int32_t)(scan_at - at) < 0) {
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
        /* sleep until a tick with work or a decoded frame (the receive interrupt decodes
         * each byte as it arrives, and moves a command's pins at its delimiter); the other
         * interrupts (A/D, UART transmit) go straight back to sleep.  `sei; sleep` is
         * atomic: no wake-up is missed. */
        for (;;) {
            cli();
            if (wake || fast_pending || ro_pending || rx_tail != rx_head) {
                sei();
                break;
            }
            sei();
            sleep_cpu();
            /* a window for pending interrupts before the next cli (simavr services
             * them two instructions after sei; the real part after one) */
            __asm__ __volatile__("nop\n\tnop\n\tnop\n\tnop");
        }
    }
}
