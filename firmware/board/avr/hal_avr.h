/* ATmega2560 extras beyond hal.h: for the board's own programs (main.c, self-tests) and
 * for diagnostics. The application uses hal.h only.
 */
#ifndef OMBURO_BOARD_AVR_HAL_AVR_H
#define OMBURO_BOARD_AVR_HAL_AVR_H

#include <avr/io.h>
#include <stdint.h>

/* A cycle-exact marker for the simavr harness (sim_hw/simavr): one OUT to GPIOR0 (I/O
 * address 0x1E, data address 0x3E), 1 cycle; the harness records (cycle, value). On the
 * real chip GPIOR0 is a plain general-purpose register, so markers cost nothing else. */
static inline void avr_marker(uint8_t value) { GPIOR0 = value; }

/* MCUSR as it was at reset (PORF, EXTRF, BORF, WDRF, JTRF bits), saved before it is
 * cleared in .init3. */
uint8_t hal_avr_reset_flags(void);
/* Received bytes lost because the port's ring was full. */
uint16_t hal_avr_rx_dropped(uint8_t port);
/* Bytes received with a frame error (FEn) or after a data overrun (DORn). */
uint16_t hal_avr_rx_errors(uint8_t port);
/* The UBRR value and U2X bit last programmed for a port (for tests and diagnostics). */
uint16_t hal_avr_ubrr(uint8_t port);
uint8_t hal_avr_u2x(uint8_t port);

#endif
