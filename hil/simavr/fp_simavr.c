/* fp_simavr.c - the fourphase board harness: the real firmware ELF in simavr.
 *
 *   fp_simavr --elf firmware.elf [--lockstep] [--plant SOCKET] [--stats-ms N]
 *             [--stock-uart-pty]
 *
 * - UART0 is bridged to a pty we open ourselves (posix_openpt) through simavr's UART
 *   IRQs; its slave path is the FIRST line printed on stdout.  (--stock-uart-pty uses
 *   simavr's uart_pty part instead, for comparison benchmarks.)
 * - The plant socket (a Unix stream socket the Python side listens on) carries, per
 *   millisecond of AVR time, one OUT record (coil on-times) and one IN record (A/D
 *   millivolts and digital inputs).  Wire format: README.md.
 * - Real time (default): AVR time tracks CLOCK_MONOTONIC; the plant is not waited for.
 *   Lock-step (--lockstep): as fast as possible, each millisecond waits for the plant.
 * - Signals: SIGUSR1 = hardware reset (prints "reset N"), SIGUSR2 = print a "stats" line,
 *   SIGTERM/SIGINT = quit.  --stats-ms N also prints stats every N ms of AVR time.
 * - --host SPEC: a scripted host instead of the pty (fp_host.h), as fast as possible: the
 *   run ends when its script does, with a "stats" line and a "host" summary line.
 * - --timing FILE: decode the UART traffic with the firmware's own codec and write, in
 *   simulated cycles, every command's last byte to the first coil pin it moved ("cmd")
 *   and every PING's last byte to its PONG's last byte ("ping").  The line is modelled
 *   as simavr clocks it: byte k of what the host sent ends one byte time after the later
 *   of its arrival and the end of byte k-1.
 *
 * simavr 1.6 limits worked around here: its ADC models only channels 0..7 and does not
 * store ADCSRB, so the harness owns the ADCL/ADCH reads (all 16 channels from the plant)
 * and the ADCSRB write; its default sleep callback usleeps, so pacing is done here.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/parts/uart_pty.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_io.h>

#include "fp_codec.h"
#include "fp_host.h"

#define F_CPU 16000000ULL
#define CYC_PER_US (F_CPU / 1000000ULL)
#define CHUNK_US 100ULL
#define CHUNK_CYC (CHUNK_US * CYC_PER_US)
#define MS_CYC (1000ULL * CYC_PER_US)

/* ATmega2560 data addresses */
#define A_GPIOR0 0x3E
#define A_MCUSR 0x54
#define A_ADCL 0x78
#define A_ADCH 0x79
#define A_ADCSRB 0x7B
#define A_ADMUX 0x7C
#define A_UCSR0A 0xC0
#define A_UBRR0L 0xC4
#define A_UBRR0H 0xC5

#define N_ADC 16
#define N_DI 12
#define N_COILS 32

/* Plant socket records (little-endian, packed; see README.md). */
#define OUT_SIZE (8 + 2 * N_COILS) /* u64 t_us, u16 on_us[32]: extend 0..15, contract 0..15 */
#define IN_SIZE (2 * N_ADC + 2)    /* u16 adc_mv[16], u16 di */

static avr_t *avr;
static int lockstep;
static unsigned max_lag_us = 4000; /* --max-lag-us: real-time tolerance before a slip */
static volatile sig_atomic_t want_reset, want_quit, want_stats;
static FILE *timing; /* --timing FILE */

/* ------------------------------------------------------------------ stats */
typedef struct {
    uint64_t n, cycles, min, max;
} section_t;

static struct {
    uint64_t cycle0, sleep, rx_bytes, tx_bytes, tx_dropped;
    int64_t lag_max_us, lag_sum_us;
    uint64_t lag_n;
    uint32_t slips, both_on, plant_drops, xoff_waits;
    section_t sec[4];
} st;

static uint8_t sec_cur;
static uint64_t sec_start;

static void stats_reset(void) {
    memset(&st, 0, sizeof st);
    st.cycle0 = avr->cycle;
    for (int i = 0; i < 4; i++) {
        st.sec[i].min = UINT64_MAX;
    }
}

