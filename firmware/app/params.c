/* Parameters on the board (params.h): the table, range checks, the EEPROM block. */
#include "app/params.h"

#include <stddef.h>
#include <string.h>

#include "board/hal.h"
#include "core/fixed.h"
#include "core/gains_generated.h"
#include "static_assert.h"

/* The table's entries are app_param_def_t (params.h), in flash on the AVR (OMB_TABLE_ATTR,
 * fixed.h): app_param_def copies one out. */
#define OFF(field) ((uint8_t)offsetof(omb_config_t, field))
#define GAIN_OFF(row, col) ((uint8_t)(OFF(gain) + 2u * (8u * (row) + (col))))
#define SAFE APP_PARAM_SAFE_ARMED

/* Ranges (docs/parameters.md says why each):
 * - gains [-K | H] and the PI's kp, ki: any int16 but -32768 (whose magnitude int16 does not
 *   hold); the run-time step saturates every product and sum (controller.c, law_row).
 * - but the law's off-block gains are 0 only: row 1 (pitch, u1) per theta2, dtheta2, dphi2,
 *   psidot_ref2 and row 2 (roll, u2) per the axis-1 columns. The linearized plant decouples
 *   into its pitch and its roll subsystem (docs/parameters.md), so the design never gives
 *   such a gain, and the decoupled rows are the ones whose step fits its cycle budget.
 * - corr_max: 0 .. pi/2 in Q2.13 (12868), the PI's correction is an angle of the body.
 * - vel_max: 0 .. 2 m/s (8192 in Q3.12); acc_step: 0 .. vel_max's limit per period.
 * - torque_limit: 0 .. OMB_TORQUE_LIMIT, the value the app writes to the servos' Torque
 *   Limit (34) at boot, so the servo never clips below what the core believes it commands.
 * - fall_limit: 0 .. pi/2 (Q2.13).
 * - stale limits: 0 .. 125 periods (1 s); the sensors' ages saturate at 255.
 * - motor_dir: -1 or +1; speed_from_servo: 0 or 1.
 * Safe while armed: the gains and the limits that only bound the law's outputs; not: the
 * supervisor's limits, the directions and the speed source (the law's meaning changes). */
#define GAIN_MAX 32767
#define ANGLE_90 12868 /* pi/2 in Q2.13 */
#define VEL_2MPS OMB_VEL_BOUND /* 2 m/s in Q3.12: the core's bounded step holds to it */
/* row r's own columns are r, r + 2, r + 4, r + 6 (col & 1 == r); the others' range is {0} */
#define GAIN_LIM(row, col) (((col) & 1) == (row) ? GAIN_MAX : 0)
#define GAIN(name, row, col)                                                                   \
    {name, GAIN_OFF(row, col), APP_PARAM_I16, OMB_GAIN_FRAC, SAFE, -GAIN_LIM(row, col),        \
     GAIN_LIM(row, col)}

static const app_param_def_t k_params[APP_PARAM_COUNT] OMB_TABLE_ATTR = {
    GAIN("K1_TH1", 0, 0), GAIN("K1_TH2", 0, 1), GAIN("K1_DTH1", 0, 2), GAIN("K1_DTH2", 0, 3),
    GAIN("K1_DPHI1", 0, 4), GAIN("K1_DPHI2", 0, 5), GAIN("H1_PSI1", 0, 6), GAIN("H1_PSI2", 0, 7),
    GAIN("K2_TH1", 1, 0), GAIN("K2_TH2", 1, 1), GAIN("K2_DTH1", 1, 2), GAIN("K2_DTH2", 1, 3),
    GAIN("K2_DPHI1", 1, 4), GAIN("K2_DPHI2", 1, 5), GAIN("H2_PSI1", 1, 6), GAIN("H2_PSI2", 1, 7),
    {"PI_KP1", OFF(pi_kp), APP_PARAM_I16, OMB_PI_P_FRAC, SAFE, -GAIN_MAX, GAIN_MAX},
    {"PI_KP2", OFF(pi_kp) + 2u, APP_PARAM_I16, OMB_PI_P_FRAC, SAFE, -GAIN_MAX, GAIN_MAX},
    {"PI_KI1", OFF(pi_ki), APP_PARAM_I16, OMB_PI_I_FRAC, SAFE, -GAIN_MAX, GAIN_MAX},
    {"PI_KI2", OFF(pi_ki) + 2u, APP_PARAM_I16, OMB_PI_I_FRAC, SAFE, -GAIN_MAX, GAIN_MAX},
    {"CORR_MAX", OFF(corr_max), APP_PARAM_I16, OMB_ANGLE_FRAC, SAFE, 0, ANGLE_90},
    {"VEL_MAX1", OFF(vel_max), APP_PARAM_I16, OMB_VEL_FRAC, SAFE, 0, VEL_2MPS},
    {"VEL_MAX2", OFF(vel_max) + 2u, APP_PARAM_I16, OMB_VEL_FRAC, SAFE, 0, VEL_2MPS},
    {"ACC_STEP1", OFF(acc_step), APP_PARAM_I16, OMB_VEL_FRAC, SAFE, 0, VEL_2MPS},
    {"ACC_STEP2", OFF(acc_step) + 2u, APP_PARAM_I16, OMB_VEL_FRAC, SAFE, 0, VEL_2MPS},
    {"TORQUE_LIMIT", OFF(torque_limit), APP_PARAM_I16, 0, SAFE, 0, OMB_TORQUE_LIMIT},
    {"FALL_LIMIT", OFF(fall_limit), APP_PARAM_I16, OMB_ANGLE_FRAC, 0, 0, ANGLE_90},
    {"IMU_STALE", OFF(imu_stale_limit), APP_PARAM_U8, 0, 0, 0, 125},
    {"ENC_STALE", OFF(enc_stale_limit), APP_PARAM_U8, 0, 0, 0, 125},
    {"MOTOR_DIR1", OFF(motor_dir), APP_PARAM_I8, 0, APP_PARAM_NONZERO, -1, 1},
    {"MOTOR_DIR2", OFF(motor_dir) + 1u, APP_PARAM_I8, 0, APP_PARAM_NONZERO, -1, 1},
    {"SPEED_SERVO", OFF(speed_from_servo), APP_PARAM_U8, 0, 0, 0, 1},
};

