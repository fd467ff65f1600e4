/* Commands to the board (command.h). */
#include "protocol/command.h"

#include <string.h>

/* Argument bytes each command takes (0xFF: unknown command). */
static uint8_t expected_args(uint8_t cmd)
{
    switch (cmd) {
    case APP_CMD_SET_VELOCITY: return 4;
    case APP_CMD_DISARM: return 0;
    default: return 0xFF;
    }
}

void app_cmd_init(app_cmd_parser_t *p) { memset(p, 0, sizeof(*p)); }

static void sum(app_cmd_parser_t *p, uint8_t byte)
{
    p->ck_a = (uint8_t)(p->ck_a + byte);
    p->ck_b = (uint8_t)(p->ck_b + p->ck_a);
}

static void bad(app_cmd_parser_t *p)
{
    if (p->n_bad != 0xFFFFu) p->n_bad++;
    p->pos = 0;
}

uint8_t app_cmd_feed(app_cmd_parser_t *p, uint8_t byte, app_cmd_t *out)
{
    uint8_t args;

    switch (p->pos) {
    case 0: /* sync 1 */
        if (byte == APP_CMD_SYNC1) {
            p->ck_a = p->ck_b = 0;
            sum(p, byte);
            p->pos = 1;
        }
        return 0;
    case 1: /* sync 2 */
        if (byte == APP_CMD_SYNC2) {
            sum(p, byte);
            p->pos = 2;
        } else if (byte == APP_CMD_SYNC1) { /* A5 A5 5B: the second A5 starts it */
            p->ck_a = p->ck_b = 0;
            sum(p, byte);
        } else {
            p->pos = 0;
        }
        return 0;
    case 2: /* LEN: the command byte and its arguments */
        if (byte < 1u || byte > (uint8_t)(1u + APP_CMD_MAX_ARGS)) {
            bad(p);
            return 0;
        }
        p->len = byte;
        sum(p, byte);
        p->pos = 3;
        return 0;
    default:
        break;
    }
    /* positions 3 .. 3 + len - 1: command then arguments; then the two checksum bytes */
    if (p->pos < (uint8_t)(3u + p->len)) {
        if (p->pos == 3u) {
            p->cur.cmd = byte;
            p->cur.n_args = (uint8_t)(p->len - 1u);
        } else {
            p->cur.args[p->pos - 4u] = byte;
        }
        sum(p, byte);
        p->pos++;
        return 0;
    }
    if (p->pos == (uint8_t)(3u + p->len)) {
        if (byte != p->ck_a) {
            bad(p);
            return 0;
        }
        p->pos++;
        return 0;
    }
    /* last byte: CK_B */
    args = expected_args(p->cur.cmd);
    if (byte != p->ck_b || args != p->cur.n_args) {
        bad(p);
        return 0;
    }
    p->pos = 0;
    if (p->n_ok != 0xFFFFu) p->n_ok++;
    *out = p->cur;
    return 1;
}

int16_t app_cmd_i16(const app_cmd_t *c, uint8_t i)
{
    uint16_t v = (uint16_t)((uint16_t)c->args[i] | (uint16_t)((uint16_t)c->args[i + 1u] << 8));
    /* two's complement without an implementation-defined conversion */
    return v < 0x8000u ? (int16_t)v : (int16_t)(-(int16_t)(0xFFFFu - v) - 1);
}
