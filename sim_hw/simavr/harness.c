/* The libsimavr harness (see harness.h). Host C: it may allocate; the firmware may not. */
#define _GNU_SOURCE
#include "harness.h"

#include "../csrc/dxl_frame.h"

#include <fcntl.h>
#include <gelf.h>
#include <libelf.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <avr_eeprom.h>
#include <avr_ioport.h>
#include <avr_timer.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_cycle_timers.h>
#include <sim_elf.h>
#include <sim_gdb.h>
#include <sim_hex.h>
#include <sim_io.h>
#include <sim_irq.h>

enum { GPIOR0_DATA_ADDR = 0x3E, SRAM_OFFSET = 0x800000 };
/* MIP: 75 65 | set | payload length | payload | CK1 CK2: a packet is length + 6 bytes. Open
 * candidates a UART keeps; beyond, every byte is an event for the next MIP_MAX_PACKET. */
enum { MIP_PENDING = 32, MIP_MAX_PACKET = 255 + 6 };
/* EECR (I/O 0x1F, data 0x3F) and its EEPE bit (1): ATmega2560 datasheet, register summary */
enum { EECR_DATA_ADDR = 0x3F, EECR_EEPE = 0x02 };
/* Wall time one wait for the debugger's next packet may take while it holds the CPU: short
 * enough that a run returns promptly once the debugger continues (an assumption, 10 ms). */
enum { GDB_POLL_US = 10000 };

typedef struct {
    uint64_t *cycles;
    uint8_t *values;
    size_t count, cap;
} log_t;

typedef struct {
    uint64_t not_before;
    uint8_t byte;
} pending_t;

struct omb_avr;

typedef struct {
    struct omb_avr *h;
    int index;
    avr_uart_t *uart; /* simavr's UART module, for its byte time */
    avr_irq_t *irq_base;
    log_t out;
    log_t in;         /* bytes handed to the chip, with the cycle of that */
    pending_t *queue; /* ring of bytes to receive */
    size_t q_head, q_count, q_cap;
    uint64_t next_free; /* earliest cycle the next byte may be fed (back-to-back spacing) */
    int xoff;
    int timer_armed;
    /* Dynamixel 1.0 framing of the transmitted bytes (omb_avr_run_until_event): the
     * packet gathered so far (sim_hw/csrc/dxl_frame.h) */
    unsigned char frame[DXL_FRAME_MAX];
    int frame_n;
    /* MIP candidates among the transmitted bytes (mip_may_end): the last three bytes, the
     * index of the next one, the indices where a candidate packet would end */
    uint8_t mip_last[3];
    uint64_t mip_k, mip_bytewise_until;
    uint64_t mip_ends[MIP_PENDING];
    int mip_npend;
    /* the half-duplex transceiver's direction pin (omb_avr_uart_direction_pin): a watch
     * index or -1, the level that selects transmit, bytes the receiver did not get */
    int gate_watch, gate_tx_level;
    uint64_t gated_in;
    uint64_t tx_last; /* the cycle of the last UDRn write */
} uart_t;

typedef struct {
    struct omb_avr *h;
    avr_irq_t *irq;
    log_t log;
    int level;
} pin_t;

typedef struct {
    char *name;
    uint32_t value;
} symbol_t;

/* An IO callback of simavr's, wrapped to count its calls (fast-forward, below). */
typedef struct {
    struct omb_avr *h;
    avr_io_read_t read;
    avr_io_write_t write;
    void *param;
} io_hook_t;

typedef struct {
    avr_cycle_count_t when;
    avr_cycle_timer_t timer;
    void *param;
} timer_sig_t;

/* Fast-forward over a loop whose state repeats (see ff_step). */
enum { FF_IDLE, FF_ARMED };
enum {
    FF_MIN_WAIT = 16,     /* instructions before a first attempt after an event */
    FF_MAX_WAIT = 4096,   /* the longest back-off after failed attempts */
    FF_MAX_STEPS = 4096,  /* instructions an attempt watches for the state to repeat */
    FF_MAX_PASS = 64,     /* a PC not seen again within this many is not in the loop */
    FF_SIG_WORDS = OMB_AVR_UARTS * 9 + 3 /* the harness's own state (ff_harness_sig) */
};

typedef struct {
    int on;
    int phase;
    uint32_t wait, backoff, steps, since; /* since: instructions since pc0 last came */
    int matched;                /* 0: looking for a repeat; 1: one period seen, verifying */
    avr_flashaddr_t pc0;
    uint64_t mark, period;      /* cycle of the last match, the period found */
    uint64_t io_calls;          /* h->io_calls at the snapshot */
    avr_cycle_count_t first_when; /* the earliest cycle timer at the snapshot */
    uint8_t *ram;               /* data[0 .. ramend] */
    uint8_t sreg[8];
    int8_t istate;
    unsigned pend_r, pend_w, running;
    size_t ntimers;
    timer_sig_t timers[MAX_CYCLE_TIMERS];
    uint64_t sig[FF_SIG_WORDS];
    uint64_t skipped, skips;    /* cycles jumped over, and how many jumps */
} ff_t;

struct omb_avr {
    avr_t *avr;
    uart_t uart[OMB_AVR_UARTS];
    log_t markers;
    pin_t pins[OMB_AVR_MAX_PINS];
    int npins;
    symbol_t *symbols;
    size_t nsymbols;
    int64_t heap_start;
    unsigned packet_mask, byte_mask, mip_mask; /* the events of omb_avr_run_until_event */
    int stopped_uart;                /* the UART whose byte was one, or -1 */
    uint64_t slept;                  /* cycles the CPU spent in SLEEP */
    int gdb;                         /* simavr's gdb stub is on (omb_avr_gdb_start) */
    int saved_stdout;                /* fd 1 while simavr's stub prints to fd 2, or -1 */
    io_hook_t hooks_r[MAX_IOs], hooks_w[MAX_IOs]; /* simavr's IO callbacks, counted */
    uint64_t io_calls;               /* calls of a counted IO callback so far */
    ff_t ff;
    uint64_t eeprom_writes;          /* EECR writes with EEPE set (omb_avr_eeprom_writes) */
};

