/* hal.h on the ATmega2560 registers (Arduino Mega 2560, 16 MHz).
 *
 * Serial: each hal port is one USART (pins.h) with an interrupt-driven receive ring
 * (USARTn_RX_vect) and transmit ring (USARTn_UDRE_vect). When the UDRE interrupt moves the
 * last queued byte into UDRn it clears TXCn and enables the transmit-complete interrupt
 * (USARTn_TX_vect), which fires once the last stop bit has left the shift register: that
 * is where the port stops being busy and where the RS-485 port drops the transceiver's
 * direction pin (DE and /RE) back to receive.
 *
 * Rings: power-of-two sizes, free-running 16-bit indices (count = head - tail, so a ring
 * holds its full size). Each index has one writer: the main line writes tx.head and
 * rx.tail, the ISRs write tx.tail and rx.head. The main line reads an ISR-written index
 * with interrupts off (a 16-bit load is two instructions on the AVR).
 *
 * Time: Timer1 in CTC mode (WGM12, TOP = OCR1A), prescaler 64 (CS11 | CS10): 16 MHz / 64
 * = 250 kHz, 4 us per count. TOP follows from the control period at compile time
 * (OMB_CONTROL_PERIOD_US, core/gains_generated.h, from host/gains.toml's rate_hz):
 * OCR1A = period / 4 us - 1, at 8000 us 1999 (2000 counts, 125 Hz). A period that is not a
 * whole number of counts, or too long for the 16-bit timer, stops the build (#error). The
 * compare-match ISR adds one period to the clock and counts the control tick.
 *
 * Watchdog: enabled in hal_init (pins.h: AVR_WATCHDOG_TIMEOUT); after a watchdog reset it
 * stays enabled at its shortest timeout, so .init3 disables it before anything else runs
 * (avr-libc manual, <avr/wdt.h>).
 *
 * Register and bit names are the datasheet's (ATmega2560, Atmel-2549).
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "board/avr/hal_avr.h"
#include "board/avr/pins.h"
#include "board/hal.h"
#include "core/gains_generated.h" /* OMB_CONTROL_PERIOD_US */
#include "static_assert.h"

#ifndef F_CPU
#error "F_CPU must be defined (16000000UL on the Arduino Mega 2560)"
#endif

/* Token pasting with the USART number expanded first: R(UCSR, 1, A) -> UCSR1A. */
#define CAT3_(a, b, c) a##b##c
#define R(a, n, c) CAT3_(a, n, c)

#define POW2(x) ((x) >= 2 && (x) <= 256 && ((x) & ((x)-1)) == 0)
#if !POW2(AVR_TELEMETRY_RX_SIZE) || !POW2(AVR_TELEMETRY_TX_SIZE) || !POW2(AVR_DXL_RX_SIZE) || \
    !POW2(AVR_DXL_TX_SIZE) || !POW2(AVR_IMU_RX_SIZE) || !POW2(AVR_IMU_TX_SIZE)
#error "ring sizes (pins.h) must be powers of two between 2 and 256"
#endif
#if AVR_TELEMETRY_USART == AVR_DXL_USART || AVR_TELEMETRY_USART == AVR_IMU_USART || \
    AVR_DXL_USART == AVR_IMU_USART
#error "each hal port needs its own USART (pins.h)"
#endif

/* Timer1 counts at F_CPU / 64; hal_micros() needs a whole number of microseconds per count. */
#define TIMER1_PRESCALE 64UL
#if (TIMER1_PRESCALE * 1000000UL) % F_CPU != 0
#error "F_CPU / 64 must give a whole number of microseconds per Timer1 count"
#endif
#define US_PER_COUNT_ ((TIMER1_PRESCALE * 1000000UL) / F_CPU)
#if (OMB_CONTROL_PERIOD_US % US_PER_COUNT_) != 0
#error "OMB_CONTROL_PERIOD_US (host/gains.toml rate_hz) is not a whole number of Timer1 counts"
#endif
#define TIMER1_COUNTS_ (OMB_CONTROL_PERIOD_US / US_PER_COUNT_)
#if TIMER1_COUNTS_ < 2 || TIMER1_COUNTS_ > 65536
#error "OMB_CONTROL_PERIOD_US (host/gains.toml rate_hz) does not fit Timer1 (16 bits at 4 us)"
#endif
#if OMB_CONTROL_PERIOD_US > 32767
#error "OMB_CONTROL_PERIOD_US above 32767 us: TICK_US is an enumerator (a 16-bit int here)"
#endif