static void stats_print(void) {
    uint64_t cycles = avr->cycle - st.cycle0;
    double load = cycles ? 1.0 - (double)st.sleep / (double)cycles : 0.0;
    printf("stats t_us=%llu cycles=%llu sleep=%llu load=%.4f lag_max_us=%lld "
           "lag_mean_us=%.1f slips=%u "
           "rx_bytes=%llu tx_bytes=%llu tx_dropped=%llu both_on=%u plant_drops=%u",
           (unsigned long long)(avr->cycle / CYC_PER_US), (unsigned long long)cycles,
           (unsigned long long)st.sleep, load, (long long)st.lag_max_us,
           st.lag_n ? (double)st.lag_sum_us / (double)st.lag_n : 0.0, st.slips,
           (unsigned long long)st.rx_bytes, (unsigned long long)st.tx_bytes,
           (unsigned long long)st.tx_dropped, st.both_on, st.plant_drops);
    static const char *names[4] = {"none", "sample", "rxframe", "rxbyte"};
    for (int i = 1; i < 4; i++) {
        section_t *s = &st.sec[i];
        printf(" %s_n=%llu %s_cyc_min=%llu %s_cyc_mean=%.1f %s_cyc_max=%llu", names[i],
               (unsigned long long)s->n, names[i], (unsigned long long)(s->n ? s->min : 0),
               names[i], s->n ? (double)s->cycles / (double)s->n : 0.0, names[i],
               (unsigned long long)s->max);
    }
    printf("\n");
    fflush(stdout);
    if (timing) {
        fflush(timing);
    }
    stats_reset();
}

static void sleep_cb(avr_t *a, avr_cycle_count_t how_long) {
    (void)a;
    st.sleep += how_long + 1;
}

static void gpior0_write(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)param;
    a->data[addr] = v;
    if (sec_cur && sec_cur < 4) {
        section_t *s = &st.sec[sec_cur];
        uint64_t d = a->cycle - sec_start;
        s->n++;
        s->cycles += d;
        if (d < s->min) s->min = d;
        if (d > s->max) s->max = d;
    }
    sec_cur = v;
    sec_start = a->cycle;
}

/* ------------------------------------------------------------------ A/D */
static uint16_t adc_counts[N_ADC];
static avr_io_write_t orig_adcsrb_w;
static void *orig_adcsrb_param;

static uint8_t adc_read(avr_t *a, avr_io_addr_t addr, void *param) {
    (void)param;
    uint8_t admux = a->data[A_ADMUX];
    unsigned ch = (admux & 7u) | ((a->data[A_ADCSRB] & 0x08u) ? 8u : 0u);
    uint16_t v = adc_counts[ch];
    if (admux & 0x20u) {
        v = (uint16_t)(v << 6); /* ADLAR */
    }
    a->data[A_ADCL] = (uint8_t)v;
    a->data[A_ADCH] = (uint8_t)(v >> 8);
    return a->data[addr];
}

static void adcsrb_write(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)param;
    if (orig_adcsrb_w) {
        orig_adcsrb_w(a, addr, v, orig_adcsrb_param);
    }
    a->data[addr] = v;
}

static void adc_hook(void) {
    int l = AVR_DATA_TO_IO(A_ADCL), h = AVR_DATA_TO_IO(A_ADCH), b = AVR_DATA_TO_IO(A_ADCSRB);
    avr->io[l].r.c = adc_read;
    avr->io[l].r.param = NULL;
    avr->io[h].r.c = adc_read;
    avr->io[h].r.param = NULL;
    if (avr->io[b].w.c != adcsrb_write) {
        orig_adcsrb_w = avr->io[b].w.c;
        orig_adcsrb_param = avr->io[b].w.param;
        avr->io[b].w.c = adcsrb_write;
        avr->io[b].w.param = NULL;
    }
}

/* ------------------------------------------------------------------ digital inputs */
static const struct {
    char port;
    uint8_t bit;
} di_pins[N_DI] = {{'D', 0}, {'D', 1}, {'D', 2}, {'D', 3}, {'D', 7}, {'G', 0},
                   {'G', 1}, {'G', 2}, {'H', 3}, {'H', 4}, {'H', 5}, {'H', 6}};
static uint16_t di_now;
static int di_valid;

