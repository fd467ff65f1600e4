/* Parameters on the board: the core's run-time configuration (omb_config_t, controller.h) as
 * named parameters, read and set over the telemetry port and kept in EEPROM, as ArduPilot's
 * AP_Param and PX4's parameters are (docs/parameters.md).
 *
 * One table (params.c, in flash on the AVR): each parameter's name, the field of
 * omb_config_t it is, its type and Q format (fraction bits of fixed.h's scheme), its range,
 * and whether it may change while the core runs. Its default is not in the table: it is
 * the field's value in omb_config_default(), the compiled value of core/gains_generated.h.
 * Every value travels and is stored as an int16 (the widest field).
 *
 * EEPROM block (at APP_PARAM_EEPROM_ADDR, written only by app_param_save):
 *   'O' 'P' | version | count | count x int16 value (LE) | CRC-16 (LE)
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection; Python's
 * binascii.crc_hqx(data, 0xFFFF)) over every byte before it. A block that is blank, of
 * another version or count, fails its CRC or holds a value outside its range is not used:
 * the board boots on the compiled defaults and says why (enum app_param_load, in the
 * PARAM_COUNT reply and the telemetry flag APP_FLAG_PARAM_DEFAULTS of app.h).
 *
 * Replies to the PARAM_* commands come on the telemetry port between telemetry frames, in
 * the commands' frame with its own second sync byte:
 *   A5 5C | LEN | CMD | result | data (LEN - 2 bytes) | CK_A CK_B    (Fletcher, as commands)
 *   PARAM_COUNT  result, count, load status (enum app_param_load)
 *   PARAM_GET,   result, index, value, min, max, default (int16 LE each), type, frac, flags,
 *   PARAM_SET    name (the rest of the frame, no NUL); SET answers with the value in force
 *   PARAM_SAVE   result, bytes the EEPROM programmed (u8; unchanged bytes are not written)
 *   PARAM_RESET  result
 */
#ifndef OMBURO_APP_PARAMS_H
#define OMBURO_APP_PARAMS_H

#include <stdint.h>

#include "core/controller.h"

// @cffi-begin
enum {
    APP_PARAM_COUNT = 32,
    APP_PARAM_NAME_MAX = 15,      /* characters of a name (no NUL on the wire) */
    APP_PARAM_VERSION = 1,        /* the table's version: change it with the table's order,
                                     names or types (tests/firmware/test_params.py) */
    APP_PARAM_EEPROM_ADDR = 0,
    APP_PARAM_BLOCK_BYTES = 70,   /* 4 header bytes, 2 per value, 2 CRC (params.c checks) */
    APP_REPLY_SYNC2 = 0x5C,       /* replies: A5 5C (commands A5 5B, telemetry A5 5A) */
    APP_REPLY_MAX = 34            /* a GET reply's frame with the longest name (params.c) */
};

enum app_param_type { APP_PARAM_I16 = 0, APP_PARAM_U8 = 1, APP_PARAM_I8 = 2 };

enum app_param_flags {
    APP_PARAM_SAFE_ARMED = 0x01, /* may change while the core runs */
    APP_PARAM_NONZERO = 0x02     /* 0 is refused (a direction: -1 or +1) */
};

/* Why a command was refused (the reply's result byte). */
enum app_param_result {
    APP_PARAM_OK = 0,
    APP_PARAM_ERR_INDEX = 1, /* no parameter with that index */
    APP_PARAM_ERR_RANGE = 2, /* value outside [min, max] (or 0 for a nonzero one) */
    APP_PARAM_ERR_ARMED = 3, /* the core runs and the parameter (or command) is not safe then */
    APP_PARAM_ERR_BUSY = 4   /* a set waits for the next control period: send it again after */
};

/* What boot found in the EEPROM (app_t.param_load). */
enum app_param_load {
    APP_PARAM_LOADED = 0,   /* the block's values are in force */
    APP_PARAM_BLANK = 1,    /* erased EEPROM (0xFF): compiled defaults */
    APP_PARAM_BAD_CRC = 2,  /* the CRC or the magic is wrong: compiled defaults */
    APP_PARAM_OLD = 3,      /* another table version or count: compiled defaults */
    APP_PARAM_BAD_VALUE = 4 /* a value outside its range: compiled defaults */
};

/* One parameter's description (app_param_def copies it out of the table). */
typedef struct {
    char name[APP_PARAM_NAME_MAX + 1]; /* NUL-terminated */
    uint8_t offset;  /* offsetof(omb_config_t, field) */
    uint8_t type;    /* enum app_param_type */
    uint8_t frac;    /* fraction bits: value = word / 2^frac in the field's unit */
    uint8_t flags;   /* enum app_param_flags */
    int16_t min;
    int16_t max;
} app_param_def_t;

/* The description of parameter i (0 .. APP_PARAM_COUNT - 1); 1, or 0 for no such index. */
uint8_t app_param_def(uint8_t i, app_param_def_t *out);
/* Parameter i's value in cfg (as int16). */
int16_t app_param_read(const omb_config_t *cfg, uint8_t i);
/* Parameter i's compiled default (omb_config_default's value). */
int16_t app_param_default(uint8_t i);
/* APP_PARAM_OK, or why value cannot be parameter i (index, range); `armed` adds the check
 * of APP_PARAM_SAFE_ARMED. Writes it into cfg only when OK. */
uint8_t app_param_write(omb_config_t *cfg, uint8_t i, int16_t value, uint8_t armed);
/* Boot: the EEPROM block into cfg when it is good (enum app_param_load says); cfg is left
 * as it was (the defaults) otherwise. */
uint8_t app_param_load(omb_config_t *cfg);
/* The block of cfg into the EEPROM (hal_eeprom_update: only changed bytes are programmed);
 * returns the bytes programmed. Blocks about 3.4 ms per byte programmed on the AVR. */
uint8_t app_param_save(const omb_config_t *cfg);
/* CRC-16/CCITT-FALSE update of crc with one byte. */
uint16_t app_param_crc(uint16_t crc, uint8_t byte);
// @cffi-end

#endif