enum {
    TICK_US = OMB_CONTROL_PERIOD_US, /* one control period */
    TIMER1_TOP = TIMER1_COUNTS_ - 1, /* OCR1A: the period in counts of 4 us, minus 1 */
    US_PER_COUNT = US_PER_COUNT_,    /* 64 / 16 MHz */
    /* a count below this with OCF1A set has wrapped (see hal_micros): half the period, 1000 */
    WRAP_GUARD = TIMER1_COUNTS_ / 2u,
};

typedef struct {
    uint8_t *buf;
    uint16_t mask;
    volatile uint16_t head; /* next write */
    volatile uint16_t tail; /* next read */
} ring_t;

typedef struct {
    ring_t rx;
    ring_t tx;
    volatile uint8_t busy; /* set by hal_serial_write, cleared by the TXC interrupt */
    volatile uint16_t rx_dropped;
    volatile uint16_t rx_errors;
    uint16_t ubrr;
    uint8_t u2x;
} port_t;

/* The rings index their buffers with mask = size - 1 under free-running 16-bit head and
 * tail: each size (pins.h) a power of two, at most 2^15. */
#define AVR_RING_SIZE_OK(n) ((n) > 0 && ((n) & ((n) - 1)) == 0 && (n) <= 32768L)
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_TELEMETRY_RX_SIZE), telemetry_rx_ring_size);
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_TELEMETRY_TX_SIZE), telemetry_tx_ring_size);
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_DXL_RX_SIZE), dxl_rx_ring_size);
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_DXL_TX_SIZE), dxl_tx_ring_size);
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_IMU_RX_SIZE), imu_rx_ring_size);
OMB_STATIC_ASSERT(AVR_RING_SIZE_OK(AVR_IMU_TX_SIZE), imu_tx_ring_size);

static uint8_t tel_rx[AVR_TELEMETRY_RX_SIZE], tel_tx[AVR_TELEMETRY_TX_SIZE];
static uint8_t dxl_rx[AVR_DXL_RX_SIZE], dxl_tx[AVR_DXL_TX_SIZE];
static uint8_t imu_rx[AVR_IMU_RX_SIZE], imu_tx[AVR_IMU_TX_SIZE];

static port_t ports[HAL_PORT_COUNT] = {
    [HAL_PORT_TELEMETRY] = {.rx = {tel_rx, AVR_TELEMETRY_RX_SIZE - 1u, 0, 0},
                            .tx = {tel_tx, AVR_TELEMETRY_TX_SIZE - 1u, 0, 0}},
    [HAL_PORT_DXL] = {.rx = {dxl_rx, AVR_DXL_RX_SIZE - 1u, 0, 0},
                      .tx = {dxl_tx, AVR_DXL_TX_SIZE - 1u, 0, 0}},
    [HAL_PORT_IMU] = {.rx = {imu_rx, AVR_IMU_RX_SIZE - 1u, 0, 0},
                      .tx = {imu_tx, AVR_IMU_TX_SIZE - 1u, 0, 0}},
};

/* The USART registers per hal port, for the main-line code (the ISRs name them directly). */
typedef struct {
    volatile uint8_t *ucsra, *ucsrb, *ucsrc, *ubrrh, *ubrrl;
} usart_regs_t;

#define USART_REGS(n) {&R(UCSR, n, A), &R(UCSR, n, B), &R(UCSR, n, C), &R(UBRR, n, H), &R(UBRR, n, L)}
static const usart_regs_t usart[HAL_PORT_COUNT] = {
    [HAL_PORT_TELEMETRY] = USART_REGS(AVR_TELEMETRY_USART),
    [HAL_PORT_DXL] = USART_REGS(AVR_DXL_USART),
    [HAL_PORT_IMU] = USART_REGS(AVR_IMU_USART),
};