static void di_apply(uint16_t di, int force) {
    for (int i = 0; i < N_DI; i++) {
        uint16_t bit = (uint16_t)(1u << i);
        if (force || !di_valid || ((di ^ di_now) & bit)) {
            avr_irq_t *irq =
                avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(di_pins[i].port), di_pins[i].bit);
            avr_raise_irq(irq, (di & bit) ? 0 : 1); /* closed switch pulls the pin low */
        }
    }
    di_now = di;
    di_valid = 1;
}

/* ------------------------------------------------------------------ timing (--timing) */
static fp_decoder_t tm_in, tm_out; /* host -> AVR and AVR -> host, as on the wire */
static uint64_t line_free;          /* cycle at which the host -> AVR line is idle again */
static uint64_t cmd_end;            /* last byte of a command not yet seen at the pins */
static uint64_t rx_in, rx_taken;    /* bytes put on the line, receive interrupts started */
static uint64_t cmd_byte;           /* byte number of that command's last byte */
static uint64_t cmd_isr;            /* cycle its receive interrupt started (0: not yet) */
static uint64_t last_rxc, cmd_rxc;  /* the last receive-complete; that of its last byte */
static uint8_t cmd_sec;             /* the firmware section running when that interrupt came */
static uint64_t ping_end[8];        /* last bytes of PINGs not yet answered, in order */
static unsigned ping_n;

/* Cycles per byte on UART0 as simavr 1.6 clocks it: (UBRR+1) * 8 (U2X) or 16, times 11
 * bits (it counts a parity bit even with none configured). */
static uint64_t uart_byte_cycles(void) {
    unsigned ubrr = avr->data[A_UBRR0L] | ((avr->data[A_UBRR0H] & 0x0Fu) << 8);
    unsigned per_bit = (ubrr + 1u) * ((avr->data[A_UCSR0A] & 0x02u) ? 8u : 16u);
    return (uint64_t)per_bit * 11u;
}

/* A host byte entered the UART at the current cycle. */
static void timing_in(uint8_t b) {
    rx_in++;
    uint64_t start = avr->cycle > line_free ? avr->cycle : line_free;
    line_free = start + uart_byte_cycles();
    fp_frame_t f;
    if (fp_decoder_push(&tm_in, b, &f) != FP_ST_OK) {
        return;
    }
    if (f.type == FP_CMD) {
        cmd_end = line_free;
        cmd_byte = rx_in;
        cmd_isr = 0;
        cmd_rxc = 0;
        cmd_sec = 0xFF;
    } else if (f.type == FP_PING && ping_n < 8) {
        ping_end[ping_n++] = line_free;
    }
}

/* The AVR started sending a byte at the current cycle (it ends one byte time later). */
static void timing_out(uint8_t b) {
    fp_frame_t f;
    if (fp_decoder_push(&tm_out, b, &f) == FP_ST_OK && f.type == FP_PONG && ping_n) {
        uint64_t end = avr->cycle + uart_byte_cycles();
        fprintf(timing, "ping %llu %llu\n", (unsigned long long)ping_end[0],
                (unsigned long long)(end - ping_end[0]));
        memmove(ping_end, ping_end + 1, --ping_n * sizeof ping_end[0]);
    }
}

/* The receive interrupt started running (one per byte taken from the UART). */
static void timing_rx_isr(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (value) {
        if (++rx_taken == cmd_byte) {
            cmd_isr = avr->cycle;
            cmd_rxc = last_rxc; /* (the next byte's comes only after this one is read) */
            cmd_sec = sec_cur;
        }
    }
}

/* The UART raised receive-complete (simavr delivers a byte one byte time after the
 * previous one was read from UDR, so its bytes fall behind the line's pace a little). */
static void timing_rxc(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (value) {
        last_rxc = avr->cycle;
    }
}

/* A coil pin changed at `cycle`. */
static void timing_pins(uint64_t cycle) {
    if (cmd_end && cycle >= cmd_end) {
        fprintf(timing, "cmd %llu %llu %lld %u %lld\n", (unsigned long long)cmd_end,
                (unsigned long long)(cycle - cmd_end),
                cmd_isr ? (long long)(cmd_isr - cmd_end) : -1LL, cmd_sec,
                cmd_rxc ? (long long)(cycle - cmd_rxc) : -1LL);
        cmd_end = 0;
    }
}

