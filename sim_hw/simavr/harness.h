/* A deterministic, single-threaded libsimavr harness for the ATmega2560 firmware
 * (sim_hw/avr/chip.py wraps it; docs/avr.md describes it).
 *
 * - load an ELF into a fresh atmega2560 at 16 MHz; SLEEP never sleeps in real time;
 * - run until a cycle count;
 * - UARTs 0..3: bytes the firmware transmits, stamped with the cycle of the UDRn write;
 *   bytes to receive, queued with the cycle they may start at, fed back to back at the
 *   UART's simavr byte time, holding off while simavr signals XOFF (its input FIFO full);
 * - GPIOR0 (data address 0x3E) writes recorded as (cycle, value) markers;
 * - pin changes of watched port pins recorded as (cycle, level);
 * - stack high-water mark: RAM between __heap_start (or _end) and RAMEND is painted before the first
 *   instruction; the unpainted span at the top is the deepest the stack has been.
 * - optionally simavr's gdb stub (omb_avr_gdb_start), which stops the cycle counter while the
 *   debugger holds the CPU (docs/debugging.md).
 * No threads, no wall clock: the same ELF and inputs give the same outputs.
 */
#ifndef OMBURO_SIMAVR_HARNESS_H
#define OMBURO_SIMAVR_HARNESS_H

#include <stddef.h>
#include <stdint.h>

// @cffi-begin
typedef struct omb_avr omb_avr_t;

enum { OMB_AVR_UARTS = 4, OMB_AVR_MAX_PINS = 8, OMB_AVR_STACK_PAINT = 0xC5 };

/* Load an ELF, or an Intel HEX (a .hex path: loaded at its addresses, started at the lowest
 * one, as the BOOTRST fuse starts a bootloader). NULL on failure, with a reason in err. */
omb_avr_t *omb_avr_new(const char *elf_path, uint32_t frequency, char *err, size_t err_len);
void omb_avr_free(omb_avr_t *h);
/* Run until the cycle counter reaches at least `cycle`; returns simavr's CPU state
 * (cpu_Running = 2 ... cpu_Done = 7, cpu_Crashed = 8). */
int omb_avr_run_until(omb_avr_t *h, uint64_t cycle);
uint64_t omb_avr_cycle(omb_avr_t *h);
/* Cycles the CPU has spent asleep (SLEEP until an interrupt), which simavr skips at once
 * to its next timer or UART event instead of running them one by one. */
uint64_t omb_avr_slept_cycles(omb_avr_t *h);
int omb_avr_state(omb_avr_t *h);
/* Fast-forward over a busy-wait (on from load): a loop whose whole state comes round again
 * at one PC with nothing but the CPU acting is jumped over up to the next cycle timer,
 * cycle-exact (harness.c says when). Off: every instruction is run. */
void omb_avr_fast_forward(omb_avr_t *h, int on);
/* Cycles the fast-forward has jumped over since load. */
uint64_t omb_avr_skipped_cycles(omb_avr_t *h);
/* Start simavr's gdb stub (avr_gdb_init) on TCP `port` (it listens on every interface) and
 * hold the CPU at its reset vector: runs advance no cycle while the debugger holds it (not
 * yet connected, at a breakpoint, between steps), so simulated time stops with it. When the
 * debugger disconnects the CPU runs on. While it is held, a run returns cpu_Stopped after
 * at most one wait for the debugger (10 ms), short of its cycle: call it again.
 * 0, or -1 (already on, a bad port, or a failed bind). */
int omb_avr_gdb_start(omb_avr_t *h, int port);

/* Run until the cycle counter reaches at least `cycle`, or stop early right after the
 * firmware's UDRn write of a byte that is an event for the devices on the other end:
 * on a UART in `packet_mask` (bit n: USARTn) the last byte of a Dynamixel 1.0 packet by
 * its framing alone (FF FF ID LEN, then LEN bytes; no checksum check), on one in
 * `mip_mask` a byte that may end a MIP packet (the last of length + 6 bytes from any 75 65
 * before it: harness.c mip_may_end), on one in `byte_mask` any byte. A co-simulation then
 * meets the devices only where they can act.
 * Returns simavr's CPU state; *stopped_uart is the UART that stopped it, or -1. */
int omb_avr_run_until_event(omb_avr_t *h, uint64_t cycle, unsigned packet_mask,
                            unsigned byte_mask, unsigned mip_mask, int *stopped_uart);