/* Bit positions are the same in every USART (datasheet, USART register description);
 * USART0's names stand for all four. */
#define BIT_RXEN _BV(RXEN0)
#define BIT_TXEN _BV(TXEN0)
#define BIT_RXCIE _BV(RXCIE0)
#define BIT_TXCIE _BV(TXCIE0)
#define BIT_UDRIE _BV(UDRIE0)
#define BIT_U2X _BV(U2X0)
#define BIT_TXC _BV(TXC0)
#define BIT_RX_ERR (_BV(FE0) | _BV(DOR0))
#define FRAME_8N1 (_BV(UCSZ01) | _BV(UCSZ00)) /* UCSRnC: asynchronous, no parity, 1 stop */

static volatile uint32_t clock_us; /* microseconds at the last compare match */
static volatile uint8_t ticks;
/* hal_idle: set by the ISRs that leave the main line work; for the receive ring of
 * wake_port only once it holds wake_bytes */
static volatile uint8_t woken;
static volatile uint8_t wake_port = HAL_PORT_COUNT, wake_bytes = 1u;
static uint8_t reset_flags __attribute__((section(".noinit")));

/* Runs before the C runtime clears .bss: save and clear MCUSR, stop a watchdog that a
 * watchdog reset left running (WDRF must be cleared first, datasheet "WDTCSR"). */
void hal_avr_init3(void) __attribute__((naked, used, section(".init3")));
void hal_avr_init3(void) {
    reset_flags = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

/* ---- interrupt service routines, one set per USART ---------------------------------- */

#define DIR_RECEIVE() (AVR_DXL_DIR_PORT &= (uint8_t)~_BV(AVR_DXL_DIR_BIT))
#define DIR_TRANSMIT() (AVR_DXL_DIR_PORT |= _BV(AVR_DXL_DIR_BIT))

/* Read UCSRnA before UDRn: the error flags belong to the byte at the head of the receive
 * FIFO (datasheet, "Receiver Error Flags"). */
#define USART_ISRS(n, P, SIZE_RX, SIZE_TX, ON_TX_DONE)                                      \
    ISR(R(USART, n, _RX_vect)) {                                                            \
        uint8_t status = R(UCSR, n, A);                                                     \
        uint8_t byte = R(UDR, n, );                                                         \
        port_t *p = &ports[P];                                                              \
        uint16_t h = p->rx.head;                                                            \
        if (status & BIT_RX_ERR) p->rx_errors++;                                            \
        if ((uint16_t)(h - p->rx.tail) < (SIZE_RX)) {                                       \
            p->rx.buf[h & ((SIZE_RX)-1u)] = byte;                                           \
            p->rx.head = (uint16_t)(h + 1u);                                                \
            if ((P) != wake_port || (uint16_t)(h + 1u - p->rx.tail) >= wake_bytes)          \
                woken = 1;                                                                  \
        } else {                                                                            \
            p->rx_dropped++;                                                                \
        }                                                                                   \
    }                                                                                       \
    ISR(R(USART, n, _UDRE_vect)) {                                                          \
        port_t *p = &ports[P];                                                              \
        uint16_t t = p->tx.tail;                                                            \
        R(UDR, n, ) = p->tx.buf[t & ((SIZE_TX)-1u)];                                        \
        t = (uint16_t)(t + 1u);                                                             \
        p->tx.tail = t;                                                                     \
        if (t == p->tx.head) {                                                              \
            /* last byte is in UDRn: clear a stale TXCn (after the write, so that it can */ \
            /* only be set again by this byte), then wait for transmit complete */          \
            R(UCSR, n, A) = (uint8_t)((R(UCSR, n, A) & BIT_U2X) | BIT_TXC);                 \
            R(UCSR, n, B) = (uint8_t)((R(UCSR, n, B) & (uint8_t)~BIT_UDRIE) | BIT_TXCIE);   \
        }                                                                                   \
    }                                                                                       \
    ISR(R(USART, n, _TX_vect)) {                                                            \
        R(UCSR, n, B) &= (uint8_t)~BIT_TXCIE;                                               \
        ports[P].busy = 0;                                                                  \
        ON_TX_DONE;                                                                         \
    }

USART_ISRS(AVR_TELEMETRY_USART, HAL_PORT_TELEMETRY, AVR_TELEMETRY_RX_SIZE, AVR_TELEMETRY_TX_SIZE,
           (void)0)
USART_ISRS(AVR_DXL_USART, HAL_PORT_DXL, AVR_DXL_RX_SIZE, AVR_DXL_TX_SIZE, DIR_RECEIVE())
USART_ISRS(AVR_IMU_USART, HAL_PORT_IMU, AVR_IMU_RX_SIZE, AVR_IMU_TX_SIZE, (void)0)

ISR(TIMER1_COMPA_vect) {
    clock_us += TICK_US;
    if (ticks != UINT8_MAX) ticks++;
    woken = 1;
}

/* ---- main-line side ----------------------------------------------------------------- */

static inline __attribute__((always_inline)) uint16_t read_index(const volatile uint16_t *index) {
    uint16_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = *index; }
    return v;
}