/* ------------------------------------------------------------------ coils */
static const char coil_ports[4] = {'A', 'C', 'L', 'B'}; /* mask bytes 0..3 */
static uint32_t coils;
static uint64_t on_since[N_COILS], on_acc[N_COILS];

static void coils_set(uint32_t mask, uint64_t cycle) {
    uint32_t changed = mask ^ coils;
    if (changed && timing) {
        timing_pins(cycle);
    }
    for (int b = 0; changed; b++, changed >>= 1) {
        if (!(changed & 1u)) {
            continue;
        }
        if (mask & (1UL << b)) {
            on_since[b] = cycle;
        } else {
            on_acc[b] += cycle - on_since[b];
        }
    }
    coils = mask;
    if ((coils & 0xFFFFu) & (coils >> 16)) {
        st.both_on++;
    }
}

static void port_notify(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    unsigned k = (unsigned)(uintptr_t)param;
    uint32_t mask = (coils & ~(0xFFUL << (8 * k))) | ((uint32_t)(value & 0xFFu) << (8 * k));
    coils_set(mask, avr->cycle);
}

/* Close the accounting window at `cycle`; on_us[32] = on-time of each coil in it. */
static void coils_close(uint64_t cycle, uint16_t *on_us) {
    for (int b = 0; b < N_COILS; b++) {
        if ((coils & (1UL << b)) && cycle > on_since[b]) {
            on_acc[b] += cycle - on_since[b];
            on_since[b] = cycle;
        }
        uint64_t us = (on_acc[b] + CYC_PER_US / 2) / CYC_PER_US;
        on_us[b] = (uint16_t)(us > 1000 ? 1000 : us);
        on_acc[b] = 0;
    }
}

/* ------------------------------------------------------------------ UART bridge */
static int pty_master = -1, pty_slave = -1;
static char pty_name[128];
static int uart_xoff;
static uint8_t out_buf[1 << 16];
static size_t out_len;
static uint8_t in_buf[4096];
static size_t in_len, in_pos;
static uart_pty_t stock_pty;
static int use_stock, stock_sleep;
static int host_mode; /* --host: the scripted host feeds in_buf, no pty */

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    st.tx_bytes++;
    if (timing) {
        timing_out((uint8_t)value);
    }
    if (host_mode) {
        host_device_byte((uint8_t)value, avr->cycle + uart_byte_cycles());
        return; /* no pty */
    }
    if (out_len < sizeof out_buf) {
        out_buf[out_len++] = (uint8_t)value;
    } else {
        st.tx_dropped++;
    }
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    (void)param;
    uart_xoff = 0;
}

static void uart_xoff_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    (void)param;
    uart_xoff = 1;
}

static void uart_flags(void) {
    if (stock_sleep) {
        return; /* keep simavr's defaults (POLL_SLEEP: usleep while the firmware polls) */
    }
    uint32_t f = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
    f &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
}

