/* ATmega2560 (Arduino Mega 2560) board configuration: which USART serves which hal port,
 * the RS-485 direction pin, baud rates and ring-buffer sizes. docs/wiring.md draws the
 * same choices as a wiring table; keep the two in step.
 *
 * Sources: ATmega2560 datasheet (Atmel-2549), sections "USART" (registers UCSRnA/B/C,
 * UBRRn, UDRn) and "I/O-Ports, Alternate Port Functions" (RXDn/TXDn pins); Arduino Mega
 * 2560 pin mapping (Arduino's variants/mega/pins_arduino.h, shipped by Debian's
 * arduino-core-avr): D0/D1 = PE0/PE1 (RX0/TX0, wired to the USB bridge), D19/D18 =
 * PD2/PD3 (RX1/TX1), D17/D16 = PH0/PH1 (RX2/TX2), D15/D14 = PJ0/PJ1 (RX3/TX3),
 * D22 = PA0.
 */
#ifndef OMBURO_BOARD_AVR_PINS_H
#define OMBURO_BOARD_AVR_PINS_H

/* USART number per hal port (hal.h: HAL_PORT_TELEMETRY, HAL_PORT_DXL, HAL_PORT_IMU). The
 * register and vector names in hal_avr.c are pasted from these numbers, so they must be
 * plain decimal literals 0..3 and pairwise different. */
#define AVR_TELEMETRY_USART 0 /* D0 RX0 = PE0, D1 TX0 = PE1: the Mega's USB serial */
#define AVR_DXL_USART 1       /* D19 RX1 = PD2, D18 TX1 = PD3: MAX485 RO / DI */
#define AVR_IMU_USART 2       /* D17 RX2 = PH0, D16 TX2 = PH1: MAX3232 R1OUT / T1IN */

/* The RX pins of the ports get their pull-up (datasheet, Alternate Port Functions: with the
 * receiver enabled the pin is an input regardless of DDxn, "the pull-up can still be
 * controlled by the PORTxn bit"). It matters on the RS-485 port: the MAX485's RO is
 * tri-stated while /RE is high (transmitting), so RXD1 would float. */
#define AVR_DXL_RX_PORT PORTD
#define AVR_DXL_RX_BIT 2 /* PD2 = RXD1 */
#define AVR_IMU_RX_PORT PORTH
#define AVR_IMU_RX_BIT 0 /* PH0 = RXD2 */
#define AVR_TELEMETRY_RX_PORT PORTE
#define AVR_TELEMETRY_RX_BIT 0 /* PE0 = RXD0 */

/* RS-485 transceiver direction: MAX485 DE and /RE tied together to D22 = PA0. High while
 * the board transmits (driver on, receiver off), low otherwise (receive). */
#define AVR_DXL_DIR_DDR DDRA
#define AVR_DXL_DIR_PORT PORTA
#define AVR_DXL_DIR_BIT 0 /* PA0 = Arduino D22 */

/* Default baud rates (hal_serial_set_baud changes them at run time). */
#define AVR_DXL_BAUD 1000000UL      /* MX-64 baud register 1 (U2X, UBRR = 1: exact); the
                                     * servos ship at 34 = 57142 bps, which is also exact
                                     * here (U2X, UBRR = 34) */
#define AVR_IMU_BAUD 115200UL       /* 3DM-GX4-25 factory default (U2X, UBRR = 16: +2.1 %) */
#define AVR_TELEMETRY_BAUD 115200UL /* USB serial */

/* The largest baud-rate error hal_serial_set_baud accepts, in tenths of a percent. 115200
 * at 16 MHz is +2.1 % at best (U2X, UBRR = 16), which every Arduino sketch uses; 230400 is
 * -3.5 % and is refused. The datasheet's "Asynchronous Operational Range" tables give
 * +4.35 % / -5.08 % total tolerance for 8 data bits in double-speed mode (the receiver
 * and the sender share it). */
#define AVR_BAUD_MAX_ERROR_PERMILLE 25

/* Ring-buffer sizes in bytes: powers of two, 2..256. Indices wider than a byte (a size of
 * 256) are read atomically by the main-line code. RAM: 736 bytes with these sizes. */
#define AVR_TELEMETRY_RX_SIZE 32
#define AVR_TELEMETRY_TX_SIZE 256 /* a telemetry frame per cycle at 115200: 115 bytes/8 ms */
#define AVR_DXL_RX_SIZE 64        /* an MX-64 status packet is at most ~20 bytes */
#define AVR_DXL_TX_SIZE 64
#define AVR_IMU_RX_SIZE 256 /* a MIP data packet per cycle plus slack */
#define AVR_IMU_TX_SIZE 64

/* The watchdog timeout (avr-libc <avr/wdt.h>): WDTO_120MS = WDP 0b0011 = 16K cycles of the
 * 128 kHz watchdog oscillator, 0.125 s typical (datasheet table "Watchdog Timer Prescale
 * Select"): 16 control periods of 8 ms. */
#define AVR_WATCHDOG_TIMEOUT WDTO_120MS

#endif