OMB_STATIC_ASSERT(APP_PARAM_BLOCK_BYTES == 4 + 2 * APP_PARAM_COUNT + 2, param_block_bytes);
/* a GET reply: sync 2, LEN, CMD, result, index, 4 int16, type, frac, flags, name, CK 2 */
OMB_STATIC_ASSERT(APP_REPLY_MAX == 2 + 1 + 1 + 1 + 1 + 8 + 3 + APP_PARAM_NAME_MAX + 2,
                  param_reply_max);
OMB_STATIC_ASSERT(sizeof(omb_config_t) <= 255, param_offsets_fit_a_byte);

enum { MAGIC0 = 'O', MAGIC1 = 'P', HEADER = 4 };

uint8_t app_param_def(uint8_t i, app_param_def_t *out)
{
    if (i >= APP_PARAM_COUNT) return 0;
#if defined(__AVR__)
    memcpy_P(out, &k_params[i], sizeof(*out));
#else
    *out = k_params[i];
#endif
    return 1;
}

/* A field's value from its bytes (type: enum app_param_type), through memcpy (no cast of
 * the struct's bytes to a type). */
static int16_t word_at(const uint8_t *p, uint8_t type)
{
    if (type == APP_PARAM_I16) {
        int16_t v;
        memcpy(&v, p, sizeof(v));
        return v;
    }
    if (type == APP_PARAM_I8) {
        int8_t v;
        memcpy(&v, p, sizeof(v));
        return v;
    }
    return *p;
}

static int16_t field_get(const omb_config_t *cfg, const app_param_def_t *d)
{
    return word_at((const uint8_t *)cfg + d->offset, d->type);
}

static void field_set(omb_config_t *cfg, const app_param_def_t *d, int16_t value)
{
    uint8_t *p = (uint8_t *)cfg + d->offset;
    if (d->type == APP_PARAM_I16) {
        memcpy(p, &value, sizeof(value));
    } else if (d->type == APP_PARAM_I8) {
        int8_t v = (int8_t)value; /* in range: -128..127 by the table's min and max */
        memcpy(p, &v, sizeof(v));
    } else {
        *p = (uint8_t)value;
    }
}

int16_t app_param_read(const omb_config_t *cfg, uint8_t i)
{
    app_param_def_t d;
    return app_param_def(i, &d) ? field_get(cfg, &d) : 0;
}

int16_t app_param_default(uint8_t i)
{
    uint8_t w[2] = {0, 0}; /* the field's bytes alone: no copy of the defaults on the stack */
    app_param_def_t d;
    if (!app_param_def(i, &d)) return 0;
    omb_config_default_bytes(d.offset, d.type == APP_PARAM_I16 ? 2u : 1u, w);
    return word_at(w, d.type);
}