static int pty_open(void) {
    pty_master = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (pty_master < 0 || grantpt(pty_master) || unlockpt(pty_master)) {
        perror("posix_openpt");
        return -1;
    }
    const char *name = ptsname(pty_master);
    if (!name) {
        perror("ptsname");
        return -1;
    }
    snprintf(pty_name, sizeof pty_name, "%s", name);
    /* keep the slave open (so the master never sees a hang-up) and raw (no echo) */
    pty_slave = open(pty_name, O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (pty_slave < 0) {
        perror("open pty slave");
        return -1;
    }
    struct termios t;
    tcgetattr(pty_slave, &t);
    cfmakeraw(&t);
    tcsetattr(pty_slave, TCSANOW, &t);
    return 0;
}

static void uart_connect(void) {
    if (use_stock) {
        /* simavr's own part (threaded, its own pty); it prints to stdout: send that to
         * stderr so our first stdout line stays the pty path */
        fflush(stdout);
        int saved = dup(1);
        dup2(2, 1);
        uart_pty_init(avr, &stock_pty);
        uart_pty_connect(&stock_pty, '0');
        fflush(stdout);
        dup2(saved, 1);
        close(saved);
        snprintf(pty_name, sizeof pty_name, "%s", stock_pty.port[0].slavename);
        return;
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff_cb, NULL);
}

static int trace;
static uint64_t mono_us(void);

/* Move bytes host -> AVR (while its input FIFO has room) and AVR -> host. */
static void uart_pump(void) {
    if (use_stock) {
        return;
    }
    if (in_pos == in_len && !host_mode) {
        ssize_t n = read(pty_master, in_buf, sizeof in_buf);
        in_pos = 0;
        in_len = n > 0 ? (size_t)n : 0;
        if (trace && n > 0)
            fprintf(stderr, "T rd %llu wall %llu n %zd\n", (unsigned long long)(avr->cycle / 16),
                    (unsigned long long)mono_us(), n);
    }
    avr_irq_t *in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    while (in_pos < in_len && !uart_xoff) {
        if (timing) {
            timing_in(in_buf[in_pos]);
        }
        avr_raise_irq(in, in_buf[in_pos++]);
        st.rx_bytes++;
    }
    if (in_pos < in_len && uart_xoff) {
        st.xoff_waits++;
    }
    if (out_len) {
        ssize_t n = write(pty_master, out_buf, out_len);
        if (trace && n > 0)
            fprintf(stderr, "T wr %llu wall %llu n %zd last %02x\n",
                    (unsigned long long)(avr->cycle / 16), (unsigned long long)mono_us(), n,
                    out_buf[n - 1]);
        if (n > 0) {
            memmove(out_buf, out_buf + n, out_len - (size_t)n);
            out_len -= (size_t)n;
        } else if (n < 0 && errno == EAGAIN && out_len > 8192) {
            /* nobody reads the pty: drop, as a UART with no listener would */
            st.tx_dropped += out_len;
            out_len = 0;
        }
    }
}

/* The scripted host's bytes, at the exact cycle they are due (a cycle timer). */
static avr_cycle_count_t host_timer(avr_t *a, avr_cycle_count_t when, void *param);

static void host_arm(void) {
    uint64_t due = host_next_due();
    avr_cycle_timer_cancel(avr, host_timer, NULL);
    if (due != UINT64_MAX) {
        avr_cycle_timer_register(avr, due > avr->cycle ? due - avr->cycle : 1, host_timer, NULL);
    }
}

static avr_cycle_count_t host_timer(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)when;
    (void)param;
    if (in_pos == in_len) {
        in_pos = in_len = 0;
    }
    size_t room = sizeof in_buf - in_len;
    in_len += (size_t)host_take(a->cycle, in_buf + in_len, room > 512 ? 512 : (int)room);
    uart_pump(); /* into the UART now, as far as its FIFO takes them */
    uint64_t due = host_next_due();
    if (due == UINT64_MAX) {
        return 0;
    }
    return due > a->cycle ? due : a->cycle + 1;
}

/* ------------------------------------------------------------------ plant socket */
static int plant_fd = -1;
static uint8_t plant_in[IN_SIZE];
static size_t plant_in_len;

static int plant_connect(const char *path) {
    struct sockaddr_un sa;
    memset(&sa, 0, sizeof sa);
    sa.sun_family = AF_UNIX;
    snprintf(sa.sun_path, sizeof sa.sun_path, "%s", path);
    plant_fd = socket(AF_UNIX, SOCK_STREAM, 0);
    if (plant_fd < 0 || connect(plant_fd, (struct sockaddr *)&sa, sizeof sa) < 0) {
        fprintf(stderr, "fp_simavr: cannot connect plant socket %s: %s\n", path,
                strerror(errno));
        return -1;
    }
    return 0;
}

static void plant_apply(const uint8_t *r) {
    for (int i = 0; i < N_ADC; i++) {
        uint32_t mv = (uint32_t)(r[2 * i] | (r[2 * i + 1] << 8));
        uint32_t c = mv * 1024u / 5000u;
        adc_counts[i] = (uint16_t)(c > 1023 ? 1023 : c);
    }
    di_apply((uint16_t)((r[2 * N_ADC] | (r[2 * N_ADC + 1] << 8)) & 0x0FFFu), 0);
}