/* Baud-rate divisor (datasheet, "Equations for Calculating Baud Rate Register Setting"):
 * UBRR = f / (8 baud) - 1 with U2X, f / (16 baud) - 1 without, rounded to nearest. */
static uint32_t divisor_error_permille(uint32_t baud, uint8_t div, uint16_t *ubrr_out) {
    uint32_t step = (uint32_t)div * baud;
    uint32_t n = (F_CPU + step / 2u) / step; /* UBRR + 1 */
    if (n < 1u) n = 1u;
    if (n > 4096u) n = 4096u;
    uint32_t actual = F_CPU / ((uint32_t)div * n);
    uint32_t diff = actual > baud ? actual - baud : baud - actual;
    *ubrr_out = (uint16_t)(n - 1u);
    return diff * 1000u / baud; /* diff < baud <= 2e6: no overflow */
}

uint8_t hal_serial_set_baud(uint8_t port, uint32_t baud) {
    if (port >= HAL_PORT_COUNT || baud == 0u || baud > F_CPU / 8u) return 1;
    uint16_t ubrr2, ubrr1;
    uint32_t err2 = divisor_error_permille(baud, 8u, &ubrr2);
    uint32_t err1 = divisor_error_permille(baud, 16u, &ubrr1);
    uint8_t u2x = err2 <= err1; /* ties: double speed (1 Mbps: UBRR = 1) */
    uint32_t err = u2x ? err2 : err1;
    uint16_t ubrr = u2x ? ubrr2 : ubrr1;
    if (err > AVR_BAUD_MAX_ERROR_PERMILLE) return 1;
    const usart_regs_t *r = &usart[port];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        /* U2X and the frame format before UBRR: the datasheet updates the prescaler on the
         * UBRRnL write, and simavr computes its byte time there too. */
        *r->ucsra = u2x ? BIT_U2X : 0u; /* FEn, DORn, UPEn written as zero, as required */
        *r->ucsrc = FRAME_8N1;
        *r->ubrrh = (uint8_t)(ubrr >> 8);
        *r->ubrrl = (uint8_t)ubrr;
        ports[port].ubrr = ubrr;
        ports[port].u2x = u2x;
    }
    return 0;
}