static int log_push(log_t *l, uint64_t cycle, uint8_t value) {
    if (l->count == l->cap) {
        size_t cap = l->cap ? l->cap * 2 : 1024;
        uint64_t *c = realloc(l->cycles, cap * sizeof *c);
        if (!c) return -1;
        l->cycles = c;
        uint8_t *v = realloc(l->values, cap);
        if (!v) return -1;
        l->values = v;
        l->cap = cap;
    }
    l->cycles[l->count] = cycle;
    l->values[l->count] = value;
    l->count++;
    return 0;
}

static size_t log_copy(const log_t *l, size_t start, uint64_t *cycles, uint8_t *values,
                       size_t max) {
    if (start >= l->count) return 0;
    size_t n = l->count - start < max ? l->count - start : max;
    memcpy(cycles, l->cycles + start, n * sizeof *cycles);
    memcpy(values, l->values + start, n);
    return n;
}

static void log_free(log_t *l) {
    free(l->cycles);
    free(l->values);
    memset(l, 0, sizeof *l);
}

/* simavr logs configuration traces and errors through one global logger: keep errors on
 * stderr (an RX overrun, a bad opcode), drop the rest. */
static void quiet_logger(avr_t *avr, const int level, const char *format, va_list ap) {
    (void)avr;
    if (level <= LOG_ERROR && level != LOG_OUTPUT) vfprintf(stderr, format, ap);
}

static void never_sleep(avr_t *avr, avr_cycle_count_t how_long) {
    (void)avr;
    (void)how_long;
}

/* ---- UART bridging ------------------------------------------------------------------ */

/* Whether a transmitted byte may complete a MIP packet for a device's parser: it is the last
 * byte of a candidate that starts with 75 65 anywhere earlier (its length byte says where it
 * ends). A parser that scans for the sync, rescans after a bad checksum or drops a stale
 * start (sim_hw/devices/gx4.py, as mip_sdk) only ever emits a packet at such a byte, so
 * stopping there and nowhere else inside a packet loses no moment a device could answer. */
static int mip_may_end(uart_t *u, uint8_t b) {
    uint64_t k = u->mip_k++;
    int ends = k < u->mip_bytewise_until;
    for (int i = 0; i < u->mip_npend;) {
        if (u->mip_ends[i] == k) {
            ends = 1;
            u->mip_ends[i] = u->mip_ends[--u->mip_npend];
        } else {
            i++;
        }
    }
    if (k >= 3 && u->mip_last[0] == 0x75 && u->mip_last[1] == 0x65) { /* b: a length */
        if (u->mip_npend < MIP_PENDING) {
            u->mip_ends[u->mip_npend++] = k + b + 2;
        } else {
            u->mip_bytewise_until = k + MIP_MAX_PACKET;
        }
    }
    u->mip_last[0] = u->mip_last[1];
    u->mip_last[1] = u->mip_last[2];
    u->mip_last[2] = b;
    return ends;
}

static void on_uart_output(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    uart_t *u = param;
    omb_avr_t *h = u->h;
    uint64_t now = h->avr->cycle;
    u->tx_last = now;
    (void)log_push(&u->out, now, (uint8_t)value);
    unsigned bit = 1u << u->index;
    /* framing kept whatever the masks: whether the byte ends a Dynamixel 1.0 packet */
    int ends = dxl_frame_byte(u->frame, &u->frame_n, (uint8_t)value) != 0;
    int mip_ends = mip_may_end(u, (uint8_t)value);
    if (h->stopped_uart < 0 && ((h->byte_mask & bit) || ((h->packet_mask & bit) && ends) ||
                                ((h->mip_mask & bit) && mip_ends))) {
        h->stopped_uart = u->index;
    }
}

static avr_cycle_count_t feed_uart(avr_t *avr, avr_cycle_count_t when, void *param) {
    uart_t *u = param;
    (void)when;
    while (u->q_count > 0 && !u->xoff) {
        pending_t *p = &u->queue[u->q_head];
        uint64_t due = p->not_before > u->next_free ? p->not_before : u->next_free;
        if (due > avr->cycle) return due;
        uint8_t byte = p->byte;
        if (u->gate_watch >= 0 && u->h->pins[u->gate_watch].level == u->gate_tx_level &&
            avr->cycle > u->tx_last + 2 * u->uart->cycles_per_byte + u->uart->cycles_per_byte / 11) {
            /* the transceiver's receiver is off: the byte never arrives. Not while the chip's
             * last byte may still be leaving (data register and shift register: two of
             * simavr's byte times after its UDRn write, and a bit): simavr's 11-bit bytes end
             * a burst on the chip (TXCn, where a firmware releases the line) later than at
             * a servo, which may answer at once, and the firmware is given that time. */
            u->q_head = (u->q_head + 1) % u->q_cap;
            u->q_count--;
            u->next_free = due + u->uart->cycles_per_byte;
            u->gated_in++;
            continue;
        }
        u->q_head = (u->q_head + 1) % u->q_cap;
        u->q_count--;
        u->next_free = due + u->uart->cycles_per_byte;
        (void)log_push(&u->in, avr->cycle, byte);
        avr_raise_irq(u->irq_base + UART_IRQ_INPUT, byte); /* may call on_xoff */
    }
    u->timer_armed = 0;
    return 0;
}

static void arm_feed(uart_t *u) {
    if (u->q_count == 0 || u->xoff) return;
    avr_t *avr = u->h->avr;
    pending_t *p = &u->queue[u->q_head];
    uint64_t due = p->not_before > u->next_free ? p->not_before : u->next_free;
    uint64_t delay = due > avr->cycle ? due - avr->cycle : 1;
    avr_cycle_timer_cancel(avr, feed_uart, u);
    avr_cycle_timer_register(avr, delay, feed_uart, u);
    u->timer_armed = 1;
}