/* Read IN records; blocking: wait for one whole record.  Returns -1 on EOF/error. */
static int plant_read(int blocking) {
    for (;;) {
        ssize_t n = recv(plant_fd, plant_in + plant_in_len, IN_SIZE - plant_in_len,
                         blocking ? 0 : MSG_DONTWAIT);
        if (n == 0) {
            return -1;
        }
        if (n < 0) {
            if (errno == EINTR) {
                if (want_quit) return -1;
                continue;
            }
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                return 0;
            }
            return -1;
        }
        plant_in_len += (size_t)n;
        if (plant_in_len == IN_SIZE) {
            plant_apply(plant_in);
            plant_in_len = 0;
            if (blocking) {
                return 1;
            }
        }
    }
}

/* Real time batches OUT records (--plant-batch-ms, default 5) so that the plant side
 * wakes less often; lock-step exchanges every millisecond. */
static unsigned plant_batch = 5;
static uint8_t out_batch[64 * OUT_SIZE];
static unsigned out_batched;

static int plant_exchange(uint64_t cycle) {
    uint16_t on_us[N_COILS];
    coils_close(cycle, on_us);
    if (plant_fd < 0) {
        return 0;
    }
    uint8_t *rec = out_batch + out_batched * OUT_SIZE;
    uint64_t t_us = cycle / CYC_PER_US;
    for (int i = 0; i < 8; i++) {
        rec[i] = (uint8_t)(t_us >> (8 * i));
    }
    for (int b = 0; b < N_COILS; b++) {
        rec[8 + 2 * b] = (uint8_t)on_us[b];
        rec[9 + 2 * b] = (uint8_t)(on_us[b] >> 8);
    }
    out_batched++;
    if (!lockstep && out_batched < plant_batch) {
        return plant_read(0) < 0 ? -1 : 0;
    }
    size_t len = out_batched * OUT_SIZE;
    out_batched = 0;
    ssize_t n = send(plant_fd, out_batch, len,
                     lockstep ? MSG_NOSIGNAL : MSG_DONTWAIT | MSG_NOSIGNAL);
    if (n != (ssize_t)len) {
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            st.plant_drops++;
        } else {
            return -1;
        }
    }
    return plant_read(lockstep) < 0 ? -1 : 0;
}

/* ------------------------------------------------------------------ profiler */
/* --profile FILE: cycles spent at each flash word address (sleep excluded), written as
 * "pc_byte_address cycles" lines at exit; map them to functions with avr-nm. */
static uint64_t *prof;
static const char *prof_path;

static void prof_write(void) {
    if (!prof) return;
    FILE *f = fopen(prof_path, "w");
    if (!f) {
        perror(prof_path);
        return;
    }
    for (uint32_t i = 0; i < (1u << 17); i++) {
        if (prof[i]) fprintf(f, "%u %llu\n", i * 2u, (unsigned long long)prof[i]);
    }
    fclose(f);
}

/* ------------------------------------------------------------------ time + chunks */
static volatile int chunk_done;
static uint64_t next_ms_cycle;

/* One-shot: ends the current chunk exactly at its boundary (also wakes a sleeping AVR
 * there, so chunk and millisecond boundaries are exact cycle counts). */
static avr_cycle_count_t chunk_timer(avr_t *a, avr_cycle_count_t when, void *param) {
    (void)a;
    (void)when;
    (void)param;
    chunk_done = 1;
    return 0;
}

/* Run the AVR to the next chunk boundary; 0, or -1 if the AVR stopped. */
static int run_chunk(void) {
    uint64_t target = (avr->cycle / CHUNK_CYC + 1) * CHUNK_CYC;
    avr_cycle_timer_cancel(avr, chunk_timer, NULL);
    avr_cycle_timer_register(avr, target - avr->cycle, chunk_timer, NULL);
    chunk_done = 0;
    while (!chunk_done && avr->cycle < target + CHUNK_CYC) {
        uint32_t pc = avr->pc;
        uint64_t c0 = avr->cycle, s0 = st.sleep;
        int s = avr_run(avr);
        if (prof) {
            prof[(pc >> 1) & ((1u << 17) - 1)] += (avr->cycle - c0) - (st.sleep - s0);
        }
        if (s == cpu_Done || s == cpu_Crashed) {
            fprintf(stderr, "fp_simavr: AVR stopped (%s) at cycle %llu\n",
                    s == cpu_Done ? "done" : "crashed", (unsigned long long)avr->cycle);
            return -1;
        }
    }
    return 0;
}

