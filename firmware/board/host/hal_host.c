/* hal.h for the host build: ring buffers per port and direction (see hal_host.h). */
#include "board/host/hal_host.h"

#include "board/hal.h"

typedef struct {
    uint8_t data[HAL_HOST_BUFFER];
    uint16_t head; /* next write */
    uint16_t tail; /* next read */
    uint16_t count;
    uint32_t dropped;
} ring_t;

static ring_t rx[HAL_PORT_COUNT];
static ring_t tx[HAL_PORT_COUNT];
static uint32_t baud[HAL_PORT_COUNT];
static uint32_t now_us;
static uint8_t ticks;
/* stored inverted, so that the zero-initialised array reads as erased EEPROM (0xFF) */
static uint8_t eeprom_inv[HAL_HOST_EEPROM];
static uint32_t eeprom_writes;

static uint16_t ring_put(ring_t *r, const uint8_t *data, uint16_t n) {
    uint16_t put = 0;
    while (put < n && r->count < HAL_HOST_BUFFER) {
        r->data[r->head] = data[put++];
        r->head = (uint16_t)((r->head + 1u) % HAL_HOST_BUFFER);
        r->count++;
    }
    r->dropped += (uint32_t)(n - put);
    return put;
}

static uint16_t ring_get(ring_t *r, uint8_t *out, uint16_t max) {
    uint16_t got = 0;
    while (got < max && r->count > 0) {
        out[got++] = r->data[r->tail];
        r->tail = (uint16_t)((r->tail + 1u) % HAL_HOST_BUFFER);
        r->count--;
    }
    return got;
}

void hal_init(void) {
    for (uint8_t p = 0; p < HAL_PORT_COUNT; ++p) {
        rx[p] = (ring_t){0};
        tx[p] = (ring_t){0};
        baud[p] = 0;
    }
    now_us = 0;
    ticks = 0;
}

int16_t hal_serial_read(uint8_t port) {
    uint8_t byte;
    if (port >= HAL_PORT_COUNT || ring_get(&rx[port], &byte, 1) == 0) return -1;
    return (int16_t)byte;
}

uint16_t hal_serial_write(uint8_t port, const uint8_t *data, uint16_t n) {
    if (port >= HAL_PORT_COUNT) return 0;
    return ring_put(&tx[port], data, n);
}

uint16_t hal_serial_tx_pending(uint8_t port) {
    return port < HAL_PORT_COUNT ? tx[port].count : 0;
}

uint8_t hal_serial_set_baud(uint8_t port, uint32_t rate) {
    if (port >= HAL_PORT_COUNT || rate == 0) return 1;
    baud[port] = rate;
    return 0;
}

uint32_t hal_micros(void) { return now_us; }

uint8_t hal_take_ticks(void) {
    uint8_t n = ticks;
    ticks = 0;
    return n;
}

void hal_watchdog_kick(void) {}

void hal_idle(uint8_t port, uint8_t bytes) { /* the runner owns the clock: no sleep */
    (void)port;
    (void)bytes;
}

uint16_t hal_host_rx_push(uint8_t port, const uint8_t *data, uint16_t n) {
    if (port >= HAL_PORT_COUNT) return 0;
    return ring_put(&rx[port], data, n);
}

uint16_t hal_host_tx_pop(uint8_t port, uint8_t *out, uint16_t max) {
    if (port >= HAL_PORT_COUNT) return 0;
    return ring_get(&tx[port], out, max);
}

void hal_host_set_micros(uint32_t micros) { now_us = micros; }

void hal_host_add_ticks(uint8_t n) {
    uint16_t sum = (uint16_t)(ticks + n);
    ticks = sum > 255u ? 255u : (uint8_t)sum;
}

uint32_t hal_host_baud(uint8_t port) { return port < HAL_PORT_COUNT ? baud[port] : 0; }
uint32_t hal_host_rx_dropped(uint8_t port) { return port < HAL_PORT_COUNT ? rx[port].dropped : 0; }
uint32_t hal_host_tx_dropped(uint8_t port) { return port < HAL_PORT_COUNT ? tx[port].dropped : 0; }

void hal_eeprom_read(uint16_t addr, uint8_t *dst, uint8_t n) {
    for (uint8_t k = 0; k < n; ++k) {
        uint16_t a = (uint16_t)(addr + k);
        dst[k] = a < HAL_HOST_EEPROM ? (uint8_t)(eeprom_inv[a] ^ 0xFFu) : 0xFFu;
    }
}

uint8_t hal_eeprom_update(uint16_t addr, const uint8_t *src, uint8_t n) {
    uint8_t programmed = 0;
    for (uint8_t k = 0; k < n; ++k) {
        uint16_t a = (uint16_t)(addr + k);
        uint8_t now;
        if (a >= HAL_HOST_EEPROM) continue;
        now = (uint8_t)(eeprom_inv[a] ^ 0xFFu);
        if (now == src[k]) continue;
        eeprom_inv[a] = (uint8_t)(src[k] ^ 0xFFu);
        programmed++;
        eeprom_writes++;
    }
    return programmed;
}

void hal_host_eeprom_erase(void) {
    for (uint16_t a = 0; a < HAL_HOST_EEPROM; ++a) eeprom_inv[a] = 0;
    eeprom_writes = 0;
}

void hal_host_eeprom_load(const uint8_t *data, uint16_t n) {
    hal_host_eeprom_erase();
    for (uint16_t a = 0; a < n && a < HAL_HOST_EEPROM; ++a) {
        eeprom_inv[a] = (uint8_t)(data[a] ^ 0xFFu);
    }
}

void hal_host_eeprom_copy(uint8_t *out, uint16_t n) {
    for (uint16_t a = 0; a < n; ++a) {
        out[a] = a < HAL_HOST_EEPROM ? (uint8_t)(eeprom_inv[a] ^ 0xFFu) : 0xFFu;
    }
}

uint32_t hal_host_eeprom_writes(void) { return eeprom_writes; }