static void on_xon(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    uart_t *u = param;
    if (u->xoff) {
        u->xoff = 0;
        arm_feed(u);
    } else if (!u->timer_armed) {
        arm_feed(u);
    }
}

static void on_xoff(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    uart_t *u = param;
    u->xoff = value != 0;
    if (!u->xoff) arm_feed(u);
}

/* ---- markers and pins --------------------------------------------------------------- */

static void on_gpior0(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    omb_avr_t *h = param;
    avr->data[addr] = v;
    (void)log_push(&h->markers, avr->cycle, v);
}

/* Beside simavr's own EEPROM handler of EECR (simavr chains the write handlers of an
 * address): only counts, the EEPROM module does the write. */
static void on_eecr(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    omb_avr_t *h = param;
    (void)avr;
    (void)addr;
    if (v & EECR_EEPE) h->eeprom_writes++;
}

static void on_pin(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    pin_t *p = param;
    int level = value != 0;
    if (level == p->level) return;
    p->level = level;
    (void)log_push(&p->log, p->h->avr->cycle, (uint8_t)level);
}

/* ---- ELF symbols (libelf) ----------------------------------------------------------- */

static int read_symbols(omb_avr_t *h, const char *path, char *err, size_t err_len) {
    if (elf_version(EV_CURRENT) == EV_NONE) {
        snprintf(err, err_len, "libelf: %s", elf_errmsg(-1));
        return -1;
    }
    int fd = open(path, O_RDONLY);
    if (fd < 0) {
        snprintf(err, err_len, "cannot open %s", path);
        return -1;
    }
    Elf *elf = elf_begin(fd, ELF_C_READ, NULL);
    if (!elf) {
        close(fd);
        snprintf(err, err_len, "%s: not an ELF file", path);
        return -1;
    }
    Elf_Scn *scn = NULL;
    while ((scn = elf_nextscn(elf, scn)) != NULL) {
        GElf_Shdr shdr;
        if (!gelf_getshdr(scn, &shdr) || shdr.sh_type != SHT_SYMTAB) continue;
        Elf_Data *data = elf_getdata(scn, NULL);
        size_t n = shdr.sh_entsize ? shdr.sh_size / shdr.sh_entsize : 0;
        h->symbols = calloc(n ? n : 1, sizeof *h->symbols);
        if (!h->symbols) break;
        for (size_t i = 0; i < n; ++i) {
            GElf_Sym sym;
            if (!gelf_getsym(data, (int)i, &sym)) continue;
            const char *name = elf_strptr(elf, shdr.sh_link, sym.st_name);
            if (!name || !*name) continue;
            h->symbols[h->nsymbols].name = strdup(name);
            h->symbols[h->nsymbols].value = (uint32_t)sym.st_value;
            h->nsymbols++;
        }
        break;
    }
    elf_end(elf);
    close(fd);
    return 0;
}

int64_t omb_avr_symbol(omb_avr_t *h, const char *name) {
    for (size_t i = 0; i < h->nsymbols; ++i) {
        if (strcmp(h->symbols[i].name, name) == 0) {
            uint32_t v = h->symbols[i].value;
            return v >= SRAM_OFFSET && v < SRAM_OFFSET + 0x10000 ? v - SRAM_OFFSET : v;
        }
    }
    return -1;
}

/* ---- the timers' phase-correct modes ----------------------------------------------
 * libsimavr 1.6's ATmega2560 (cores/sim_mega2560.c) leaves the phase-correct PWM modes out
 * of its timers' mode tables (its "TODO: 1 PWM phase correct 8bit"); a timer set to one gets
 * a zeroed entry, TOP 0, and overflows on every prescaled tick. The Arduino core's init() sets
 * Timers 1 to 5 to mode 1 (wiring.c: WGMn0, "put timer 1 in 8-bit phase correct pwm mode"),
 * so a sketch had five cycle timers firing every 64 cycles, a fifth of simavr's time and no
 * stretch of the CPU alone longer than that. The ATmega2560 datasheet (Table 16-8 for Timers
 * 0 and 2, Table 17-2 for 1, 3, 4, 5: Waveform Generation Mode Bit Description) gives these
 * modes their TOP; the entries below are the ones simavr's later releases added (avr_timer.h
 * WGM_OPS_16: 1-3 "FCPWM" 8, 9, 10 bits), in simavr's kinds. simavr counts them up only, so a
 * phase-correct period is (TOP + 1) ticks, not the datasheet's 2 TOP: the TOVn and OCFnx flags
 * come twice as often as on the chip (neither firmware here reads them; a note in docs/avr.md). */
static void fill_timer_modes(avr_t *avr) {
    for (avr_io_t *io = avr->io_port; io; io = io->next) {
        if (!io->kind || strcmp(io->kind, "timer") != 0) continue;
        avr_timer_t *t = (avr_timer_t *)io;
        int sixteen = t->wgm[3].reg != 0; /* WGMn3: Timers 1, 3, 4, 5 */
        const avr_timer_wgm_t pc8 = AVR_TIMER_WGM_FCPWM8(), pc9 = AVR_TIMER_WGM_FCPWM9(),
                              pc10 = AVR_TIMER_WGM_FCPWM10(), pc_ocra = AVR_TIMER_WGM_OCPWM(),
                              pc_icr = AVR_TIMER_WGM_ICPWM();
        avr_timer_wgm_t want[16] = {{0}};
        if (sixteen) {
            want[1] = pc8;   /* PWM, phase correct, 8-bit: TOP 0x00FF */
            want[2] = pc9;   /* 9-bit: 0x01FF */
            want[3] = pc10;  /* 10-bit: 0x03FF */
            want[8] = pc_icr; /* phase and frequency correct, TOP ICRn */
            want[9] = pc_ocra; /* phase and frequency correct, TOP OCRnA */
            want[10] = pc_icr; /* phase correct, TOP ICRn */
            want[11] = pc_ocra; /* phase correct, TOP OCRnA */
        } else {
            want[1] = pc8;     /* PWM, phase correct: TOP 0xFF */
            want[5] = pc_ocra; /* PWM, phase correct: TOP OCRA */
        }
        for (int m = 0; m < 16; ++m) {
            if (t->wgm_op[m].kind == avr_timer_wgm_none && want[m].kind != avr_timer_wgm_none)
                t->wgm_op[m] = want[m];
        }
    }
}