static uint64_t mono_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000ULL + (uint64_t)ts.tv_nsec / 1000ULL;
}

static void on_signal(int sig) {
    if (sig == SIGUSR1) want_reset = 1;
    else if (sig == SIGUSR2) want_stats = 1;
    else want_quit = 1;
}

static void board_reset(void) {
    uint16_t on_us[N_COILS];
    avr_reset(avr);
    avr->data[A_MCUSR] |= 0x02; /* EXTRF: external reset */
    coils_close(avr->cycle, on_us);
    coils_set(0, avr->cycle);
    uart_flags();
    di_apply(di_now, 1);
}

/* simavr logs to stdout by default; keep stdout for our own protocol lines */
static void log_stderr(avr_t *a, const int level, const char *fmt, va_list ap) {
    if (!a || level <= (a ? a->log : LOG_ERROR)) {
        vfprintf(stderr, fmt, ap);
    }
}

static void usage(void) {
    fprintf(stderr, "usage: fp_simavr --elf FIRMWARE.elf [--lockstep] [--plant SOCKET] "
                    "[--stats-ms N] [--max-lag-us N] [--plant-batch-ms N] [--stock-uart-pty] "
                    "[--stock-sleep] "
                    "[--profile FILE] [--timing FILE] [--host SPEC]\n");
}

