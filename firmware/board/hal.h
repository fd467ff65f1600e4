/* The hardware-abstraction layer: the only thing the firmware application knows of a board.
 *
 * Two boards implement it (ArduPilot's AP_HAL idea: simulation is one more board):
 * - board/avr/: ATmega2560 registers (USARTs with interrupt-driven ring buffers, the
 *   RS-485 direction pin, a timer for the 125 Hz tick and the microsecond clock, watchdog);
 * - board/host/: byte buffers that Python fills and drains through cffi, and a clock and a
 *   tick that the runner sets (real time or lockstep).
 *
 * Ports: three serial links. The Dynamixel bus is RS-485 half duplex: the board drives the
 * transceiver's direction pin itself (transmit while bytes are queued, back to receive when
 * the last stop bit has left), so the application only writes and reads bytes.
 * All functions are non-blocking, but hal_eeprom_update.
 */
#ifndef OMBURO_BOARD_HAL_H
#define OMBURO_BOARD_HAL_H

#include <stdint.h>

// @cffi-begin
enum hal_port {
    HAL_PORT_TELEMETRY = 0, /* the Mega's USB serial (USART0) */
    HAL_PORT_DXL = 1,       /* RS-485 to the two MX-64 (Dynamixel Protocol 1.0) */
    HAL_PORT_IMU = 2,       /* RS-232 to the 3DM-GX4-25 (MIP) */
    HAL_PORT_COUNT = 3
};

void hal_init(void);
/* Next received byte (0..255), or -1 when none is waiting. */
int16_t hal_serial_read(uint8_t port);
/* Queue bytes for transmission; returns how many were accepted (the rest did not fit). */
uint16_t hal_serial_write(uint8_t port, const uint8_t *data, uint16_t n);
/* Bytes accepted by hal_serial_write that have not yet left the wire completely. */
uint16_t hal_serial_tx_pending(uint8_t port);
/* Change a port's baud rate (takes effect for the next byte). 0 on success. */
uint8_t hal_serial_set_baud(uint8_t port, uint32_t baud);
/* Microseconds since hal_init, wrapping at 2^32. */
uint32_t hal_micros(void);
/* Control ticks (125 Hz) elapsed since the last call; 0 if none. */
uint8_t hal_take_ticks(void);
/* Feed the watchdog (a no-op on the host). */
void hal_watchdog_kick(void);
/* Nothing to do until an interrupt leaves work: sleep until a tick comes, a byte arrives on
 * a port other than `port`, or `bytes` bytes (1: any) are waiting on `port`; return at once
 * if that is so already (checked with interrupts off, so nothing is missed). Bytes are
 * never held back from hal_serial_read: `bytes` only spares a wake-up per byte. A no-op on
 * the host. */
void hal_idle(uint8_t port, uint8_t bytes);
/* The parameters' non-volatile memory (the ATmega2560's 4 KB EEPROM; a RAM array, or a file
 * the runner loads and saves, on the host). Read n bytes from addr. */
void hal_eeprom_read(uint16_t addr, uint8_t *dst, uint8_t n);
/* Write n bytes at addr, programming only the bytes that differ; returns how many were
 * programmed. The one function here that blocks: about 3.4 ms per programmed byte on the
 * AVR (ATmega2560 datasheet, EEPROM programming time), kicking the watchdog between bytes. */
uint8_t hal_eeprom_update(uint16_t addr, const uint8_t *src, uint8_t n);
// @cffi-end

#endif