/* ---- fast-forward over a loop whose state repeats ----------------------------------
 * A firmware that busy-waits (Arduino's Stream::timedRead polling millis() and its receive
 * buffer, HardwareSerial::flush polling TXCn) runs the same few instructions thousands of
 * times between two events, with the same registers and RAM each time round. When the
 * machine's whole state at one PC (data space: registers, IO, RAM; SREG; the interrupt
 * state; simavr's cycle timers; the harness's own UART queues and logs) is the same after a
 * pass as before it, twice running, and nothing but the CPU acted meanwhile (no cycle timer
 * fired, no IO callback ran except the UART status reads, which only read the UART's state),
 * then every further pass that ends before the next cycle timer is that same pass again: the
 * harness adds their cycles to the counter instead of running them. The CPU then meets the
 * next timer at the cycle and in the state it would have: instructions, bytes and cycles are
 * those of a run without it (omb_avr_fast_forward(h, 0); tests/sim_hw/test_avr_fast_forward.py
 * compares the two). Not with the gdb stub on (a breakpoint inside the loop). A loop that
 * reads a timer's count (micros() reads TCNT0) has no repeating state and runs as before. */

static uint8_t counted_read(avr_t *avr, avr_io_addr_t addr, void *param) {
    io_hook_t *k = param;
    k->h->io_calls++;
    return k->read(avr, addr, k->param);
}

static void counted_write(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    io_hook_t *k = param;
    k->h->io_calls++;
    k->write(avr, addr, v, k->param);
}

/* UCSRnA: simavr's status read (avr_uart.c avr_uart_status_read in 1.6) returns the
 * register with the frame-error bit of the FIFO's head and signals XON when the FIFO is
 * empty: a function of the UART's state, which only timers and UDRn change. */
static int uart_status_io(const omb_avr_t *h, int io) {
    for (int i = 0; i < OMB_AVR_UARTS; ++i) {
        avr_io_addr_t a = h->uart[i].uart->r_ucsra;
        if (a && AVR_DATA_TO_IO(a) == io) return 1;
    }
    return 0;
}

/* Every IO callback registered so far (simavr's peripherals, the harness's GPIOR0), but the
 * UART status reads, counts its calls in h->io_calls. */
static void hook_io(omb_avr_t *h) {
    avr_t *avr = h->avr;
    for (int io = 0; io < MAX_IOs; ++io) {
        if (avr->io[io].r.c && !uart_status_io(h, io)) {
            io_hook_t *k = &h->hooks_r[io];
            k->h = h;
            k->read = avr->io[io].r.c;
            k->param = avr->io[io].r.param;
            avr->io[io].r.c = counted_read;
            avr->io[io].r.param = k;
        }
        if (avr->io[io].w.c) {
            io_hook_t *k = &h->hooks_w[io];
            k->h = h;
            k->write = avr->io[io].w.c;
            k->param = avr->io[io].w.param;
            avr->io[io].w.c = counted_write;
            avr->io[io].w.param = k;
        }
    }
}

static size_t ff_timers(const avr_t *avr, timer_sig_t *out) {
    size_t n = 0;
    for (avr_cycle_timer_slot_p t = avr->cycle_timers.timer; t && n < MAX_CYCLE_TIMERS;
         t = t->next) {
        out[n].when = t->when;
        out[n].timer = t->timer;
        out[n].param = t->param;
        n++;
    }
    return n;
}

static void ff_harness_sig(const omb_avr_t *h, uint64_t *sig) {
    size_t k = 0;
    for (int i = 0; i < OMB_AVR_UARTS; ++i) {
        const uart_t *u = &h->uart[i];
        sig[k++] = u->q_count;
        sig[k++] = u->q_head;
        sig[k++] = u->next_free;
        sig[k++] = (uint64_t)u->xoff;
        sig[k++] = (uint64_t)u->timer_armed;
        sig[k++] = (uint64_t)u->frame_n;
        sig[k++] = u->out.count;
        sig[k++] = u->in.count + u->gated_in;
        sig[k++] = u->tx_last;
    }
    uint64_t pins = 0;
    for (int i = 0; i < h->npins; ++i) pins += h->pins[i].log.count;
    sig[k++] = pins;
    sig[k++] = h->markers.count;
    sig[k++] = (uint64_t)(int64_t)h->stopped_uart;
}

/* The registers, SREG and the stack pointer: what a pass of a loop that is not the same
 * pass again nearly always changes (a counter, a pointer), compared before the rest. */
static int ff_same_registers(const omb_avr_t *h) {
    const ff_t *f = &h->ff;
    const avr_t *avr = h->avr;
    return memcmp(avr->data, f->ram, 32) == 0 &&
           memcmp(avr->sreg, f->sreg, sizeof f->sreg) == 0 &&
           avr->data[R_SPL] == f->ram[R_SPL] && avr->data[R_SPH] == f->ram[R_SPH];
}

/* The registers to see come round at the watched PC, from now. */
static void ff_watch_from_here(omb_avr_t *h) {
    ff_t *f = &h->ff;
    avr_t *avr = h->avr;
    memcpy(f->ram, avr->data, 32);
    f->ram[R_SPL] = avr->data[R_SPL];
    f->ram[R_SPH] = avr->data[R_SPH];
    memcpy(f->sreg, avr->sreg, sizeof f->sreg);
    f->mark = avr->cycle;
    f->matched = 0;
}

/* Start watching at this PC (the rest of the state once its registers come round). */
static void ff_arm(omb_avr_t *h) {
    ff_t *f = &h->ff;
    avr_t *avr = h->avr;
    avr_cycle_timer_slot_p first = avr->cycle_timers.timer;
    f->first_when = first ? first->when : UINT64_MAX;
    f->io_calls = h->io_calls;
    f->pc0 = avr->pc;
    f->steps = f->since = 0;
    ff_watch_from_here(h);
    f->phase = FF_ARMED;
}

