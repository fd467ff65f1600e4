/* Commands to the board on the telemetry port (the Mega's USB serial, USART0).
 *
 *   A5 5B | LEN | CMD | args (LEN - 1 bytes) | CK_A CK_B
 *
 * The checksum is the telemetry frame's Fletcher (MIP's: a += x; b += a, mod 256) over every
 * byte from the first sync byte to the last argument byte; the second sync byte (5B, not
 * the frame's 5A) keeps a looped-back telemetry stream from reading as commands.
 * Little-endian arguments. docs/telemetry.md lists them byte for byte.
 *
 *   01 SET_VELOCITY  int16 vx, int16 vy: the commanded velocity, Q3.12 m/s (the core ramps
 *                    to it with its trapezoid and clamps it to its limits)
 *   02 DISARM        torque off now (the app goes to FAULT, code APP_FAULT_COMMAND of app.h)
 *
 * Incremental, one byte at a time, bounded memory; a bad frame is counted and dropped.
 */
#ifndef OMBURO_PROTOCOL_COMMAND_H
#define OMBURO_PROTOCOL_COMMAND_H

#include <stdint.h>

// @cffi-begin
enum {
    APP_CMD_SYNC1 = 0xA5,
    APP_CMD_SYNC2 = 0x5B,
    APP_CMD_MAX_ARGS = 8,
    APP_CMD_SET_VELOCITY = 0x01,
    APP_CMD_DISARM = 0x02
};

typedef struct {
    uint8_t cmd;
    uint8_t n_args;
    uint8_t args[APP_CMD_MAX_ARGS];
} app_cmd_t;

typedef struct {
    uint8_t pos;  /* bytes of the frame so far (0: hunting for the sync) */
    uint8_t len;  /* LEN of the frame being read */
    uint8_t ck_a; /* running Fletcher sums */
    uint8_t ck_b;
    app_cmd_t cur;
    uint16_t n_ok;  /* complete, good commands */
    uint16_t n_bad; /* frames dropped: bad length, unknown command, bad checksum */
} app_cmd_parser_t;

void app_cmd_init(app_cmd_parser_t *p);
/* Feed one byte; 1 when it completed a good command (copied to *out), else 0. */
uint8_t app_cmd_feed(app_cmd_parser_t *p, uint8_t byte, app_cmd_t *out);
/* The little-endian int16 at args[i], args[i + 1]. */
int16_t app_cmd_i16(const app_cmd_t *c, uint8_t i);
// @cffi-end

#endif
