/* The host board: hal.h over byte buffers that the runner (Python, through cffi) fills and
 * drains, and a clock and a tick that the runner sets. No threads: the runner calls the
 * firmware and these functions from one thread, in lockstep or in real time.
 */
#ifndef OMBURO_BOARD_HOST_H
#define OMBURO_BOARD_HOST_H

#include <stdint.h>

// @cffi-begin
enum { HAL_HOST_BUFFER = 1024 }; /* bytes per direction per port (as a board's ring) */

/* Runner side: bytes that arrived on a port's wire (returns how many fit). */
uint16_t hal_host_rx_push(uint8_t port, const uint8_t *data, uint16_t n);
/* Runner side: take up to max bytes the firmware transmitted (returns how many). */
uint16_t hal_host_tx_pop(uint8_t port, uint8_t *out, uint16_t max);
/* Runner side: the clock (microseconds) and the 125 Hz tick. */
void hal_host_set_micros(uint32_t micros);
void hal_host_add_ticks(uint8_t ticks);
uint32_t hal_host_baud(uint8_t port);
/* Counters of bytes that did not fit (a real board's ring overflowing loses them too). */
uint32_t hal_host_rx_dropped(uint8_t port);
uint32_t hal_host_tx_dropped(uint8_t port);
/* The EEPROM (the ATmega2560's 4 KB; erased: 0xFF). hal_init keeps it, as a chip keeps its
 * EEPROM over a reset: the runner erases, loads (a file) and copies it out (to save it). */
enum { HAL_HOST_EEPROM = 4096 };
void hal_host_eeprom_erase(void);
/* Bytes 0 .. n - 1 from data (n <= HAL_HOST_EEPROM; the rest erased). */
void hal_host_eeprom_load(const uint8_t *data, uint16_t n);
void hal_host_eeprom_copy(uint8_t *out, uint16_t n);
/* Bytes programmed by hal_eeprom_update since the last erase or load. */
uint32_t hal_host_eeprom_writes(void);
// @cffi-end

#endif