/* Queue bytes to receive on a UART, the first not before `at_cycle`. 0, or -1. */
int omb_avr_uart_send(omb_avr_t *h, int uart, const uint8_t *data, size_t n, uint64_t at_cycle);
/* Queue bytes with a start cycle each: byte i not before at_cycles[i] (and never before the
 * previous one has arrived, as for omb_avr_uart_send). One call for a device's whole output.
 * 0, or -1. */
int omb_avr_uart_send_each(omb_avr_t *h, int uart, const uint8_t *data,
                           const uint64_t *at_cycles, size_t n);
/* A half-duplex line's direction pin (port 'A'..'L', bit): bytes queued for `uart` reach its
 * receiver only while the pin is not at `transmit_level` (the transceiver's receiver is off
 * while it drives the line); the pin is watched from now (omb_avr_watch_pin). Returns the
 * watch index, or -1. What the firmware transmits is gated by the caller (the pin's changes
 * are in the watch's log). */
int omb_avr_uart_direction_pin(omb_avr_t *h, int uart, char port, int bit, int transmit_level);
/* Bytes the direction pin kept from the receiver so far. */
uint64_t omb_avr_uart_gated_in(omb_avr_t *h, int uart);
/* Bytes still queued for the firmware to receive. */
size_t omb_avr_uart_queued(omb_avr_t *h, int uart);
/* simavr's byte time of a UART in cycles (it counts 11 bits per 8N1 byte). */
uint64_t omb_avr_uart_cycles_per_byte(omb_avr_t *h, int uart);
/* Transmitted bytes recorded so far; copy entries [start, start + max) out. */
size_t omb_avr_uart_count(omb_avr_t *h, int uart);
size_t omb_avr_uart_copy(omb_avr_t *h, int uart, size_t start, uint64_t *cycles,
                         uint8_t *bytes, size_t max);
/* Bytes handed to the chip's receiver so far (the cycle simavr got each one: the chip's
 * arrival time, after the feed's spacing); copy entries [start, start + max) out. */
size_t omb_avr_uart_in_count(omb_avr_t *h, int uart);
size_t omb_avr_uart_in_copy(omb_avr_t *h, int uart, size_t start, uint64_t *cycles,
                            uint8_t *bytes, size_t max);

size_t omb_avr_marker_count(omb_avr_t *h);
size_t omb_avr_marker_copy(omb_avr_t *h, size_t start, uint64_t *cycles, uint8_t *values,
                           size_t max);

/* Record changes of port pin (port 'A'..'L', bit 0..7); returns a watch index or -1. */
int omb_avr_watch_pin(omb_avr_t *h, char port, int bit);
size_t omb_avr_pin_count(omb_avr_t *h, int watch);
size_t omb_avr_pin_copy(omb_avr_t *h, int watch, size_t start, uint64_t *cycles,
                        uint8_t *levels, size_t max);
/* Current level of a watched pin as last driven (0/1). */
int omb_avr_pin_level(omb_avr_t *h, int watch);

/* Data-space address of an ELF symbol (RAM symbols without the 0x800000 offset), or -1. */
int64_t omb_avr_symbol(omb_avr_t *h, const char *name);
/* Copy n bytes of data space (registers, I/O, RAM) from addr; returns bytes copied. */
size_t omb_avr_read_data(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n);
/* Copy flash bytes from a byte address; returns bytes copied. */
size_t omb_avr_read_flash(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n);

/* Deepest stack use in bytes since load (RAMEND - lowest touched address + 1), or -1 when
 * the image has no __heap_start/_end symbol (a HEX). */
int32_t omb_avr_stack_high_water(omb_avr_t *h);

/* The chip's EEPROM (simavr's avr_eeprom, AVR_IOCTL_EEPROM_GET/SET): copy n bytes from
 * addr out, or in (as a programmer would, not counted below); 0, or -1 outside it. */
int omb_avr_eeprom_read(omb_avr_t *h, uint32_t addr, uint8_t *out, size_t n);
int omb_avr_eeprom_write(omb_avr_t *h, uint32_t addr, const uint8_t *data, size_t n);
/* Bytes the firmware programmed: writes of EECR with EEPE set (ATmega2560 datasheet,
 * "EEPROM Control Register": setting EEPE starts one byte's write) since load. */
uint64_t omb_avr_eeprom_writes(omb_avr_t *h);
uint32_t omb_avr_ramend(omb_avr_t *h);
// @cffi-end

#endif