void hal_init(void) {
    cli();
    PRR0 &= (uint8_t)~(_BV(PRUSART0) | _BV(PRTIM1)); /* power on (reset value 0 anyway) */
    PRR1 &= (uint8_t)~(_BV(PRUSART1) | _BV(PRUSART2) | _BV(PRUSART3));

    DIR_RECEIVE();
    AVR_DXL_DIR_DDR |= _BV(AVR_DXL_DIR_BIT);
    AVR_DXL_RX_PORT |= _BV(AVR_DXL_RX_BIT);
    AVR_IMU_RX_PORT |= _BV(AVR_IMU_RX_BIT);
    AVR_TELEMETRY_RX_PORT |= _BV(AVR_TELEMETRY_RX_BIT);

    static const uint32_t baud[HAL_PORT_COUNT] = {
        [HAL_PORT_TELEMETRY] = AVR_TELEMETRY_BAUD,
        [HAL_PORT_DXL] = AVR_DXL_BAUD,
        [HAL_PORT_IMU] = AVR_IMU_BAUD,
    };
    for (uint8_t p = 0; p < HAL_PORT_COUNT; ++p) {
        port_t *s = &ports[p];
        s->rx.head = s->rx.tail = 0;
        s->tx.head = s->tx.tail = 0;
        s->busy = 0;
        s->rx_dropped = s->rx_errors = 0;
        *usart[p].ucsrb = 0;
        (void)hal_serial_set_baud(p, baud[p]);
        *usart[p].ucsrb = BIT_RXEN | BIT_TXEN | BIT_RXCIE;
    }

    clock_us = 0;
    ticks = 0;
    TCCR1B = 0; /* stopped while it is set up */
    TCCR1A = 0;
    TCNT1 = 0;
    OCR1A = TIMER1_TOP;
    TIFR1 = _BV(OCF1A); /* a pending match from before is cleared by writing one */
    TIMSK1 = _BV(OCIE1A);
    TCCR1B = _BV(WGM12) | _BV(CS11) | _BV(CS10);

    wdt_enable(AVR_WATCHDOG_TIMEOUT);
    /* interrupts stay off: main() enables them once the application is initialised */
}

int16_t hal_serial_read(uint8_t port) {
    if (port >= HAL_PORT_COUNT) return -1;
    ring_t *r = &ports[port].rx;
    uint16_t t = r->tail;
    if (read_index(&r->head) == t) return -1;
    uint8_t byte = r->buf[t & r->mask];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { r->tail = (uint16_t)(t + 1u); }
    return (int16_t)byte;
}

uint16_t hal_serial_write(uint8_t port, const uint8_t *data, uint16_t n) {
    if (port >= HAL_PORT_COUNT || n == 0u) return 0;
    port_t *s = &ports[port];
    ring_t *r = &s->tx;
    uint16_t h = r->head;
    uint16_t room = (uint16_t)(r->mask + 1u - (uint16_t)(h - read_index(&r->tail)));
    uint16_t put = n < room ? n : room;
    if (put == 0u) return 0;
    for (uint16_t i = 0; i < put; ++i) r->buf[(uint16_t)(h + i) & r->mask] = data[i];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        r->head = (uint16_t)(h + put);
        s->busy = 1;
        if (port == HAL_PORT_DXL) DIR_TRANSMIT();
        /* more bytes to come: no transmit-complete yet; UDRE takes over */
        *usart[port].ucsrb = (uint8_t)((*usart[port].ucsrb & (uint8_t)~BIT_TXCIE) | BIT_UDRIE);
    }
    return put;
}

uint16_t hal_serial_tx_pending(uint8_t port) {
    if (port >= HAL_PORT_COUNT) return 0;
    port_t *s = &ports[port];
    uint16_t queued, busy;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        queued = (uint16_t)(s->tx.head - s->tx.tail);
        busy = s->busy;
    }
    /* Queued bytes plus one for the byte(s) in UDRn and the shift register: zero exactly
     * when the last stop bit has left (the TXC interrupt has run). */
    return (uint16_t)(queued + busy);
}

uint32_t hal_micros(void) {
    uint32_t base;
    uint16_t count;
    uint8_t pending;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        base = clock_us;
        count = TCNT1;
        pending = (uint8_t)(TIFR1 & _BV(OCF1A));
    }
    /* A match the ISR has not served yet: if the count is small it has already wrapped to
     * 0 (it was read after the match); a count near TOP was read just before it. */
    if (pending && count < WRAP_GUARD) base += TICK_US;
    return base + (uint32_t)count * US_PER_COUNT;
}

uint8_t hal_take_ticks(void) {
    uint8_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        n = ticks;
        ticks = 0;
    }
    return n;
}

void hal_watchdog_kick(void) { wdt_reset(); }