/* The whole state, taken when the registers have come round once. */
static void ff_snapshot(omb_avr_t *h) {
    ff_t *f = &h->ff;
    avr_t *avr = h->avr;
    memcpy(f->ram, avr->data, (size_t)avr->ramend + 1);
    memcpy(f->sreg, avr->sreg, sizeof f->sreg);
    f->istate = avr->interrupt_state;
    f->pend_r = avr->interrupts.pending.read;
    f->pend_w = avr->interrupts.pending.write;
    f->running = avr->interrupts.running_ptr;
    f->ntimers = ff_timers(avr, f->timers);
    ff_harness_sig(h, f->sig);
}

/* The machine's state is the snapshot's (the registers already are). */
static int ff_same(const omb_avr_t *h) {
    const ff_t *f = &h->ff;
    const avr_t *avr = h->avr;
    if (avr->interrupt_state != f->istate || avr->interrupts.pending.read != f->pend_r ||
        avr->interrupts.pending.write != f->pend_w || avr->interrupts.running_ptr != f->running)
        return 0;
    if (memcmp(avr->data + 32, f->ram + 32, (size_t)avr->ramend + 1 - 32) != 0) return 0;
    timer_sig_t now[MAX_CYCLE_TIMERS];
    size_t n = ff_timers(avr, now);
    if (n != f->ntimers) return 0;
    for (size_t i = 0; i < n; ++i) {
        if (now[i].when != f->timers[i].when || now[i].timer != f->timers[i].timer ||
            now[i].param != f->timers[i].param)
            return 0;
    }
    uint64_t sig[FF_SIG_WORDS];
    ff_harness_sig(h, sig);
    return memcmp(sig, f->sig, sizeof sig) == 0;
}

static void ff_fail(ff_t *f) {
    f->backoff = f->backoff < FF_MAX_WAIT / 2 ? f->backoff * 2 : FF_MAX_WAIT;
    f->wait = f->backoff;
    f->phase = FF_IDLE;
}

/* After each instruction while fast-forward is on: wait, arm at the PC, see the registers
 * come round there (one pass), take the whole state, see it all come round after a second
 * pass of the same length, then jump over the passes that end before the next cycle timer. */
static void ff_step(omb_avr_t *h) {
    ff_t *f = &h->ff;
    avr_t *avr = h->avr;
    if (avr->state != cpu_Running) {
        if (f->phase == FF_ARMED) ff_fail(f);
        return;
    }
    if (f->phase == FF_IDLE) {
        if (--f->wait == 0) ff_arm(h);
        return;
    }
    if (++f->steps > FF_MAX_STEPS || h->io_calls != f->io_calls || avr->cycle >= f->first_when) {
        ff_fail(f); /* not a loop of the CPU alone, or a timer fired */
        return;
    }
    if (avr->pc != f->pc0) {
        if (++f->since > FF_MAX_PASS) ff_arm(h); /* a PC off the loop (its way in): here */
        return;
    }
    f->since = 0;
    if (!ff_same_registers(h) || (f->matched && !ff_same(h))) {
        /* not yet the same pass (the loop's entry, a byte just taken): watch from here */
        ff_watch_from_here(h);
        return;
    }
    uint64_t p = avr->cycle - f->mark;
    if (!f->matched) { /* one pass: the whole state now, and a second pass to compare */
        ff_snapshot(h);
        f->period = p;
        f->mark = avr->cycle;
        f->matched = 1;
        return;
    }
    if (p != f->period) {
        ff_fail(f);
        return;
    }
    /* passes that end before the next timer: cycle + n p < first_when */
    uint64_t n = (f->first_when - 1 - avr->cycle) / p;
    if (n > 0) {
        avr->cycle += n * p;
        f->skipped += n * p;
        f->skips++;
    }
    f->backoff = f->wait = FF_MIN_WAIT;
    f->phase = FF_IDLE;
}

void omb_avr_fast_forward(omb_avr_t *h, int on) {
    h->ff.on = on != 0;
    h->ff.phase = FF_IDLE;
    h->ff.backoff = h->ff.wait = FF_MIN_WAIT;
}

uint64_t omb_avr_skipped_cycles(omb_avr_t *h) { return h->ff.skipped; }

/* ---- life cycle --------------------------------------------------------------------- */

static avr_uart_t *find_uart(avr_t *avr, char name) {
    for (avr_io_t *io = avr->io_port; io; io = io->next) {
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == name)
            return (avr_uart_t *)io;
    }
    return NULL;
}

static int has_suffix(const char *s, const char *suffix) {
    size_t a = strlen(s), b = strlen(suffix);
    return a >= b && strcasecmp(s + a - b, suffix) == 0;
}

/* An Intel HEX image (a bootloader): loaded at its addresses, the CPU starting at the
 * lowest one, as BOOTRST does for a boot section. */
static int load_hex(omb_avr_t *h, const char *path, char *err, size_t err_len) {
    ihex_chunk_p chunks = NULL;
    int n = read_ihex_chunks(path, &chunks);
    if (n <= 0) {
        snprintf(err, err_len, "%s: cannot read Intel HEX", path);
        return -1;
    }
    uint32_t lowest = UINT32_MAX;
    for (int i = 0; i < n; ++i) {
        if (chunks[i].baseaddr + chunks[i].size > h->avr->flashend + 1) {
            free_ihex_chunks(chunks);
            snprintf(err, err_len, "%s: beyond the flash", path);
            return -1;
        }
        memcpy(h->avr->flash + chunks[i].baseaddr, chunks[i].data, chunks[i].size);
        if (chunks[i].baseaddr < lowest) lowest = chunks[i].baseaddr;
    }
    free_ihex_chunks(chunks);
    h->avr->codeend = h->avr->flashend;
    h->avr->pc = lowest;
    h->avr->reset_pc = lowest;
    return 0;
}