int main(int argc, char **argv) {
    const char *elf = NULL, *plant = NULL;
    unsigned stats_ms = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--elf") && i + 1 < argc) elf = argv[++i];
        else if (!strcmp(argv[i], "--plant") && i + 1 < argc) plant = argv[++i];
        else if (!strcmp(argv[i], "--stats-ms") && i + 1 < argc) stats_ms = (unsigned)atoi(argv[++i]);
        else if (!strcmp(argv[i], "--lockstep")) lockstep = 1;
        else if (!strcmp(argv[i], "--max-lag-us") && i + 1 < argc) max_lag_us = (unsigned)atoi(argv[++i]);
        else if (!strcmp(argv[i], "--profile") && i + 1 < argc) {
            prof_path = argv[++i];
            prof = calloc(1u << 17, sizeof *prof);
        }
        else if (!strcmp(argv[i], "--host") && i + 1 < argc) {
            if (host_init(argv[++i], CYC_PER_US) < 0) {
                return 2;
            }
            host_mode = 1;
            lockstep = 1; /* as fast as possible; a plant, if any, in lock-step */
        }
        else if (!strcmp(argv[i], "--timing") && i + 1 < argc) {
            timing = fopen(argv[++i], "w");
            if (!timing) {
                perror(argv[i]);
                return 2;
            }
            fp_decoder_init(&tm_in);
            fp_decoder_init(&tm_out);
        }
        else if (!strcmp(argv[i], "--stock-uart-pty")) use_stock = 1;
        else if (!strcmp(argv[i], "--stock-sleep")) stock_sleep = 1;
        else if (!strcmp(argv[i], "--plant-batch-ms") && i + 1 < argc) {
            int b = atoi(argv[++i]);
            plant_batch = b < 1 ? 1u : b > 64 ? 64u : (unsigned)b;
        }
        else {
            usage();
            return 2;
        }
    }
    if (!elf) {
        usage();
        return 2;
    }
    avr_global_logger_set(log_stderr);
    trace = getenv("FP_SIMAVR_TRACE") != NULL;
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "fp_simavr: cannot read ELF %s\n", elf);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) {
        fprintf(stderr, "fp_simavr: simavr has no atmega2560 core\n");
        return 1;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    fw.frequency = (uint32_t)F_CPU;
    snprintf(fw.mmcu, sizeof fw.mmcu, "atmega2560");
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)F_CPU;
    avr->vcc = avr->avcc = avr->aref = 5000;
    if (!stock_sleep) {
        avr->sleep = sleep_cb; /* count sleep cycles; pacing is ours */
    }
    avr->data[A_MCUSR] |= 0x01; /* PORF: power-on */

    for (int i = 0; i < N_ADC; i++) adc_counts[i] = 512;
    adc_hook();
    avr_register_io_write(avr, A_GPIOR0, gpior0_write, NULL);
    for (unsigned k = 0; k < 4; k++) {
        avr_irq_register_notify(
            avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(coil_ports[k]), IOPORT_IRQ_REG_PORT),
            port_notify, (void *)(uintptr_t)k);
    }
    if (timing) {
        avr_irq_t *running = avr_get_interrupt_irq(avr, 25); /* USART0_RX */
        if (running) {
            avr_irq_register_notify(running + AVR_INT_IRQ_RUNNING, timing_rx_isr, NULL);
            avr_irq_register_notify(running + AVR_INT_IRQ_PENDING, timing_rxc, NULL);
        }
    }
    if (!use_stock && pty_open() < 0) return 1;
    uart_connect();
    uart_flags();
    di_apply(0, 1);
    stats_reset();

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGUSR1, &sa, NULL);
    sigaction(SIGUSR2, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    if (plant && plant_connect(plant) < 0) return 1;

    /* boot the firmware (10 ms of AVR time) before announcing the pty, so that the
     * first bytes a host sends find UART0 enabled */
    while (avr->cycle < 10 * MS_CYC) {
        if (run_chunk() < 0) return 1;
    }
    next_ms_cycle = (avr->cycle / MS_CYC + 1) * MS_CYC;
    printf("%s\n", pty_name);
    fflush(stdout);

    uint64_t wall0 = mono_us(), avr_us0 = avr->cycle / CYC_PER_US;
    uint64_t next_stats = stats_ms ? avr->cycle + stats_ms * MS_CYC : UINT64_MAX;
    uint32_t resets = 0;
    if (host_mode) {
        host_arm();
    }
    while (!want_quit) {
        if (run_chunk() < 0) return 1;
        uart_pump();
        if (host_mode) {
            host_arm(); /* (device bytes may have scheduled answers) */
            if (host_done(avr->cycle)) {
                stats_print();
                host_report(stdout);
                break;
            }
        }
        if (avr->cycle >= next_ms_cycle) {
            if (plant_exchange(next_ms_cycle) < 0) {
                fprintf(stderr, "fp_simavr: plant socket closed\n");
                break;
            }
            next_ms_cycle += MS_CYC;
        }
        if (want_reset) {
            want_reset = 0;
            board_reset();
            printf("reset %u\n", ++resets);
            fflush(stdout);
        }
        if (want_stats || avr->cycle >= next_stats) {
            want_stats = 0;
            if (stats_ms) next_stats = avr->cycle + stats_ms * MS_CYC;
            stats_print();
        }
        if (lockstep || stock_sleep) {
            continue; /* (simavr's own sleep callback paces a stock run) */
        }
        /* real time: wait (serving the pty) until the wall clock catches up */
        int lag_counted = 0;
        for (;;) {
            int64_t ahead = (int64_t)(avr->cycle / CYC_PER_US - avr_us0) -
                            (int64_t)(mono_us() - wall0);
            if (-ahead > st.lag_max_us) st.lag_max_us = -ahead;
            if (!lag_counted) {
                st.lag_sum_us += ahead < 0 ? -ahead : 0;
                st.lag_n++;
                lag_counted = 1;
            }
            if (ahead < -(int64_t)max_lag_us) {
                /* behind by more than the tolerance (the host descheduled us): slip, i.e.
                 * re-anchor AVR time to the wall clock instead of racing to catch up, which
                 * would compress AVR time against the host's replies */
                wall0 = mono_us();
                avr_us0 = avr->cycle / CYC_PER_US;
                st.slips++;
                break;
            }
            if (ahead <= 0 || want_quit || want_reset || want_stats) break;
            struct pollfd pf = {use_stock ? -1 : pty_master, POLLIN, 0};
            struct timespec ts = {0, (long)ahead * 1000L};
            int r = ppoll(&pf, 1, &ts, NULL);
            if (r > 0 && (pf.revents & POLLIN)) {
                uart_pump();
            }
        }
    }
    if (use_stock) uart_pty_stop(&stock_pty);
    prof_write();
    if (timing) fclose(timing);
    return 0;
}