/* avr-libc's EEPROM access (<avr/eeprom.h>): each write waits for the one before (EEPE),
 * about 3.4 ms (ATmega2560 datasheet, Table 8-1 EEPROM programming time). */
void hal_eeprom_read(uint16_t addr, uint8_t *dst, uint8_t n) {
    eeprom_read_block(dst, (const void *)(uintptr_t)addr, n);
}

uint8_t hal_eeprom_update(uint16_t addr, const uint8_t *src, uint8_t n) {
    uint8_t programmed = 0;
    for (uint8_t k = 0; k < n; ++k) {
        uint8_t *at = (uint8_t *)(uintptr_t)(addr + k);
        if (eeprom_read_byte(at) == src[k]) continue;
        hal_watchdog_kick();
        eeprom_write_byte(at, src[k]);
        programmed++;
    }
    return programmed;
}

/* Whether ISRs have left the main line work: a tick, a received byte, on `port` `bytes` of
 * them. Interrupts off. */
static uint8_t work_waiting(uint8_t port, uint8_t bytes) {
    for (uint8_t p = 0; p < HAL_PORT_COUNT; ++p) {
        uint16_t waiting = (uint16_t)(ports[p].rx.head - ports[p].rx.tail);
        if (waiting >= (p == port ? bytes : 1u)) return 1;
    }
    return ticks != 0u;
}

/* Idle sleep (datasheet "Power Management and Sleep Modes": SM2..0 = 000 stops the CPU and
 * flash clocks only; the USARTs, Timer1 and the watchdog run on and any of their interrupts
 * wakes the CPU, which runs the ISR and then goes on after the SLEEP). The check and the
 * SLEEP are atomic: with interrupts off, look for work an ISR has left; SEI enables
 * interrupts only after the next instruction (datasheet, "SREG"), so an interrupt that
 * comes after the check wakes the SLEEP instead of being missed (avr-libc <avr/sleep.h>,
 * the sleep_enable; sei; sleep_cpu pattern). An interrupt that leaves no work (a transmit
 * ISR moving the next byte into UDRn, the TXC that releases the RS-485 direction; a byte on
 * `port` while fewer than `bytes` wait) does not set `woken` and the CPU goes back to sleep
 * at once: the main line has nothing to do for it yet. At least the tick ends the sleep,
 * once a period, so the caller kicks the watchdog every period. simavr skips the sleeping
 * cycles at once to its next timer or UART event. */
void hal_idle(uint8_t port, uint8_t bytes) {
    if (bytes == 0u) bytes = 1u;
    cli();
    if (!work_waiting(port, bytes)) {
        wake_port = port;
        wake_bytes = bytes;
        woken = 0;
        /* SLEEP_MODE_IDLE; avr-libc's set_sleep_mode trips -Wconversion */
        SMCR = (uint8_t)(SMCR & (uint8_t)~(_BV(SM2) | _BV(SM1) | _BV(SM0)));
        sleep_enable();
        do {
            sei();
            sleep_cpu();
            /* simavr 1.6 serves an interrupt pending at SEI two instructions later, the chip
             * one (the SLEEP, which then does not sleep): without this NOP the CLI would shut
             * it out in simavr and the loop would spin until the watchdog bit */
            __asm__ __volatile__("nop");
            cli();
        } while (!woken);
        sleep_disable();
    }
    sei();
}

uint8_t hal_avr_reset_flags(void) { return reset_flags; }

uint16_t hal_avr_rx_dropped(uint8_t port) {
    if (port >= HAL_PORT_COUNT) return 0;
    return read_index(&ports[port].rx_dropped);
}

uint16_t hal_avr_rx_errors(uint8_t port) {
    if (port >= HAL_PORT_COUNT) return 0;
    return read_index(&ports[port].rx_errors);
}

uint16_t hal_avr_ubrr(uint8_t port) { return port < HAL_PORT_COUNT ? ports[port].ubrr : 0u; }
uint8_t hal_avr_u2x(uint8_t port) { return port < HAL_PORT_COUNT ? ports[port].u2x : 0u; }