omb_avr_t *omb_avr_new(const char *elf_path, uint32_t frequency, char *err, size_t err_len) {
    omb_avr_t *h = calloc(1, sizeof *h);
    if (!h) return NULL;
    h->heap_start = -1;
    h->stopped_uart = -1;
    h->saved_stdout = -1;
    avr_global_logger_set(quiet_logger);
    h->avr = avr_make_mcu_by_name("atmega2560");
    if (!h->avr) {
        snprintf(err, err_len, "libsimavr has no atmega2560");
        free(h);
        return NULL;
    }
    avr_init(h->avr);
    fill_timer_modes(h->avr);
    h->avr->frequency = frequency;
    h->avr->sleep = never_sleep;
    h->avr->log = LOG_ERROR;

    if (has_suffix(elf_path, ".hex")) {
        if (load_hex(h, elf_path, err, err_len) != 0) {
            omb_avr_free(h);
            return NULL;
        }
    } else {
        elf_firmware_t fw;
        memset(&fw, 0, sizeof fw);
        if (access(elf_path, R_OK) != 0 || elf_read_firmware(elf_path, &fw) != 0) {
            snprintf(err, err_len, "cannot read ELF %s", elf_path);
            omb_avr_free(h);
            return NULL;
        }
        fw.frequency = frequency;
        strncpy(fw.mmcu, "atmega2560", sizeof fw.mmcu - 1);
        avr_load_firmware(h->avr, &fw);
        h->avr->sleep = never_sleep; /* avr_load_firmware may set up its own */
        if (read_symbols(h, elf_path, err, err_len) != 0) {
            omb_avr_free(h);
            return NULL;
        }
        /* the first free byte after .data/.bss/.noinit: __heap_start is only PROVIDEd by
         * avr-libc's linker script when something (malloc) refers to it; _end always is */
        h->heap_start = omb_avr_symbol(h, "__heap_start");
        if (h->heap_start < 0) h->heap_start = omb_avr_symbol(h, "_end");
    }

    for (int i = 0; i < OMB_AVR_UARTS; ++i) {
        uart_t *u = &h->uart[i];
        u->h = h;
        u->index = i;
        u->uart = find_uart(h->avr, (char)('0' + i));
        u->irq_base = avr_io_getirq(h->avr, AVR_IOCTL_UART_GETIRQ('0' + i), 0);
        if (!u->uart || !u->irq_base) {
            snprintf(err, err_len, "no UART%d in libsimavr's atmega2560", i);
            omb_avr_free(h);
            return NULL;
        }
        u->gate_watch = -1;
        uint32_t flags = 0; /* no stdio echo, no usleep() while the firmware polls */
        avr_ioctl(h->avr, AVR_IOCTL_UART_SET_FLAGS('0' + i), &flags);
        u->q_cap = 1024;
        u->queue = malloc(u->q_cap * sizeof *u->queue);
        if (!u->queue) {
            omb_avr_free(h);
            return NULL;
        }
        avr_irq_register_notify(u->irq_base + UART_IRQ_OUTPUT, on_uart_output, u);
        avr_irq_register_notify(u->irq_base + UART_IRQ_OUT_XON, on_xon, u);
        avr_irq_register_notify(u->irq_base + UART_IRQ_OUT_XOFF, on_xoff, u);
    }
    avr_register_io_write(h->avr, GPIOR0_DATA_ADDR, on_gpior0, h);
    avr_register_io_write(h->avr, EECR_DATA_ADDR, on_eecr, h);
    hook_io(h); /* after every registration: the fast-forward counts their calls */
    h->ff.ram = malloc((size_t)h->avr->ramend + 1);
    if (!h->ff.ram) {
        snprintf(err, err_len, "out of memory");
        omb_avr_free(h);
        return NULL;
    }
    omb_avr_fast_forward(h, 1);

    if (h->heap_start > 0 && h->heap_start <= h->avr->ramend) {
        memset(h->avr->data + h->heap_start, OMB_AVR_STACK_PAINT,
               (size_t)(h->avr->ramend + 1 - h->heap_start));
    }
    return h;
}

void omb_avr_free(omb_avr_t *h) {
    if (!h) return;
    for (int i = 0; i < OMB_AVR_UARTS; ++i) {
        log_free(&h->uart[i].out);
        log_free(&h->uart[i].in);
        free(h->uart[i].queue);
    }
    for (int i = 0; i < h->npins; ++i) log_free(&h->pins[i].log);
    log_free(&h->markers);
    free(h->ff.ram);
    for (size_t i = 0; i < h->nsymbols; ++i) free(h->symbols[i].name);
    free(h->symbols);
    if (h->avr) {
        avr_terminate(h->avr);
        free(h->avr);
    }
    free(h);
}

/* One avr_run: an instruction, or a sleep to simavr's next timer. The cycles of a call that
 * starts or ends asleep are counted as slept (the SLEEP instruction's own cycle with them:
 * simavr sleeps in the same call that runs it). */
static inline int run_one(omb_avr_t *h) {
    avr_t *avr = h->avr;
    if (h->gdb && avr->state == cpu_Stopped) {
        /* the debugger holds the CPU: no instruction, no cycle; wait for its next packet
         * up to GDB_POLL_US of wall time instead of spinning */
        avr_gdb_processor(avr, GDB_POLL_US);
        return avr->state;
    }
    uint64_t before = avr->cycle;
    int asleep = avr->state == cpu_Sleeping;
    int state = avr_run(avr);
    if (asleep || state == cpu_Sleeping) h->slept += avr->cycle - before;
    return state;
}

/* A timer at the cycle a run must stop at: a sleeping CPU jumps to simavr's next timer, so
 * without one at the stop it would sleep past it (to the next tick) and the devices would
 * meet the chip late. It does nothing when it fires. */
static avr_cycle_count_t stop_here(avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    (void)when;
    (void)param;
    return 0;
}

