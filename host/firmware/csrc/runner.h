/* The runner's side of the host board in one call (host/firmware/app.py FirmwareApp.instant):
 * what a lockstep runner does at each instant it gives the firmware, without a Python call
 * per step. Host only, not firmware: it drives the app and the host board (board/host)
 * from outside, as the runner's Python would, call for call.
 */
#ifndef OMBURO_HOST_RUNNER_H
#define OMBURO_HOST_RUNNER_H

#include <stdint.h>

#include "app/app.h"

// @cffi-begin
/* In this order: the bytes that arrived on the bus and the IMU ports (hal_host_rx_push),
 * the clock (hal_host_set_micros), ticks (hal_host_add_ticks), bytes from the PC on the
 * telemetry port, app_poll until a pass reads no byte (at most max_polls passes), and what
 * the app transmitted on the telemetry, bus and IMU ports, each emptied into its
 * HAL_HOST_BUFFER-byte part of out (its count in n_out). Returns the passes made. */
uint8_t omb_host_instant(app_t *app, uint32_t t_us, const uint8_t *dxl, uint16_t n_dxl,
                         const uint8_t *imu, uint16_t n_imu, uint8_t ticks,
                         const uint8_t *pc, uint16_t n_pc, uint8_t max_polls,
                         uint8_t *out, uint16_t *n_out);
// @cffi-end

#endif