static uint8_t check(const app_param_def_t *d, int16_t value, uint8_t armed)
{
    if (value < d->min || value > d->max) return APP_PARAM_ERR_RANGE;
    if ((d->flags & APP_PARAM_NONZERO) != 0u && value == 0) return APP_PARAM_ERR_RANGE;
    if (armed && (d->flags & APP_PARAM_SAFE_ARMED) == 0u) return APP_PARAM_ERR_ARMED;
    return APP_PARAM_OK;
}

uint8_t app_param_write(omb_config_t *cfg, uint8_t i, int16_t value, uint8_t armed)
{
    app_param_def_t d;
    uint8_t r;
    if (!app_param_def(i, &d)) return APP_PARAM_ERR_INDEX;
    r = check(&d, value, armed);
    if (r == APP_PARAM_OK) field_set(cfg, &d, value);
    return r;
}

uint16_t app_param_crc(uint16_t crc, uint8_t byte)
{
    uint8_t k;
    crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)byte << 8));
    for (k = 0; k < 8u; k++) {
        crc = (crc & 0x8000u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

static uint16_t crc_bytes(uint16_t crc, const uint8_t *b, uint8_t n)
{
    uint8_t k;
    for (k = 0; k < n; k++) crc = app_param_crc(crc, b[k]);
    return crc;
}

uint8_t app_param_load(omb_config_t *cfg)
{
    omb_config_t got = *cfg;
    uint8_t head[HEADER];
    uint8_t w[2];
    uint16_t crc;
    uint8_t i;
    uint8_t range_ok = 1;
    hal_eeprom_read(APP_PARAM_EEPROM_ADDR, head, HEADER);
    if (head[0] == 0xFFu && head[1] == 0xFFu && head[2] == 0xFFu && head[3] == 0xFFu)
        return APP_PARAM_BLANK;
    if (head[0] != (uint8_t)MAGIC0 || head[1] != (uint8_t)MAGIC1) return APP_PARAM_BAD_CRC;
    if (head[2] != (uint8_t)APP_PARAM_VERSION || head[3] != (uint8_t)APP_PARAM_COUNT)
        return APP_PARAM_OLD;
    crc = crc_bytes(0xFFFFu, head, HEADER);
    for (i = 0; i < (uint8_t)APP_PARAM_COUNT; i++) {
        uint16_t u;
        int16_t v;
        hal_eeprom_read((uint16_t)(APP_PARAM_EEPROM_ADDR + HEADER + 2u * i), w, 2);
        crc = crc_bytes(crc, w, 2);
        u = (uint16_t)(w[0] | (uint16_t)((uint16_t)w[1] << 8));
        v = u < 0x8000u ? (int16_t)u : (int16_t)(-(int16_t)(0xFFFFu - u) - 1);
        if (app_param_write(&got, i, v, 0) != APP_PARAM_OK) range_ok = 0;
    }
    hal_eeprom_read((uint16_t)(APP_PARAM_EEPROM_ADDR + HEADER + 2u * APP_PARAM_COUNT), w, 2);
    if (crc != (uint16_t)(w[0] | (uint16_t)((uint16_t)w[1] << 8))) return APP_PARAM_BAD_CRC;
    if (!range_ok) return APP_PARAM_BAD_VALUE;
    *cfg = got;
    return APP_PARAM_LOADED;
}

uint8_t app_param_save(const omb_config_t *cfg)
{
    uint8_t head[HEADER];
    uint8_t w[2];
    uint16_t crc;
    uint8_t i;
    uint8_t n;
    head[0] = (uint8_t)MAGIC0; /* assigned, not initialised: no copy of it in the AVR's RAM */
    head[1] = (uint8_t)MAGIC1;
    head[2] = (uint8_t)APP_PARAM_VERSION;
    head[3] = (uint8_t)APP_PARAM_COUNT;
    crc = crc_bytes(0xFFFFu, head, HEADER);
    n = hal_eeprom_update(APP_PARAM_EEPROM_ADDR, head, HEADER);
    for (i = 0; i < (uint8_t)APP_PARAM_COUNT; i++) {
        uint16_t u = (uint16_t)app_param_read(cfg, i);
        w[0] = (uint8_t)(u & 0xFFu);
        w[1] = (uint8_t)(u >> 8);
        crc = crc_bytes(crc, w, 2);
        n = (uint8_t)(n + hal_eeprom_update((uint16_t)(APP_PARAM_EEPROM_ADDR + HEADER + 2u * i),
                                            w, 2));
    }
    w[0] = (uint8_t)(crc & 0xFFu);
    w[1] = (uint8_t)(crc >> 8);
    n = (uint8_t)(n + hal_eeprom_update((uint16_t)(APP_PARAM_EEPROM_ADDR + HEADER +
                                                   2u * APP_PARAM_COUNT), w, 2));
    return n;
}