static void arm_stop(omb_avr_t *h, uint64_t cycle) {
    avr_t *avr = h->avr;
    avr_cycle_timer_cancel(avr, stop_here, h);
    if (cycle > avr->cycle) avr_cycle_timer_register(avr, cycle - avr->cycle, stop_here, h);
}

/* simavr's gdb stub prints its news ("connection opened") with printf: while it is on, fd 1
 * is fd 2 for the length of a run, so that the messages never mix with a command's stdout
 * (its JSON). Single-threaded: no Python code writes to fd 1 during a run. */
static void stub_output_begin(omb_avr_t *h) {
    if (!h->gdb || h->saved_stdout >= 0) return;
    fflush(stdout);
    h->saved_stdout = dup(STDOUT_FILENO);
    if (h->saved_stdout >= 0) dup2(STDERR_FILENO, STDOUT_FILENO);
}

static void stub_output_end(omb_avr_t *h) {
    if (h->saved_stdout < 0) return;
    fflush(stdout);
    dup2(h->saved_stdout, STDOUT_FILENO);
    close(h->saved_stdout);
    h->saved_stdout = -1;
}

/* The debugger holds the CPU: the run returns (cpu_Stopped) after one wait for it, so that
 * the caller's signal handlers (Ctrl-C, SIGTERM) run; sim_hw/avr/chip.py runs on after them. */
static int held(const omb_avr_t *h) { return h->gdb && h->avr->state == cpu_Stopped; }

int omb_avr_gdb_start(omb_avr_t *h, int port) {
    avr_t *avr = h->avr;
    if (h->gdb) return -1;
    if (port <= 0 || port > 65535) return -1;
    avr->gdb_port = port;
    h->gdb = 1;
    stub_output_begin(h);
    int rc = avr_gdb_init(avr);
    stub_output_end(h);
    if (rc != 0) {
        h->gdb = 0;
        avr->gdb_port = 0;
        return -1;
    }
    avr->sleep = never_sleep; /* avr_gdb_init sets a sleep that waits in wall time */
    avr->state = cpu_Stopped; /* held at the reset vector until the debugger continues */
    return 0;
}

int omb_avr_run_until(omb_avr_t *h, uint64_t cycle) {
    avr_t *avr = h->avr;
    int state = avr->state;
    stub_output_begin(h);
    arm_stop(h, cycle);
    while (avr->cycle < cycle) {
        state = run_one(h);
        if (state == cpu_Done || state == cpu_Crashed || held(h)) break;
        if (h->ff.on && !h->gdb) ff_step(h);
    }
    avr_cycle_timer_cancel(avr, stop_here, h);
    stub_output_end(h);
    return state;
}

int omb_avr_run_until_event(omb_avr_t *h, uint64_t cycle, unsigned packet_mask,
                            unsigned byte_mask, unsigned mip_mask, int *stopped_uart) {
    avr_t *avr = h->avr;
    int state = avr->state;
    h->packet_mask = packet_mask;
    h->byte_mask = byte_mask;
    h->mip_mask = mip_mask;
    h->stopped_uart = -1;
    stub_output_begin(h);
    arm_stop(h, cycle);
    while (avr->cycle < cycle && h->stopped_uart < 0) {
        state = run_one(h);
        if (state == cpu_Done || state == cpu_Crashed || held(h)) break;
        if (h->ff.on && !h->gdb) ff_step(h);
    }
    avr_cycle_timer_cancel(avr, stop_here, h);
    stub_output_end(h);
    *stopped_uart = h->stopped_uart;
    h->packet_mask = h->byte_mask = h->mip_mask = 0;
    h->stopped_uart = -1;
    return state;
}

uint64_t omb_avr_cycle(omb_avr_t *h) { return h->avr->cycle; }
uint64_t omb_avr_slept_cycles(omb_avr_t *h) { return h->slept; }
int omb_avr_state(omb_avr_t *h) { return h->avr->state; }

/* Room for n more bytes in a UART's queue (it grows by doubling); 0, or -1. */
static int queue_reserve(uart_t *u, size_t n) {
    if (u->q_count + n > u->q_cap) {
        size_t cap = u->q_cap;
        while (u->q_count + n > cap) cap *= 2;
        pending_t *q = malloc(cap * sizeof *q);
        if (!q) return -1;
        for (size_t i = 0; i < u->q_count; ++i) q[i] = u->queue[(u->q_head + i) % u->q_cap];
        free(u->queue);
        u->queue = q;
        u->q_head = 0;
        u->q_cap = cap;
    }
    return 0;
}

/* Queue n bytes, byte i not before at_cycles[i] (or all not before *at_cycles when `each` is
 * 0). */
static int queue_bytes(omb_avr_t *h, int uart, const uint8_t *data, size_t n,
                       const uint64_t *at_cycles, int each) {
    if (uart < 0 || uart >= OMB_AVR_UARTS) return -1;
    uart_t *u = &h->uart[uart];
    if (queue_reserve(u, n) != 0) return -1;
    for (size_t i = 0; i < n; ++i) {
        size_t at = (u->q_head + u->q_count) % u->q_cap;
        u->queue[at].not_before = at_cycles[each ? i : 0];
        u->queue[at].byte = data[i];
        u->q_count++;
    }
    if (!u->timer_armed) arm_feed(u);
    return 0;
}

int omb_avr_uart_send(omb_avr_t *h, int uart, const uint8_t *data, size_t n, uint64_t at_cycle) {
    return queue_bytes(h, uart, data, n, &at_cycle, 0);
}

int omb_avr_uart_send_each(omb_avr_t *h, int uart, const uint8_t *data,
                           const uint64_t *at_cycles, size_t n) {
    return queue_bytes(h, uart, data, n, at_cycles, 1);
}

int omb_avr_uart_direction_pin(omb_avr_t *h, int uart, char port, int bit, int transmit_level) {
    if (uart < 0 || uart >= OMB_AVR_UARTS) return -1;
    int watch = omb_avr_watch_pin(h, port, bit);
    if (watch < 0) return -1;
    h->uart[uart].gate_watch = watch;
    h->uart[uart].gate_tx_level = transmit_level != 0;
    return watch;
}

uint64_t omb_avr_uart_gated_in(omb_avr_t *h, int uart) {
    return uart >= 0 && uart < OMB_AVR_UARTS ? h->uart[uart].gated_in : 0;
}

size_t omb_avr_uart_queued(omb_avr_t *h, int uart) {
    return uart >= 0 && uart < OMB_AVR_UARTS ? h->uart[uart].q_count : 0;
}

uint64_t omb_avr_uart_cycles_per_byte(omb_avr_t *h, int uart) {
    return uart >= 0 && uart < OMB_AVR_UARTS ? h->uart[uart].uart->cycles_per_byte : 0;
}

/* A UART's log of transmitted (out) or received (in) bytes; NULL for no such UART. */
static const log_t *uart_log(omb_avr_t *h, int uart, int received) {
    if (uart < 0 || uart >= OMB_AVR_UARTS) return NULL;
    return received ? &h->uart[uart].in : &h->uart[uart].out;
}

static size_t uart_log_count(omb_avr_t *h, int uart, int received) {
    const log_t *l = uart_log(h, uart, received);
    return l ? l->count : 0;
}

static size_t uart_log_copy(omb_avr_t *h, int uart, int received, size_t start,
                            uint64_t *cycles, uint8_t *bytes, size_t max) {
    const log_t *l = uart_log(h, uart, received);
    return l ? log_copy(l, start, cycles, bytes, max) : 0;
}

size_t omb_avr_uart_count(omb_avr_t *h, int uart) { return uart_log_count(h, uart, 0); }

size_t omb_avr_uart_copy(omb_avr_t *h, int uart, size_t start, uint64_t *cycles,
                         uint8_t *bytes, size_t max) {
    return uart_log_copy(h, uart, 0, start, cycles, bytes, max);
}

size_t omb_avr_uart_in_count(omb_avr_t *h, int uart) { return uart_log_count(h, uart, 1); }

size_t omb_avr_uart_in_copy(omb_avr_t *h, int uart, size_t start, uint64_t *cycles,
                            uint8_t *bytes, size_t max) {
    return uart_log_copy(h, uart, 1, start, cycles, bytes, max);
}

size_t omb_avr_marker_count(omb_avr_t *h) { return h->markers.count; }

size_t omb_avr_marker_copy(omb_avr_t *h, size_t start, uint64_t *cycles, uint8_t *values,
                           size_t max) {
    return log_copy(&h->markers, start, cycles, values, max);
}

int omb_avr_watch_pin(omb_avr_t *h, char port, int bit) {
    if (h->npins >= OMB_AVR_MAX_PINS || bit < 0 || bit > 7) return -1;
    avr_irq_t *irq = avr_io_getirq(h->avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit);
    if (!irq) return -1;
    pin_t *p = &h->pins[h->npins];
    p->h = h;
    p->irq = irq;
    p->level = (int)(irq->value != 0);
    (void)log_push(&p->log, h->avr->cycle, (uint8_t)p->level);
    avr_irq_register_notify(irq, on_pin, p);
    return h->npins++;
}

size_t omb_avr_pin_count(omb_avr_t *h, int watch) {
    return watch >= 0 && watch < h->npins ? h->pins[watch].log.count : 0;
}

size_t omb_avr_pin_copy(omb_avr_t *h, int watch, size_t start, uint64_t *cycles,
                        uint8_t *levels, size_t max) {
    if (watch < 0 || watch >= h->npins) return 0;
    return log_copy(&h->pins[watch].log, start, cycles, levels, max);
}

int omb_avr_pin_level(omb_avr_t *h, int watch) {
    return watch >= 0 && watch < h->npins ? h->pins[watch].level : -1;
}

size_t omb_avr_read_data(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n) {
    uint32_t end = (uint32_t)h->avr->ramend + 1;
    if (addr >= end) return 0;
    if (n > end - addr) n = end - addr;
    memcpy(out, h->avr->data + addr, n);
    return n;
}

size_t omb_avr_read_flash(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n) {
    uint32_t end = h->avr->flashend + 1;
    if (addr >= end) return 0;
    if (n > end - addr) n = end - addr;
    memcpy(out, h->avr->flash + addr, n);
    return n;
}

int32_t omb_avr_stack_high_water(omb_avr_t *h) {
    if (h->heap_start <= 0) return -1;
    uint32_t a = (uint32_t)h->heap_start;
    while (a <= h->avr->ramend && h->avr->data[a] == OMB_AVR_STACK_PAINT) a++;
    return (int32_t)(h->avr->ramend + 1 - a);
}

uint32_t omb_avr_ramend(omb_avr_t *h) { return h->avr->ramend; }

/* ---- EEPROM ------------------------------------------------------------------------- */

static int eeprom_io(omb_avr_t *h, uint32_t addr, uint8_t *buf, size_t n, uint32_t ioctl) {
    avr_eeprom_desc_t d;
    if (n == 0) return 0;
    if (addr > h->avr->e2end || n > (size_t)h->avr->e2end + 1 - addr) return -1;
    d.ee = buf;
    d.offset = (uint16_t)addr;
    d.size = (uint32_t)n;
    /* simavr 1.6's EEPROM ioctl returns -1 even when it did the copy: not a result */
    (void)avr_ioctl(h->avr, ioctl, &d);
    return 0;
}

int omb_avr_eeprom_read(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n) {
    return eeprom_io(h, addr, out, n, AVR_IOCTL_EEPROM_GET);
}

int omb_avr_eeprom_write(omb_avr_t *h, uint32_t addr, const uint8_t *data, size_t n) {
    /* simavr copies from d.ee on SET: it does not write through it */
    return eeprom_io(h, addr, (uint8_t *)(uintptr_t)data, n, AVR_IOCTL_EEPROM_SET);
}

uint64_t omb_avr_eeprom_writes(omb_avr_t *h) { return h->eeprom_writes; }
