/* OmBURo controller core: see controller.h for the law, fixed.h for the number formats. */
#include "core/controller.h"

#include <stddef.h>
#include <string.h>

#include "core/fixed.h"
#include "core/gains_generated.h"
#include "options.h"
#include "protocol/signmag.h"
#include "static_assert.h"

/* controller.h: cfg comes after the state the step reads (cfg_const is the state's last). */
OMB_STATIC_ASSERT(offsetof(omb_core_t, cfg) > offsetof(omb_core_t, cfg_const), core_cfg_last);
#ifdef __AVR__
/* controller.h: the per-period state from mode to jump_dir lies within the AVR's 63-byte
 * ldd reach of the core pointer (59 bytes in this build). */
OMB_STATIC_ASSERT(offsetof(omb_core_t, jump_dir) + sizeof(((omb_core_t *)0)->jump_dir) <= 64,
                  core_state_to_held_within_ldd_reach);
#endif

/* Half a revolution of the 12-bit position register: a step of more than this between two
 * readings is taken as a wrap (the motor turns < 0.6 rev per 8 ms even at 78 rpm x 4). */
#define OMB_ENC_COUNTS 4096
#define OMB_ENC_HALF 2048

/* Largest position error kept, per axis: the PI input must fit int16 after its shift. At
 * most 2^22, so that adding a period's advance (< 2^23) cannot overflow int32. */
#if OMB_PI_ESHIFT_X > 7 || OMB_PI_ESHIFT_Y > 7
#error "OMB_PI_ESHIFT_X/Y above 7: position_pi's unsaturated sums assume |pos_err| <= 2^22"
#endif
#define OMB_POS_ERR_MAX_X ((int32_t)INT16_MAX * ((int32_t)1 << OMB_PI_ESHIFT_X))
#define OMB_POS_ERR_MAX_Y ((int32_t)INT16_MAX * ((int32_t)1 << OMB_PI_ESHIFT_Y))

/* The position error's update in avr-gcc's 24-bit integer (__int24) where every value it
 * forms stays below 2^23: |pos_err| <= OMB_POS_ERR_MAX, the reference advance at most
 * 2^15 OMB_REFINC_MUL / 2^OMB_REFINC_SHIFT + 1, the measured one at most 4096 OMB_N_Q8 (phi2:
 * |delta1 + delta2| <= 4096) or 2048 x 256 (phi1). Each add and compare is then three bytes,
 * not four; the stored field stays int32 (the value is the same). Elsewhere int32. */
/* (in the preprocessor's arithmetic: no casts) */
#define OMB_PI_ESHIFT_MAX (OMB_PI_ESHIFT_X > OMB_PI_ESHIFT_Y ? OMB_PI_ESHIFT_X : OMB_PI_ESHIFT_Y)
#define OMB_POS_ERR_MAX_PP (32767L << OMB_PI_ESHIFT_MAX)
#define OMB_REF_ADV_MAX_PP ((32768L * OMB_REFINC_MUL >> OMB_REFINC_SHIFT) + 1)
#define OMB_MEAS_ADV_MAX_PP (4096L * OMB_N_Q8 > 2048L * 256 ? 4096L * OMB_N_Q8 : 2048L * 256)
#if defined(__AVR__) && defined(__INT24_MAX__) &&                                          \
    OMB_POS_ERR_MAX_PP + OMB_REF_ADV_MAX_PP + OMB_MEAS_ADV_MAX_PP <= __INT24_MAX__
typedef __int24 omb_pos_t;
#else
typedef int32_t omb_pos_t;
#endif

OMB_INLINE int32_t omb_clamp_pos(omb_pos_t v, int32_t max)
{
    return v < (omb_pos_t)-max ? -max : (v > (omb_pos_t)max ? max : (int32_t)v);
}

/* The compiled-in configuration (gains_generated.h), one initializer for its two uses: the
 * defaults omb_core_init stores, and the constants the specialised step is compiled with
 * (k_cfg_const: only read at constant offsets inside omb_core_step, which the compiler
 * folds, so on the AVR it takes no RAM; the defaults are copied from flash there). */
#define OMB_CONFIG_INIT                                                                        \
    {                                                                                          \
        .gain = OMB_GAIN_INIT, .pi_kp = OMB_PI_KP_INIT, .pi_ki = OMB_PI_KI_INIT,               \
        .corr_max = OMB_CORR_MAX, .vel_max = OMB_VEL_MAX_INIT, .acc_step = OMB_ACC_STEP_INIT,  \
        .torque_limit = OMB_TORQUE_LIMIT, .fall_limit = OMB_FALL_LIMIT,                        \
        .imu_stale_limit = OMB_IMU_STALE_LIMIT, .enc_stale_limit = OMB_ENC_STALE_LIMIT,        \
        .motor_dir = OMB_MOTOR_DIR_INIT, .speed_from_servo = OMB_SPEED_FROM_SERVO              \
    }
static const omb_config_t k_cfg_const = OMB_CONFIG_INIT;
#if defined(__AVR__)
static const omb_config_t k_cfg_flash PROGMEM = OMB_CONFIG_INIT;
#endif

void omb_config_default(omb_config_t *cfg)
{
#if defined(__AVR__)
    memcpy_P(cfg, &k_cfg_flash, sizeof(*cfg));
#else
    *cfg = k_cfg_const;
#endif
}

void omb_config_default_bytes(uint8_t offset, uint8_t n, void *dst)
{
    if ((uint16_t)offset + n > sizeof(omb_config_t)) {
        return;
    }
#if defined(__AVR__)
    memcpy_P(dst, (const uint8_t *)&k_cfg_flash + offset, n);
#else
    memcpy(dst, (const uint8_t *)&k_cfg_const + offset, n);
#endif
}

/* Field by field (the struct may have padding): 1 when a and b have the same gains (the
 * law's [-K | H], the PI's kp and ki). */
static uint8_t gains_equal(const omb_config_t *a, const omb_config_t *b)
{
    uint8_t i;
    uint8_t j;
    for (i = 0; i < 2; i++) {
        for (j = 0; j < 8; j++) {
            if (a->gain[i][j] != b->gain[i][j]) {
                return 0;
            }
        }
        if (a->pi_kp[i] != b->pi_kp[i] || a->pi_ki[i] != b->pi_ki[i]) {
            return 0;
        }
    }
    return 1;
}

/* ... and the same everything else: limits, directions, speed source. */
static uint8_t limits_equal(const omb_config_t *a, const omb_config_t *b)
{
    uint8_t i;
    for (i = 0; i < 2; i++) {
        if (a->vel_max[i] != b->vel_max[i] || a->acc_step[i] != b->acc_step[i] ||
            a->motor_dir[i] != b->motor_dir[i]) {
            return 0;
        }
    }
    return (uint8_t)(a->corr_max == b->corr_max && a->torque_limit == b->torque_limit &&
                     a->fall_limit == b->fall_limit &&
                     a->imu_stale_limit == b->imu_stale_limit &&
                     a->enc_stale_limit == b->enc_stale_limit &&
                     a->speed_from_servo == b->speed_from_servo);
}

/* How row r of the law is summed (enum omb_law_form, law_row): when its gains' magnitudes
 * sum below 2^16, every partial sum is below 2^15 x 2^16 = 2^31 (|v_j| <= 2^15), so the
 * saturating sum never saturates and is the plain sum; when besides the other axis's columns
 * (row r reads r, r + 2, r + 4, r + 6: theta, dtheta, dphi, psidot_ref of axis r) are all
 * zero, as the design makes them, four products are the whole sum. */
static uint8_t law_form_of(const omb_config_t *cfg, uint8_t r)
{
    uint32_t sum = 0;
    uint8_t own = 1;
    uint8_t j;
    for (j = 0; j < 8; j++) {
        int16_t g = cfg->gain[r][j];
        if ((j & 1u) != r && g != 0) {
            own = 0;
        }
        sum += omb_abs16(g);
    }
    if (sum >= UINT32_C(65536)) {
        return OMB_LAW_SATURATING;
    }
    return own ? OMB_LAW_OWN_AXIS : OMB_LAW_PLAIN;
}

/* The constant step's invariant on the velocities (vel_ref_bound): within the defaults'
 * |vel_max| on both axes; the parameters' step's: within OMB_VEL_BOUND (bound 0). */
static uint8_t velocities_within(const omb_core_t *c, const omb_config_t *d, uint16_t bound)
{
    uint8_t i;
    for (i = 0; i < 2; i++) {
        uint16_t m = d ? omb_abs16(d->vel_max[i]) : bound;
        if (omb_abs16(c->vel_cmd[i]) > m || omb_abs16(c->vel_ref[i]) > m) {
            return 0;
        }
    }
    return 1;
}

/* The bounded step's condition on the configuration (vel_ref_bound, angle_error): every
 * velocity and angle limit a parameter can set (vel_max 0 .. OMB_VEL_BOUND, acc_step >= 0,
 * fall_limit and corr_max 0 .. pi/2: params.c) */
static uint8_t limits_bounded(const omb_config_t *cfg)
{
    uint8_t i;
    for (i = 0; i < 2; i++) {
        if (cfg->vel_max[i] < 0 || cfg->vel_max[i] > OMB_VEL_BOUND || cfg->acc_step[i] < 0) {
            return 0;
        }
    }
    /* and the angles (angle_error): every angle a parameter can set is within pi/2 */
    return (uint8_t)(cfg->fall_limit >= 0 && cfg->fall_limit < 16384 && cfg->corr_max >= 0 &&
                     cfg->corr_max < 16384);
}

/* 1 when every gain of a row on the other axis's columns is 0 (row r reads its own axis at
 * r, r + 2, r + 4, r + 6): the decoupled law the parameters can set (firmware/app/params.c) */
static uint8_t rows_own_axis(const omb_config_t *cfg)
{
    uint8_t r;
    uint8_t j;
    for (r = 0; r < 2; r++) {
        for (j = 0; j < 8; j++) {
            if ((j & 1u) != r && cfg->gain[r][j] != 0) {
                return 0;
            }
        }
    }
    return 1;
}

static void derive(omb_core_t *c); /* the derived fields of c->cfg (below, with the torques) */
#ifndef OMB_FLOAT_LAW
/* the bounded step's copy of omb_core_t.bounded_copy (below, with the copies) */
static void (*bounded_fn(uint8_t copy))(omb_core_t *, const omb_sensors_t *, omb_output_t *);
#endif

void omb_core_configure(omb_core_t *c, const omb_config_t *cfg)
{
    omb_config_t d;
    uint8_t i;
    omb_config_default(&d);
    c->cfg = *cfg;
    /* a command beyond a velocity limit lowered now is clamped to it, as omb_core_set_velocity
     * would (the trapezoid then brings vel_ref down to it); a negative limit, which no
     * parameter can set, leaves the command as it was */
    for (i = 0; i < 2; i++) {
        int16_t m = c->cfg.vel_max[i];
        int16_t v = c->vel_cmd[i];
        if (m >= 0 && (v > m || v < -m)) {
            c->vel_cmd[i] = v > m ? m : (int16_t)-m;
            c->vel_settled = (uint8_t)(c->vel_settled & ~(1u << i));
        }
    }
    derive(c);
    /* the defaults, and a state the constant step's bounds hold for (they do after every
     * restart; a state left beyond them by another configuration keeps the run-time step
     * until the next omb_core_configure); the same for the parameters' step */
    {
        uint8_t limits = (uint8_t)(limits_equal(cfg, &d) && velocities_within(c, &d, 0));
        c->cfg_const = (uint8_t)(limits && gains_equal(cfg, &d));
        c->cfg_gains = (uint8_t)(limits && !c->cfg_const && c->law_form[0] == OMB_LAW_OWN_AXIS &&
                                 c->law_form[1] == OMB_LAW_OWN_AXIS);
        c->cfg_bounded = (uint8_t)(!c->cfg_const && !c->cfg_gains && limits_bounded(&c->cfg) &&
                                   rows_own_axis(&c->cfg) &&
                                   velocities_within(c, 0, OMB_VEL_BOUND));
    }
#ifndef OMB_FLOAT_LAW
    c->bounded_step = (void (*)(void))bounded_fn(c->bounded_copy);
#endif
}

void omb_core_init(omb_core_t *c)
{
    memset(c, 0, sizeof(*c));
    omb_config_default(&c->cfg);
    omb_core_reset(c);
    omb_core_configure(c, &c->cfg); /* the constant step, and the derived fields */
}

static void restart_loops(omb_core_t *c)
{
    uint8_t i;
    for (i = 0; i < 2; i++) {
        c->pos_err[i] = 0;
        c->pi_iterm[i] = 0;
        c->theta_corr[i] = 0;
        c->vel_cmd[i] = 0;
        c->vel_ref[i] = 0;
        c->psidot_ref[i] = 0;
        c->ref_adv[i] = 0;
        c->enc_delta[i] = 0;
        c->w[i] = 0;
    }
    c->held = 0;
    c->jump_dir = 0;
    /* vel_ref == vel_cmd == 0, and psidot_ref and ref_adv are the zero they are formed
     * from: settled (the trapezoid and the products would give these zeros again) */
    c->vel_settled = 3u;
    c->enc_valid = 0; /* the next reading becomes the new baseline */
#if OMB_SPEED_OBSERVER
    omb_est_reset(&c->est);
#endif
    c->imu_age = 0;
    c->enc_age = 0;
}

void omb_core_reset(omb_core_t *c)
{
    /* the state is everything before the flags; they, the derived fields and cfg stay */
    memset(c, 0, offsetof(omb_core_t, cfg_const));
    restart_loops(c);
    c->mode = OMB_MODE_DISARMED;
    c->fault = OMB_FAULT_NONE;
}

void omb_core_arm(omb_core_t *c)
{
    int32_t keep[2];
    keep[0] = c->enc_count[0];
    keep[1] = c->enc_count[1];
    restart_loops(c);
    c->enc_count[0] = keep[0];
    c->enc_count[1] = keep[1];
    c->fault = OMB_FAULT_NONE;
    c->mode = OMB_MODE_RUNNING;
}

void omb_core_disarm(omb_core_t *c)
{
    c->mode = OMB_MODE_DISARMED;
}

void omb_core_set_velocity(omb_core_t *c, int16_t vx, int16_t vy)
{
    int16_t x = omb_clamp16(vx, (int16_t)-c->cfg.vel_max[0], c->cfg.vel_max[0]);
    int16_t y = omb_clamp16(vy, (int16_t)-c->cfg.vel_max[1], c->cfg.vel_max[1]);
    uint8_t settled = c->vel_settled;
    /* the next trapezoid looks again at an axis whose command changed; a command sent
     * again unchanged (a PC streaming its reference) leaves a settled axis settled */
    if (x != c->vel_cmd[0]) {
        settled = (uint8_t)(settled & ~1u);
    }
    if (y != c->vel_cmd[1]) {
        settled = (uint8_t)(settled & ~2u);
    }
    c->vel_cmd[0] = x;
    c->vel_cmd[1] = y;
    c->vel_settled = settled;
}

/* The step uses these inlined; the exported functions below are the same code. The
 * sign-magnitude word has its one codec in protocol/signmag.h. */
OMB_INLINE int16_t signmag_to_int(uint16_t word)
{
    return dxl_sm_decode(word);
}

OMB_INLINE uint16_t goal_torque_word(int32_t units, int16_t limit)
{
    return dxl_sm_encode(units, limit);
}

/* The same for a 16-bit value already within +-lim, 0 <= lim <= 1023 (the step's case). */
OMB_INLINE uint16_t goal_torque_word16(int16_t units)
{
    return dxl_sm_encode_in_range(units);
}

int16_t omb_signmag_to_int(uint16_t word)
{
    return signmag_to_int(word);
}

uint16_t omb_goal_torque_word(int32_t units, int16_t limit)
{
    return goal_torque_word(units, limit);
}

/* The sign convention: servo counts/speed/torque (CCW positive) <-> beta. */
/* (|v| <= 4095 at every use: counts moved, speed and torque magnitudes of 10-12 bits) */
OMB_INLINE int16_t omb_servo_to_beta(int16_t v, int8_t dir)
{
    return dir < 0 ? (int16_t)-v : v;
}

OMB_INLINE int16_t omb_beta_to_servo(int16_t v, int8_t dir)
{
    return dir < 0 ? (int16_t)-v : v;
}

/* Which configuration a step runs with: the compiled-in defaults (gains_generated.h) as
 * constants, which the compiler folds into the step (omb_core_t.cfg_const); the stored
 * gains, each row of its own axis, with the rest as constants (cfg_gains: a gain tried on
 * the board); the one omb_core_configure stored, read at run time with what it derived from
 * it (law_form, torque_lim, tau_above, tau_below, pi_ilim, acc_neg), the velocities bounded
 * by OMB_VEL_BOUND (cfg_bounded: every other configuration the board's parameters can set,
 * firmware/app/params.h); or the same with no bound on the velocities (a configuration set
 * through omb_core_configure with a velocity limit beyond it or a negative one, or
 * acc_step < 0). */
enum { OMB_KIND_RUNTIME = 0, OMB_KIND_CONST = 1, OMB_KIND_GAINS = 2, OMB_KIND_BOUNDED = 3 };
/* The bounded step in eight copies, one per motor directions and speed source (flash is
 * plentiful, cycles are not): kind OMB_KIND_BOUNDED with these bits has them as constants,
 * the copy omb_core_configure chose (omb_core_t.bounded_copy, the same bits shifted down) */
#define OMB_KIND_DIR1_NEG 4u  /* motor_dir[0] < 0 */
#define OMB_KIND_DIR2_NEG 8u  /* motor_dir[1] < 0 */
#define OMB_KIND_SERVO 16u    /* speed_from_servo != 0 */
#define OMB_BOUNDED(kind) (((kind) & 3u) == OMB_KIND_BOUNDED)

/* motor_dir[i] and speed_from_servo as the step uses them: the bounded copies' constants
 * (-1 for a negative direction, else +1: omb_servo_to_beta tests the sign only) */
OMB_INLINE int8_t motor_dir_of(const omb_config_t *g, uint8_t kind, uint8_t i)
{
    if (OMB_BOUNDED(kind)) {
        return (int8_t)((kind & (OMB_KIND_DIR1_NEG << i)) ? -1 : 1);
    }
    return g->motor_dir[i];
}

OMB_INLINE uint8_t speed_from_servo_of(const omb_config_t *g, uint8_t kind)
{
    if (OMB_BOUNDED(kind)) {
        return (uint8_t)((kind & OMB_KIND_SERVO) != 0);
    }
    return g->speed_from_servo;
}
/* the kinds whose limits, directions and speed source are the compiled-in constants */
#define OMB_LIMITS_CONST(kind) ((kind) == OMB_KIND_CONST || (kind) == OMB_KIND_GAINS)

/* sum_j |g_j| of a row, for a constant row (folded by the compiler in the constant step;
 * written out, as -Os would keep a loop) */
OMB_INLINE uint32_t law_row_abs_sum(const int16_t g[8])
{
    return (uint32_t)omb_abs16(g[0]) + omb_abs16(g[1]) + omb_abs16(g[2]) + omb_abs16(g[3]) +
           omb_abs16(g[4]) + omb_abs16(g[5]) + omb_abs16(g[6]) + omb_abs16(g[7]);
}

/* One row of the law: round(sum_j g_j v_j / 2^OMB_GAIN_FRAC), saturated. Written out term
 * by term: with constant indices the AVR loads each operand at a fixed offset, and a zero
 * gain (the decoupled axes leave half of them zero) costs a compare (with constant gains:
 * nothing, the term is not there). With constant gains whose sum of magnitudes is below
 * 2^16, every partial sum is below 2^15 x 2^16 = 2^31 in magnitude (|v_j| <= 2^15), so the
 * saturating sum never saturates and is the plain sum: the same number, without the tests. */
#define OMB_LAW_TERM(j)                           \
    if (g[j] != 0) {                              \
        acc = omb_mac_sat(acc, g[j], v[j]);       \
    }
#define OMB_LAW_TERM_PLAIN(j)                     \
    if (g[j] != 0) {                              \
        acc += omb_mul16(g[j], v[j]);             \
    }
/* The bounded step's rows are of their own axis (rows_own_axis): one form for any gains,
 * its saturating terms omb_mac_sat_v's assembly where OMB_DOT8_ASM (docs/avr.md) */
OMB_INLINE int16_t law_row(const int16_t g[8], uint8_t kind, uint8_t form, const int16_t v[8],
                           uint8_t r)
{
    int32_t acc = 0;
    if (kind == OMB_KIND_CONST) {
        form = law_row_abs_sum(g) < UINT32_C(65536) ? OMB_LAW_PLAIN : OMB_LAW_SATURATING;
    } else if (kind == OMB_KIND_GAINS) {
        form = OMB_LAW_OWN_AXIS; /* cfg_gains: both rows */
    }
    if (OMB_BOUNDED(kind)) {
        /* cfg_bounded: the row's other-axis gains are 0 (rows_own_axis), its own four any
         * int16 but -32768 (firmware/app/params.c). The saturating chain over them is then
         * the first two products' plain sum (|g v| <= 32767 x 32768 = 2^30 - 2^15 each, two
         * below 2^31: no saturation possible) and two saturating terms; it is the plain sum
         * whenever that fits, so one form serves every gains the parameters can set. */
        acc = omb_mul16(g[r], v[r]) + omb_mul16(g[r + 2u], v[r + 2u]);
#if OMB_DOT8_ASM
        acc = omb_mac_sat_v(acc, g[r + 4u], v[r + 4u]);
        acc = omb_mac_sat_v(acc, g[r + 6u], v[r + 6u]);
#else
        acc = omb_mac_sat(acc, g[r + 4u], v[r + 4u]);
        acc = omb_mac_sat(acc, g[r + 6u], v[r + 6u]);
#endif
        return omb_shr_round_sat16(acc, OMB_GAIN_FRAC);
    }
    if (form == OMB_LAW_OWN_AXIS) {
        /* law_form_of: the axis's own four terms, plain sum */
        acc = omb_mul16(g[r], v[r]) + omb_mul16(g[r + 2u], v[r + 2u]) +
              omb_mul16(g[r + 4u], v[r + 4u]) + omb_mul16(g[r + 6u], v[r + 6u]);
    } else if (form == OMB_LAW_PLAIN) {
        OMB_LAW_TERM_PLAIN(0)
        OMB_LAW_TERM_PLAIN(1)
        OMB_LAW_TERM_PLAIN(2)
        OMB_LAW_TERM_PLAIN(3)
        OMB_LAW_TERM_PLAIN(4)
        OMB_LAW_TERM_PLAIN(5)
        OMB_LAW_TERM_PLAIN(6)
        OMB_LAW_TERM_PLAIN(7)
    } else {
        OMB_LAW_TERM(0)
        OMB_LAW_TERM(1)
        OMB_LAW_TERM(2)
        OMB_LAW_TERM(3)
        OMB_LAW_TERM(4)
        OMB_LAW_TERM(5)
        OMB_LAW_TERM(6)
        OMB_LAW_TERM(7)
    }
    return omb_shr_round_sat16(acc, OMB_GAIN_FRAC);
}
#undef OMB_LAW_TERM
#undef OMB_LAW_TERM_PLAIN

/* step 7: u = [-K | H] v, v = [theta - corr, dtheta, dphi, psidot_ref] */
OMB_INLINE void law_rows(const omb_config_t *cfg, uint8_t kind, const uint8_t form[2],
                         const int16_t v[8], int16_t u[2])
{
    u[0] = law_row(cfg->gain[0], kind, form[0], v, 0);
    u[1] = law_row(cfg->gain[1], kind, form[1], v, 1);
}

OMB_INLINE void law(const omb_config_t *cfg, const int16_t x[6], const int16_t theta_corr[2],
                    const int16_t psidot_ref[2], int16_t u[2])
{
    int16_t v[8];
    v[0] = omb_sub_sat16(x[0], theta_corr[0]);
    v[1] = omb_sub_sat16(x[1], theta_corr[1]);
    v[2] = x[2];
    v[3] = x[3];
    v[4] = x[4];
    v[5] = x[5];
    v[6] = psidot_ref[0];
    v[7] = psidot_ref[1];
    {
        static const uint8_t any[2] = {OMB_LAW_SATURATING, OMB_LAW_SATURATING};
        law_rows(cfg, OMB_KIND_RUNTIME, any, v, u); /* the saturating sum: any gains */
    }
}

void omb_law(const omb_config_t *cfg, const int16_t x[6], const int16_t theta_corr[2],
             const int16_t psidot_ref[2], int16_t u[2])
{
    law(cfg, x, theta_corr, psidot_ref, u);
}

/* The per-axis steps below are inline functions of a constant axis index i, called once per
 * axis: on the AVR that gives fixed field offsets instead of a loop's pointer arithmetic. */
/* The held-body check's thresholds (held_body, below, says why these) */
#define OMB_HELD_RATE 61    /* |dtheta| below 0.03 rad/s (Q4.11) on both axes */
#define OMB_RELEASE_RATE 102 /* |dtheta| above 0.05 rad/s (Q4.11) on either: released */
#define OMB_HELD_DW 77      /* a motor speed change above 0.3 rad/s in a period (Q7.8) */
#define OMB_HELD_PERIODS 3  /* 24 ms in a row */

/* Motor speed w (Q7.8 rad/s) of each present-speed word's low 11 bits (the bits
 * signmag_to_int reads: magnitude 0-9, bit 10 clockwise): round(units x OMB_SPEED_MUL /
 * 2^OMB_SPEED_SHIFT), the same number the product and omb_shr_round16_bounded give (entry
 * by entry: tests/c/core_tables.c). A mirrored mounting (motor_dir -1)
 * negates units, which is the same word with bit 10 flipped (magnitude 0: both 0). */
#define OMB_SPEED_UNITS(k) (((k) & 0x400) ? -((k) & 0x3FF) : ((k) & 0x3FF))
#define OMB_SPEED_ENTRY(k)                                                                    \
    OMB_CONST_ROUND_SAT16(OMB_SPEED_UNITS(k) * (long long)OMB_SPEED_MUL, OMB_SPEED_SHIFT),
static const int16_t k_speed_w[2048] OMB_TABLE_ATTR = {OMB_REP2048(OMB_SPEED_ENTRY, 0)};
#undef OMB_SPEED_ENTRY

/* Motor speed w (Q7.8 rad/s) of the encoder's difference d = -2048..2048 counts in a period
 * (d after the direction: motor_dir -1 turns -2048..2047 into -2047..2048), at entry d +
 * 2048: round(d x OMB_DIFF_MUL / 2^OMB_DIFF_SHIFT), the number the product and
 * omb_shr_round16_bounded give (entry by entry: tests/c/core_tables.c). 8 KB of flash for
 * the two products of a step that differences the positions (about 55 cycles: docs/avr.md). */
#define OMB_DIFF_ENTRY(k)                                                                     \
    OMB_CONST_ROUND_SAT16(((k) - 2048) * (long long)OMB_DIFF_MUL, OMB_DIFF_SHIFT),
static const int16_t k_diff_w[4097] OMB_TABLE_ATTR = {
    OMB_REP2048(OMB_DIFF_ENTRY, 0) OMB_REP2048(OMB_DIFF_ENTRY, 2048) OMB_DIFF_ENTRY(4096)};
#undef OMB_DIFF_ENTRY

OMB_INLINE void motor_speed_axis(omb_core_t *c, const omb_config_t *g, uint8_t kind,
                                 const omb_sensors_t *s, uint8_t enc_fresh, uint8_t i)
{
    if (speed_from_servo_of(g, kind)) {
        uint16_t k = (uint16_t)(s->enc_speed[i] & (DXL_SM_CW | DXL_SM_MAGNITUDE));
        if (motor_dir_of(g, kind, i) < 0) {
            k ^= DXL_SM_CW;
        }
        c->w[i] = OMB_TABLE_READ16(k_speed_w, k);
    } else if (enc_fresh) {
        c->w[i] = OMB_TABLE_READ16(k_diff_w, c->enc_delta[i] + 2048); /* |delta| <= 2048 */
    }
}

/* |v| < m (abs_below) and |v| > m (abs_above) for 0 < m < 2^14, as one unsigned compare of
 * v + m (two's complement: -m..m maps to 0..2m, everything else above it); the held check's
 * tests, a few cycles each against omb_abs16 and a compare. abs_above holds for m = 0 too
 * (v + 0 > 0 unsigned: v != 0), which the bounded step's fall limit may be. */
OMB_INLINE uint8_t abs_below(int16_t v, uint16_t m)
{
    return (uint8_t)((uint16_t)((uint16_t)v + (m - 1u)) <= (uint16_t)(2u * (m - 1u)));
}

OMB_INLINE uint8_t abs_above(int16_t v, uint16_t m)
{
    return (uint8_t)((uint16_t)((uint16_t)v + m) > (uint16_t)(2u * m));
}

/* held_body's jump, from the counts: a motor's advance over the period changed by more
 * than OMB_HELD_DW (0.3 rad/s in a period: 1.57 counts, so 2 counts or more) from the last
 * period's, in the same direction as the last period's change did. From the counts and
 * not from Present Speed: under a short servo filter (2 ms, of the 2..50 ms assumed:
 * docs/model.md) Present Speed moves by 0.3 rad/s in a period at rest, and the check took
 * a balancing robot for a held one and zeroed the PI's position error (docs/controller.md,
 * "A held start"). The quantisation cannot give two such changes in a row: the sum of two
 * successive changes is the true one plus e_k - e_(k-1) - e_(k-2) + e_(k-3) of the
 * positions' quantisation errors (each under half a count), under 2 counts, while two
 * changes of 2 or more of one sign sum to 4 or more. One change alone it can (a wheel
 * dithering across a count's edge: advances +1, -1). |d_new - d_old| <= 4096 fits int16.
 * jump_dir keeps each motor's last change: bit 2i up, bit 2i + 1 down. */
#define OMB_HELD_DADV ((OMB_HELD_DW * (1L << OMB_DIFF_SHIFT)) / OMB_DIFF_MUL)
OMB_INLINE uint8_t advance_dir(int16_t d_old, int16_t d_new, uint8_t i)
{
    int16_t dd = (int16_t)(d_new - d_old);
    if (dd > OMB_HELD_DADV) {
        return (uint8_t)(1u << (2u * i));
    }
    if (dd < -OMB_HELD_DADV) {
        return (uint8_t)(2u << (2u * i));
    }
    return 0;
}

/* Encoders (step 1): returns the motor's advance_dir bits (held_body) */
OMB_INLINE uint8_t unwrap_axis(omb_core_t *c, const omb_config_t *g, uint8_t kind,
                               const omb_sensors_t *s, uint8_t i)
{
    uint16_t raw = (uint16_t)(s->enc_pos[i] & (OMB_ENC_COUNTS - 1));
    int16_t d = 0; /* |raw - enc_raw| < 4096 */
    int16_t d_old = c->enc_delta[i];
    if (c->enc_valid) {
        /* the difference modulo 4096 in -2048..2047: its low 12 bits, sign-extended */
        d = (int16_t)((int16_t)((((uint16_t)raw - c->enc_raw[i]) & 0x0FFFu) ^ 0x0800u) - 0x0800);
        d = omb_servo_to_beta(d, motor_dir_of(g, kind, i));
    }
    c->enc_raw[i] = raw;
    c->enc_delta[i] = d;
    /* the bounded step: the add on the overflow flag (-5 to -9 cycles there; in the PI's
     * integral it cost +90 in the allocation of the whole step, and it is not taken there) */
    c->enc_count[i] = OMB_BOUNDED(kind) ? omb_add_sat32_v(c->enc_count[i], d)
                                        : omb_add_sat32_small(c->enc_count[i], d);
    return advance_dir(d_old, d, i);
}

/* Both encoders; returns held_body's jump (a motor's advance changed in the direction it
 * changed the last period) and keeps this period's directions */
OMB_INLINE uint8_t unwrap_encoders(omb_core_t *c, const omb_config_t *g, uint8_t kind,
                                   const omb_sensors_t *s)
{
    uint8_t dir = (uint8_t)(unwrap_axis(c, g, kind, s, 0) | unwrap_axis(c, g, kind, s, 1));
    uint8_t jumped = (uint8_t)(dir & c->jump_dir);
    c->jump_dir = dir;
    c->enc_valid = 1;
    return jumped;
}

OMB_INLINE void motor_speeds(omb_core_t *c, const omb_config_t *g, uint8_t kind,
                             const omb_sensors_t *s, uint8_t enc_fresh)
{
    motor_speed_axis(c, g, kind, s, enc_fresh, 0);
    motor_speed_axis(c, g, kind, s, enc_fresh, 1);
}

/* vel_ref += clamp(vel_cmd - vel_ref, -acc, acc), saturated; returns 1 when vel_ref then
 * equals vel_cmd. In the bounded step (|vel_ref|, |vel_cmd| <= OMB_VEL_BOUND, acc >= 0) with
 * acc_lim = min(acc, 2 OMB_VEL_BOUND) (derive): ref +- acc_lim fits int16, and where acc is
 * larger both forms reach cmd (|cmd - ref| <= 2 OMB_VEL_BOUND), so the plain sums give the
 * same numbers without the saturation (-4 cycles at worst: tests/bench/bench_avr_step.py).
 * For acc >= 0 (every design) this is done in 16 bits, exactly: up =
 * sat(ref + acc) is exact whenever cmd > ref + acc (then ref + acc < cmd <= INT16_MAX), so
 * cmd > up says the step is clamped and its result is up (not cmd); the same below with ref
 * - acc; otherwise the step reaches cmd. A negative acc (clamp bounds crossed) keeps the
 * 32-bit form and compares. */
OMB_INLINE uint8_t ramp_axis(omb_core_t *c, const omb_config_t *g, uint8_t kind, uint8_t i)
{
    int16_t cmd = c->vel_cmd[i];
    int16_t ref = c->vel_ref[i];
    int16_t acc = g->acc_step[i];
    if (acc >= 0 || OMB_BOUNDED(kind)) { /* cfg_bounded: acc_step >= 0 */
        int16_t up;
        int16_t dn;
        if (OMB_BOUNDED(kind)) {
            up = (int16_t)(ref + c->acc_lim[i]);
            dn = (int16_t)(ref - c->acc_lim[i]);
        } else {
            up = omb_add_sat16(ref, acc);
            dn = omb_sub_sat16(ref, acc);
        }
        if (cmd > up) {
            c->vel_ref[i] = up;
            return 0;
        }
        if (cmd < dn) {
            c->vel_ref[i] = dn;
            return 0;
        }
        c->vel_ref[i] = cmd;
        return 1;
    } else {
        int32_t d = (int32_t)cmd - (int32_t)ref;
        d = omb_clamp32(d, -(int32_t)acc, acc);
        ref = omb_sat16((int32_t)ref + d);
        c->vel_ref[i] = ref;
        return (uint8_t)(ref == cmd);
    }
}

/* Bit i set when vel_ref[i] may move in this step's trapezoid: it stays when it equals
 * vel_cmd and acc >= 0 (the clamp then gives cmd); a negative acc moves it even there.
 * vel_settled remembers the equality from the last trapezoid; vel_cmd changes only in
 * omb_core_set_velocity, which clears the bit of an axis whose command changed, and
 * restart_loops, which sets both (vel_cmd = vel_ref = 0). */
OMB_INLINE uint8_t trapezoid_moves(const omb_core_t *c, const omb_config_t *g, uint8_t kind)
{
    uint8_t m = (uint8_t)(c->vel_settled ^ 3u); /* bits 0-1 only: the clear ones */
    if (OMB_LIMITS_CONST(kind)) {
        if (g->acc_step[0] < 0) {
            m = (uint8_t)(m | 1u);
        }
        if (g->acc_step[1] < 0) {
            m = (uint8_t)(m | 2u);
        }
    } else if (kind == OMB_KIND_RUNTIME) {
        m = (uint8_t)(m | c->acc_neg); /* none in the parameters' step (cfg_bounded) */
    }
    return m;
}

/* An axis that does not move keeps vel_ref == vel_cmd (its bit was set, neither changed
 * since), so its bit stays set; a moved axis's bit is what its ramp says. */
OMB_INLINE void trapezoid(omb_core_t *c, const omb_config_t *g, uint8_t kind, uint8_t moved)
{
    if (moved) {
        uint8_t settled = 3u;
        if ((moved & 1u) && !ramp_axis(c, g, kind, 0)) {
            settled = 2u;
        }
        if ((moved & 2u) && !ramp_axis(c, g, kind, 1)) {
            settled = (uint8_t)(settled & 1u);
        }
        c->vel_settled = settled;
    }
}

/* The bound on |vel_ref[i]| the reference's arithmetic may assume: in the constant step
 * |vel_max[i]| of the defaults, an invariant there: omb_core_configure grants the constant
 * step only to a state within it, restart_loops zeroes both velocities, set_velocity clamps
 * vel_cmd to it, and with acc_step >= 0 the trapezoid moves vel_ref towards vel_cmd without
 * passing it (ramp_axis). Otherwise (and for a negative default acc_step) 2^15. */
OMB_INLINE uint32_t vel_ref_bound(const omb_config_t *g, uint8_t kind, uint8_t i)
{
    if (OMB_LIMITS_CONST(kind) && g->acc_step[i] >= 0) { /* g: the constants */
        return omb_abs16(g->vel_max[i]);
    }
    if (OMB_BOUNDED(kind)) {
        return OMB_VEL_BOUND; /* the same argument, with limits_bounded and cfg_bounded */
    }
    return UINT32_C(32768);
}

/* psidot_ref[i] (Q7.8) of vel_ref[i], and its phi advance per period, for |vel_ref| <= vb:
 * the products are within vb |MUL| (< 2^30), the quotients' bounds follow from it, and an
 * advance whose bound fits int16 is rounded in 16 bits (the same number). */
OMB_INLINE void psidot_axis(omb_core_t *c, uint8_t i, uint32_t vb, uint16_t mul, uint8_t shift)
{
    /* (mul: OMB_VX_MUL or OMB_VY_MUL, below 2^15) */
    uint32_t pb = (vb * mul + (UINT32_C(1) << (shift - 1u))) >> shift; /* |psidot| */
    int16_t psidot = omb_shr_round16_bounded(omb_mul16(c->vel_ref[i], (int16_t)mul), shift,
                                             vb * mul);
    int32_t p;
    if (pb > UINT32_C(32768)) {
        pb = UINT32_C(32768); /* saturated */
    }
    p = omb_mul16(psidot, OMB_REFINC_MUL);
    c->psidot_ref[i] = psidot;
    if (pb * OMB_REFINC_MUL + (UINT32_C(1) << (OMB_REFINC_SHIFT - 1)) <
        (UINT32_C(1) << (OMB_REFINC_SHIFT + 15))) {
        c->ref_adv[i] = omb_shr_round16_bounded(p, OMB_REFINC_SHIFT, pb * OMB_REFINC_MUL);
    } else {
        c->ref_adv[i] = omb_shr_round32_bounded(p, OMB_REFINC_SHIFT, pb * OMB_REFINC_MUL);
    }
}

/* psidot_ref = J^-1 v at upright: [vx / R, vy / r], and its reference advance per period
 * (2^-8 phi counts: psidot (Q7.8) x dt x 4096 / 2pi) for the position error. Both depend on
 * vel_ref alone through compile-time constants, and every writer of vel_ref (restart_loops:
 * all three zero; the trapezoid, then this) keeps psidot_ref[i] = round(vel_ref[i] MUL /
 * 2^SHIFT) and ref_adv[i] = round(psidot_ref[i] REFINC_MUL / 2^REFINC_SHIFT) at the end of
 * each step, so an axis whose vel_ref did not move keeps both: at constant velocity (station
 * keeping among them) no product is needed. */
OMB_INLINE void psidot_reference(omb_core_t *c, const omb_config_t *g, uint8_t kind,
                                 uint8_t moved)
{
    if (moved & 1u) {
        psidot_axis(c, 0, vel_ref_bound(g, kind, 0), OMB_VX_MUL, OMB_VX_SHIFT);
    }
    if (moved & 2u) {
        psidot_axis(c, 1, vel_ref_bound(g, kind, 1), OMB_VY_MUL, OMB_VY_SHIFT);
    }
}

/* One axis of the PI compensator; e16 is the position error scaled to int16. The P and I
 * parts have their own binary points (OMB_PI_P_FRAC, OMB_PI_I_FRAC): ki carries dt and is
 * ~400 times smaller than kp, so one shared scale would leave ki a few LSB. */
#if OMB_PI_I_FRAC < 16 || OMB_PI_I_FRAC > 30
#error "pi_axis forms the integral limit as a high word: OMB_PI_I_FRAC must be 16..30"
#endif
/* The integral limit lim x 2^OMB_PI_I_FRAC, which must fit int32: at I_FRAC 19 that is a
 * theta_corr of 4095 LSB (0.5 rad), so a larger corr_max keeps the integral at that. */
#define OMB_PI_ILIM_MAX_LSB ((uint16_t)(INT16_MAX >> (OMB_PI_I_FRAC - 16)))
#define OMB_PI_ILIM_MAX ((uint32_t)OMB_PI_ILIM_MAX_LSB << OMB_PI_I_FRAC) /* |pi_iterm| bound */

/* The integral's limit, the same for both axes: computed once per step. */
OMB_INLINE int32_t pi_integral_limit(int16_t lim)
{
    uint16_t ilim16 = lim <= 0 ? 0u : (uint16_t)lim;
    if (ilim16 > OMB_PI_ILIM_MAX_LSB) {
        ilim16 = OMB_PI_ILIM_MAX_LSB;
    }
    /* (ilim16 << (I_FRAC - 16)) < 2^15, then the high word: a byte move, not a shift loop */
#if OMB_PI_I_FRAC - 16 >= 1 && OMB_PI_I_FRAC - 16 <= 7
    return (int32_t)((uint32_t)omb_shl16_of(ilim16, OMB_PI_I_FRAC - 16) << 16);
#else
    return (int32_t)((uint32_t)(uint16_t)(ilim16 << (OMB_PI_I_FRAC - 16)) << 16);
#endif
}

/* p + the rounded integral: |p| <= 2^30 / 2^16 and the integral within OMB_PI_ILIM_MAX_LSB
 * (< 2^12), so the sum fits int16 and the saturating add is the plain one; the plain add
 * for the steps that read their configuration (-5 to -53 cycles), the saturating one's code
 * in the constant step, where the plain one moved the registers for +18 (measured:
 * tests/bench/bench_avr_step.py) */
OMB_INLINE int16_t pi_sum(int16_t p, int16_t integral, uint8_t kind)
{
    return kind == OMB_KIND_CONST ? omb_add_sat16(p, integral) : (int16_t)(p + integral);
}

OMB_INLINE int16_t pi_axis(omb_core_t *c, const omb_config_t *g, uint8_t kind, uint8_t i,
                           int16_t e16, int16_t lim, int32_t ilim)
{
    int32_t inc = omb_mul16(g->pi_ki[i], e16);
    /* |kp e16| <= 2^30; |pi_iterm| <= ilim < 2^31 (clamped below) */
    int16_t p = omb_shr_round16_bounded(omb_mul16(g->pi_kp[i], e16), OMB_PI_P_FRAC,
                                        UINT32_C(1) << 30);
    int16_t out = pi_sum(p, omb_shr_round16_bounded(c->pi_iterm[i], OMB_PI_I_FRAC,
                                                    OMB_PI_ILIM_MAX), kind);
    /* anti-windup: stop integrating while the output is saturated in the same direction */
    if (!((out >= lim && inc > 0) || (out <= -lim && inc < 0))) {
        c->pi_iterm[i] = omb_clamp32(omb_add_sat32_small(c->pi_iterm[i], inc), -ilim, ilim);
        out = pi_sum(p, omb_shr_round16_bounded(c->pi_iterm[i], OMB_PI_I_FRAC, OMB_PI_ILIM_MAX),
                     kind);
    }
    return omb_clamp16(out, (int16_t)-lim, lim);
}

/* g: the limits; k: the gains (the same configuration but in the gains step) */
OMB_INLINE void position_pi(omb_core_t *c, const omb_config_t *g, const omb_config_t *k,
                            uint8_t kind)
{
    /* reference advance per period, 2^-8 phi counts: psidot (Q7.8) x dt x 4096 / 2pi */
    omb_pos_t ref0 = (omb_pos_t)c->ref_adv[0]; /* formed with psidot_ref (psidot_reference) */
    omb_pos_t ref1 = (omb_pos_t)c->ref_adv[1];
    /* measured advance (eq. 2 with phi1 = beta1, phi2 = n (beta1 + beta2)), 2^-8 counts;
     * |delta| <= 2048 so the sum fits int16 and the products stay below 2^22 */
    omb_pos_t meas0 = (omb_pos_t)((int32_t)c->enc_delta[0] * 256);
#if OMB_N_Q8 % 256 == 0 && OMB_N_Q8 / 256 <= 7
    /* n whole and |delta1 + delta2| <= 4096: n (delta1 + delta2) fits int16, exactly, and
     * the factor 256 is a byte move (omb_mul16's four multiplies otherwise) */
    omb_pos_t meas1 = (omb_pos_t)(
        (int32_t)(int16_t)((int16_t)(c->enc_delta[0] + c->enc_delta[1]) * (OMB_N_Q8 / 256)) * 256);
#else
    omb_pos_t meas1 = omb_mul16((int16_t)(c->enc_delta[0] + c->enc_delta[1]), OMB_N_Q8);
#endif
    int16_t e0;
    int16_t e1;
    /* |pos_err| <= 2^(15+ESHIFT) and |ref - meas| < 2^23: the sums cannot overflow (and
     * fit omb_pos_t, below) */
    c->pos_err[0] = omb_clamp_pos((omb_pos_t)c->pos_err[0] + (ref0 - meas0), OMB_POS_ERR_MAX_X);
    c->pos_err[1] = omb_clamp_pos((omb_pos_t)c->pos_err[1] + (ref1 - meas1), OMB_POS_ERR_MAX_Y);
    /* clamped just above to 32767 x 2^ESHIFT: the rounded quotient is at most 32767 */
    e0 = omb_shr_round16_bounded(c->pos_err[0], OMB_PI_ESHIFT_X, (uint32_t)OMB_POS_ERR_MAX_X);
    e1 = omb_shr_round16_bounded(c->pos_err[1], OMB_PI_ESHIFT_Y, (uint32_t)OMB_POS_ERR_MAX_Y);
    {
        int16_t lim = g->corr_max;
        int32_t ilim = OMB_LIMITS_CONST(kind) ? pi_integral_limit(lim) : c->pi_ilim;
        c->theta_corr[0] = pi_axis(c, k, kind, 0, e0, lim, ilim);
        c->theta_corr[1] = pi_axis(c, k, kind, 1, e1, lim, ilim);
    }
}

/* n (a + b) in Q7.8 for the kinematics' dphi2, and n u for T^T u: with n a whole number
 * (OMB_N_Q8 a multiple of 256) these are exact products, no rounding needed. */
#if OMB_N_Q8 % 256 == 0
#define OMB_N_INT (OMB_N_Q8 / 256)
/* sat16((a + b) n) in 16 bits, exactly: when a + b overflows int16, |(a + b) n| > 2^15 and
 * the sign is a's; otherwise (a + b) n fits exactly when INT16_MIN / n <= a + b <=
 * INT16_MAX / n (C division truncates towards zero, so both bounds are the last sums
 * whose product fits), and saturates beyond. */
OMB_INLINE int16_t omb_n_times(int16_t a, int16_t b)
{
    int16_t sum = omb_add_sat16(a, b); /* saturated: then beyond either bound below */
    if (sum > INT16_MAX / OMB_N_INT) {
        return INT16_MAX;
    }
    if (sum < INT16_MIN / OMB_N_INT) {
        return INT16_MIN;
    }
    return (int16_t)(sum * OMB_N_INT);
}

OMB_INLINE int32_t omb_n_u(int16_t u)
{
    return (int32_t)u * OMB_N_INT;
}
#else
OMB_INLINE int16_t omb_n_times(int16_t a, int16_t b)
{
    return omb_shr_round_sat16(((int32_t)a + (int32_t)b) * OMB_N_Q8, 8);
}

OMB_INLINE int32_t omb_n_u(int16_t u)
{
    return omb_shr_round32(omb_mul16(u, OMB_N_Q8), 8);
}
#endif

/* The torque commanded (Q5.10 N m) of each goal-torque value u = -1023..1023, at entry
 * u + 1023 (entry 2047 unused): round(u x OMB_GOAL_TO_TAU_MUL / 2^OMB_GOAL_TO_TAU_SHIFT), as
 * the product and omb_shr_round16_bounded would give it (checked entry by entry:
 * tests/c/core_tables.c). 4 KB of flash, like the speed table, for ~25 cycles a motor. */
#define OMB_GOAL_TAU_UNITS(k) ((k) - 1023)
#define OMB_GOAL_TAU_ENTRY(k)                                                                 \
    OMB_CONST_ROUND_SAT16(OMB_GOAL_TAU_UNITS(k) * (long long)OMB_GOAL_TO_TAU_MUL,              \
                          OMB_GOAL_TO_TAU_SHIFT),
static const int16_t k_goal_tau[2048] OMB_TABLE_ATTR = {
    OMB_REP2048(OMB_GOAL_TAU_ENTRY, 0)};
#undef OMB_GOAL_TAU_ENTRY

/* The torques (Q5.10 N m) whose goal units round(tau OMB_TAU_MUL / 2^OMB_TAU_SHIFT) reach
 * beyond +-lim (0 <= lim <= 1023): those above tau_above(lim) round to more than lim, those
 * below tau_below(lim) to less than -lim. Rounding half up is floor((tau M + h) / 2^S), h =
 * 2^(S-1), so units <= lim <=> tau M <= (lim + 1) 2^S - h - 1, and units >= -lim <=> tau M
 * >= -lim 2^S - h; both bounds are floors of positive quotients, below 2^25 / M; limited to
 * int16, where a bound beyond it leaves every tau within. */
#if OMB_TAU_SHIFT > 20
#error "tau_above forms (lim + 1) 2^OMB_TAU_SHIFT in int32: OMB_TAU_SHIFT must be <= 20"
#endif
OMB_INLINE int16_t tau_above(int16_t lim)
{
    int32_t t = ((((int32_t)lim + 1) << OMB_TAU_SHIFT) - (INT32_C(1) << (OMB_TAU_SHIFT - 1)) - 1) /
                OMB_TAU_MUL;
    return t > INT16_MAX ? INT16_MAX : (int16_t)t;
}

OMB_INLINE int16_t tau_below(int16_t lim)
{
    int32_t t = -((((int32_t)lim << OMB_TAU_SHIFT) + (INT32_C(1) << (OMB_TAU_SHIFT - 1))) /
                  OMB_TAU_MUL);
    return t < INT16_MIN ? INT16_MIN : (int16_t)t;
}

/* The goal units of each torque that torque_axis multiplies (those within tau_below(lim) ..
 * tau_above(lim), at most the largest limit's: tau_below(1023) .. tau_above(1023)), when
 * that range lies within -OMB_TAU_UNITS_HALF .. OMB_TAU_UNITS_HALF - 1 (torque mode's
 * constants; wheel mode's range is twice as wide and keeps the product), at entry tau +
 * OMB_TAU_UNITS_HALF: round(tau OMB_TAU_MUL / 2^OMB_TAU_SHIFT), the number the product and
 * omb_shr_round16_bounded give (entry by entry: tests/c/core_tables.c). 26 KB of flash for
 * a product and its rounding a motor (-36 cycles on the constant step, -45 on the gains
 * step, -12 on the bounded one: tests/bench/bench_avr_step.py). */
#define OMB_TAU_UNITS_HALF 6656
/* tau_above(1023) and -tau_below(1023) in the preprocessor's arithmetic */
#define OMB_TAU_ABOVE_MAX_PP                                                                  \
    (((1024L << OMB_TAU_SHIFT) - (1L << (OMB_TAU_SHIFT - 1)) - 1) / OMB_TAU_MUL)
#define OMB_TAU_BELOW_MAX_PP                                                                  \
    (((1023L << OMB_TAU_SHIFT) + (1L << (OMB_TAU_SHIFT - 1))) / OMB_TAU_MUL)
#if OMB_TAU_ABOVE_MAX_PP < OMB_TAU_UNITS_HALF && OMB_TAU_BELOW_MAX_PP <= OMB_TAU_UNITS_HALF
#define OMB_TAU_TABLE 1
#define OMB_TAU_UNITS_ENTRY(k)                                                                \
    OMB_CONST_ROUND_SAT16(((k) - OMB_TAU_UNITS_HALF) * (long long)OMB_TAU_MUL, OMB_TAU_SHIFT),
static const int16_t k_tau_units[2 * OMB_TAU_UNITS_HALF] OMB_TABLE_ATTR = {
    OMB_REP2048(OMB_TAU_UNITS_ENTRY, 0) OMB_REP2048(OMB_TAU_UNITS_ENTRY, 2048)
    OMB_REP2048(OMB_TAU_UNITS_ENTRY, 4096) OMB_REP2048(OMB_TAU_UNITS_ENTRY, 6144)
    OMB_REP2048(OMB_TAU_UNITS_ENTRY, 8192) OMB_REP2048(OMB_TAU_UNITS_ENTRY, 10240)
    OMB_REP1024(OMB_TAU_UNITS_ENTRY, 12288)};
#undef OMB_TAU_UNITS_ENTRY
#else
#define OMB_TAU_TABLE 0
#endif

/* step 8 for motor i: tau (Q5.10 N m) -> goal units within +-lim -> MX-64 word. A torque
 * beyond [below, above] (tau_above, tau_below of lim) is the limit without the product;
 * within, the rounded product is within +-lim and needs no clamp: the same units. */
OMB_INLINE void torque_axis(const omb_config_t *g, uint8_t kind, omb_output_t *out, int16_t tau,
                            int16_t lim, int16_t above, int16_t below, uint8_t i)
{
    int16_t units;
    if (tau > above) {
        units = lim;
    } else if (tau < below) {
        units = (int16_t)-lim;
    } else {
#if OMB_TAU_TABLE
        units = OMB_TABLE_READ16(k_tau_units, tau + OMB_TAU_UNITS_HALF); /* within: above */
#else
        units = omb_shr_round16_bounded(omb_mul16(tau, OMB_TAU_MUL), OMB_TAU_SHIFT,
                                        UINT32_C(32768) * OMB_TAU_MUL);
#endif
    }
    out->goal_torque[i] = goal_torque_word16(omb_beta_to_servo(units, motor_dir_of(g, kind, i)));
    /* the torque actually commanded, back in Q5.10 N m */
    out->tau[i] = OMB_TABLE_READ16(k_goal_tau, units + 1023); /* |units| <= 1023 */
}

static void derive(omb_core_t *c)
{
    const omb_config_t *g = &c->cfg;
    c->law_form[0] = law_form_of(g, 0);
    c->law_form[1] = law_form_of(g, 1);
    c->acc_neg = (uint8_t)((g->acc_step[0] < 0 ? 1u : 0u) | (g->acc_step[1] < 0 ? 2u : 0u));
    c->torque_lim = omb_clamp16(g->torque_limit, 0, 1023);
    c->tau_above = tau_above(c->torque_lim);
    c->tau_below = tau_below(c->torque_lim);
    c->pi_ilim = pi_integral_limit(g->corr_max);
    c->acc_lim[0] = g->acc_step[0] > 2 * OMB_VEL_BOUND ? 2 * OMB_VEL_BOUND : g->acc_step[0];
    c->acc_lim[1] = g->acc_step[1] > 2 * OMB_VEL_BOUND ? 2 * OMB_VEL_BOUND : g->acc_step[1];
    c->bounded_copy = (uint8_t)((g->motor_dir[0] < 0 ? OMB_KIND_DIR1_NEG : 0u) |
                                (g->motor_dir[1] < 0 ? OMB_KIND_DIR2_NEG : 0u) |
                                (g->speed_from_servo ? OMB_KIND_SERVO : 0u)) >> 2;
}

OMB_INLINE void torque_off(omb_output_t *out)
{
    out->goal_torque[0] = 0;
    out->goal_torque[1] = 0;
    out->u[0] = 0;
    out->u[1] = 0;
    out->tau[0] = 0;
    out->tau[1] = 0;
    out->torque_on = 0;
}

/* |theta| > lim: with a constant limit within abs_above's range, its one compare; in the
 * bounded step too, whose fall limit is in 0..2^14 - 1 (limits_bounded): -3 to -7 cycles
 * (tests/bench/bench_avr_step.py) */
OMB_INLINE uint8_t beyond_fall(int16_t theta, int16_t lim, uint8_t kind)
{
    if ((OMB_LIMITS_CONST(kind) && lim > 0 && lim < 16384) || OMB_BOUNDED(kind)) {
        return abs_above(theta, (uint16_t)lim); /* limits_bounded: 0 <= lim < 2^14 */
    }
    return (uint8_t)(omb_abs16(theta) > (uint16_t)lim);
}

OMB_INLINE uint8_t supervise(const omb_core_t *c, const omb_config_t *g, uint8_t kind,
                             const omb_sensors_t *s)
{
    if (beyond_fall(s->theta[0], g->fall_limit, kind)) {
        return OMB_FAULT_FALL_PITCH;
    }
    if (beyond_fall(s->theta[1], g->fall_limit, kind)) {
        return OMB_FAULT_FALL_ROLL;
    }
    if (c->imu_age > g->imu_stale_limit) {
        return OMB_FAULT_IMU_STALE;
    }
    if (c->enc_age > g->enc_stale_limit) {
        return OMB_FAULT_ENC_STALE;
    }
    return OMB_FAULT_NONE;
}

/* theta - theta_corr, saturated. Where the supervisor passed, |theta| <= fall_limit, and
 * |theta_corr| <= corr_max (pi_axis's clamp); when both limits lie in 0..2^14 - 1 (the
 * compiled-in ones, and the bounded step's: limits_bounded) the difference fits int16 and
 * the saturating one is the plain one. */
OMB_INLINE int16_t angle_error(const omb_config_t *g, uint8_t kind, int16_t theta, int16_t corr)
{
    if (OMB_BOUNDED(kind) ||
        (OMB_LIMITS_CONST(kind) && g->fall_limit >= 0 && g->fall_limit < 16384 &&
         g->corr_max >= 0 && g->corr_max < 16384)) {
        return (int16_t)(theta - corr);
    }
    return omb_sub_sat16(theta, corr);
}

/* Torque mode's Coulomb feed-forward (host/gains.toml motor.friction_ff_Nm, docs/
 * controller.md "Friction feed-forward"): FF x clamp(w / W0, -1, 1) on a motor's torque,
 * Q5.10 N m, from its speed w (Q7.8 rad/s), the sign made linear below W0. The clamped
 * speed times the slope stays below 2^15 (host/design/quantize.py checks W0 x SLOPE). */
OMB_STATIC_ASSERT((long)OMB_FRICTION_W0 * OMB_FRICTION_SLOPE <= 32767L, friction_ff_16_bits);
OMB_INLINE int16_t friction_ff(int16_t w)
{
    int16_t wc = omb_clamp16(w, -OMB_FRICTION_W0, OMB_FRICTION_W0);
#if OMB_FRICTION_SLOPE == 256
    return wc; /* a slope of 1 LSB per LSB: no product */
#else
    return (int16_t)((int16_t)(wc * OMB_FRICTION_SLOPE) >> 8);
#endif
}

/* Steps 5-8 in fixed point: the firmware's law (after psidot_reference, step 4). */
OMB_INLINE void fixed_law(omb_core_t *c, const omb_config_t *g, const omb_config_t *k, uint8_t kind,
                          const omb_sensors_t *s, omb_output_t *out)
{
    int32_t tau0;
    int32_t tau1;
    position_pi(c, g, k, kind);
    /* x and law's v formed from the same loads (v = law()'s, built here without reading
     * x back) */
    {
        int16_t v[8];
        int16_t t0 = s->theta[0];
        int16_t t1 = s->theta[1];
        c->x[0] = t0;
        c->x[1] = t1;
        v[0] = angle_error(g, kind, t0, c->theta_corr[0]);
        v[1] = angle_error(g, kind, t1, c->theta_corr[1]);
        c->x[2] = v[2] = s->dtheta[0];
        c->x[3] = v[3] = s->dtheta[1];
        c->x[4] = v[4] = c->w[0]; /* dphi1 = beta1-dot */
        /* dphi2 = n (beta1-dot + beta2-dot) */
        c->x[5] = v[5] = omb_n_times(c->w[0], c->w[1]);
        v[6] = c->psidot_ref[0];
        v[7] = c->psidot_ref[1];
        law_rows(k, kind, c->law_form, v, out->u);
    }

    /* Torque mode: tau = T^T u, Q5.10 N m; |n u2| < 2^15 * 2^15 / 2^8 fits.
     * Wheel mode: u = [beta1-dot, beta1-dot + beta2-dot] commanded (Q5.10 rad/s), the
     * motor speeds w = [u1, u2 - u1] (eq. 1: phi1 = beta1, phi2 / n = beta1 + beta2). */
    {
        /* addr 71 / 32: 10 bits */
        int16_t lim = OMB_LIMITS_CONST(kind) ? omb_clamp16(g->torque_limit, 0, 1023)
                                              : c->torque_lim;
        int16_t t0;
        int16_t t1;
#if OMB_ACTUATION_WHEEL
        (void)tau0;
        (void)tau1;
        t0 = out->u[0];
        t1 = omb_sub_sat16(out->u[1], out->u[0]);
#else
        /* each motor's Coulomb friction fed forward (friction_ff; 0 when off) */
        int16_t ff0 = OMB_FRICTION_FF > 0 ? friction_ff(c->w[0]) : 0;
        int16_t ff1 = OMB_FRICTION_FF > 0 ? friction_ff(c->w[1]) : 0;
#if defined(OMB_N_INT)
        int16_t u1 = out->u[1];
        if (u1 <= (INT16_MAX - OMB_FRICTION_FF) / OMB_N_INT &&
            u1 >= (INT16_MIN + OMB_FRICTION_FF) / OMB_N_INT) {
            /* n u2 plus a feed-forward (|ff| <= OMB_FRICTION_FF) fits int16 (the truncated
             * bounds, as omb_n_times): 16-bit sums, exact */
            int16_t nu = (int16_t)(u1 * OMB_N_INT);
            t1 = (int16_t)(nu + ff1);
            t0 = omb_add_sat16(out->u[0], (int16_t)(nu + ff0));
        } else
#endif
        {
            tau1 = omb_n_u(out->u[1]);
            tau0 = (int32_t)out->u[0] + tau1 + ff0;
            t0 = omb_sat16(tau0);
            t1 = omb_sat16(tau1 + ff1);
        }
#endif
        /* Saturating tau to +-32 N m first changes no result: 32767 LSB is 5064 goal units,
         * beyond any limit (<= 1023), and keeps the product below in 16 x 16 bits. */
        {
            int16_t above = OMB_LIMITS_CONST(kind) ? tau_above(lim) : c->tau_above;
            int16_t below = OMB_LIMITS_CONST(kind) ? tau_below(lim) : c->tau_below;
            torque_axis(g, kind, out, t0, lim, above, below, 0);
            torque_axis(g, kind, out, t1, lim, above, below, 1);
        }
    }
}

#ifdef OMB_FLOAT_LAW
/*
 * The same law in float (make firmware FLOAT_LAW=1), for comparison only: cycles on the AVR
 * (tests/bench/bench_avr_step.py) and outputs within a few goal units of the fixed law
 * (tests/firmware/test_core_float_law.py). Every fixed-point operation of steps 4-8 becomes the float
 * operation on the same quantity in the same LSB units, without intermediate rounding or
 * saturation; the limits (corr_max, integral, torque) are the same. The PI state is float:
 * pos_err and pi_iterm hold the bits of a float in this build (both are 4 bytes).
 */
#define OMB_F_SCALE(mul, shift) ((float)(mul) / (float)(UINT32_C(1) << (shift)))
#define OMB_F_N ((float)OMB_N_Q8 / 256.0f)

static float f_load(const int32_t *bits)
{
    float f;
    memcpy(&f, bits, sizeof(f));
    return f;
}

static void f_store(int32_t *bits, float f)
{
    memcpy(bits, &f, sizeof(f));
}

static float f_clamp(float v, float lim)
{
    return v > lim ? lim : (v < -lim ? -lim : v);
}

/* round half away from zero, saturated (for the int16 fields the caller reads) */
static int16_t f_round16(float v)
{
    v = v >= 0.0f ? v + 0.5f : v - 0.5f;
    if (v >= 32767.0f) {
        return INT16_MAX;
    }
    if (v <= -32768.0f) {
        return INT16_MIN;
    }
    return (int16_t)v;
}

static float f_motor_speed(omb_core_t *c, const omb_sensors_t *s, uint8_t enc_fresh, uint8_t i)
{
    float w = (float)c->w[i];
    if (c->cfg.speed_from_servo) {
        w = (float)omb_servo_to_beta(signmag_to_int(s->enc_speed[i]), c->cfg.motor_dir[i]) *
            OMB_F_SCALE(OMB_SPEED_MUL, OMB_SPEED_SHIFT);
    } else if (enc_fresh) {
        w = (float)c->enc_delta[i] * OMB_F_SCALE(OMB_DIFF_MUL, OMB_DIFF_SHIFT);
    }
    c->w[i] = f_round16(w);
    return w;
}

/* PI of one axis in float: position error (2^-8 counts) -> theta_corr (Q2.13 LSB) */
static float f_pi_axis(omb_core_t *c, uint8_t i, float psidot, float meas, float err_max,
                       float eshift)
{
    float lim = (float)c->cfg.corr_max;
    float ilim = lim > (float)OMB_PI_ILIM_MAX_LSB ? (float)OMB_PI_ILIM_MAX_LSB : lim;
    float e = f_clamp(f_load(&c->pos_err[i]) +
                          psidot * OMB_F_SCALE(OMB_REFINC_MUL, OMB_REFINC_SHIFT) - meas,
                      err_max);
    float e16 = e / eshift;
    float p = (float)c->cfg.pi_kp[i] * e16 / (float)(UINT32_C(1) << OMB_PI_P_FRAC);
    float inc = (float)c->cfg.pi_ki[i] * e16 / (float)(UINT32_C(1) << OMB_PI_I_FRAC);
    float iterm = f_load(&c->pi_iterm[i]);
    float corr = p + iterm;
    f_store(&c->pos_err[i], e);
    if (!((corr >= lim && inc > 0.0f) || (corr <= -lim && inc < 0.0f))) {
        iterm = f_clamp(iterm + inc, ilim < 0.0f ? 0.0f : ilim);
        f_store(&c->pi_iterm[i], iterm);
        corr = p + iterm;
    }
    return f_clamp(corr, lim < 0.0f ? 0.0f : lim);
}

static void float_law(omb_core_t *c, const omb_sensors_t *s, uint8_t enc_fresh,
                      omb_output_t *out)
{
    float v[8];
    float u[2];
    float tau[2];
    float lim = (float)omb_clamp16(c->cfg.torque_limit, 0, 1023);
    float psidot0 = (float)c->vel_ref[0] * OMB_F_SCALE(OMB_VX_MUL, OMB_VX_SHIFT);
    float psidot1 = (float)c->vel_ref[1] * OMB_F_SCALE(OMB_VY_MUL, OMB_VY_SHIFT);
    float w0 = f_motor_speed(c, s, enc_fresh, 0);
    float w1 = f_motor_speed(c, s, enc_fresh, 1);
    float corr0 = f_pi_axis(c, 0, psidot0, (float)c->enc_delta[0] * 256.0f,
                            (float)OMB_POS_ERR_MAX_X, (float)(1u << OMB_PI_ESHIFT_X));
    float corr1 = f_pi_axis(c, 1, psidot1,
                            ((float)c->enc_delta[0] + (float)c->enc_delta[1]) * OMB_N_Q8,
                            (float)OMB_POS_ERR_MAX_Y, (float)(1u << OMB_PI_ESHIFT_Y));
    uint8_t i;
    uint8_t j;
    v[0] = (float)s->theta[0] - corr0;
    v[1] = (float)s->theta[1] - corr1;
    v[2] = (float)s->dtheta[0];
    v[3] = (float)s->dtheta[1];
    v[4] = w0;
    v[5] = OMB_F_N * (w0 + w1);
    v[6] = psidot0;
    v[7] = psidot1;
    for (i = 0; i < 2; i++) {
        float acc = 0.0f;
        for (j = 0; j < 8; j++) {
            acc += (float)c->cfg.gain[i][j] * v[j];
        }
        u[i] = acc / (float)(UINT32_C(1) << OMB_GAIN_FRAC);
        out->u[i] = f_round16(u[i]);
    }
#if OMB_ACTUATION_WHEEL
    tau[0] = u[0];
    tau[1] = u[1] - u[0];
#else
    tau[1] = OMB_F_N * u[1];
    tau[0] = u[0] + tau[1];
#if OMB_FRICTION_FF > 0
    for (i = 0; i < 2; i++) { /* friction_ff in float (tau and w in their LSBs here) */
        tau[i] += f_clamp((float)c->w[i] / (float)OMB_FRICTION_W0, 1.0f) * (float)OMB_FRICTION_FF;
    }
#endif
#endif
    for (i = 0; i < 2; i++) {
        int16_t units = f_round16(f_clamp(tau[i] * OMB_F_SCALE(OMB_TAU_MUL, OMB_TAU_SHIFT), lim));
        out->goal_torque[i] = goal_torque_word16(omb_beta_to_servo(units, c->cfg.motor_dir[i]));
        out->tau[i] = f_round16((float)units * OMB_F_SCALE(OMB_GOAL_TO_TAU_MUL,
                                                           OMB_GOAL_TO_TAU_SHIFT));
    }
    /* the int16 fields the caller reads, as the fixed law leaves them */
    c->psidot_ref[0] = f_round16(psidot0);
    c->psidot_ref[1] = f_round16(psidot1);
    c->theta_corr[0] = f_round16(corr0);
    c->theta_corr[1] = f_round16(corr1);
    for (j = 0; j < 4; j++) {
        c->x[j] = j < 2 ? s->theta[j] : s->dtheta[j - 2];
    }
    c->x[4] = c->w[0];
    c->x[5] = f_round16(v[5]);
}
#endif

/* A held body (docs/controller.md, "A held start"). A hand or a stand holding the body
 * upright with the wheel free on the ground leaves the law driving a free wheel: its
 * wheel-speed gain (u1 grows with dphi1, the sign that balances a free body) spins the
 * wheel up to the motor's no-load speed and the PI integrates the wheel's run as position
 * error, so at the release the robot starts with the wheel at full speed and a saturated
 * correction, and is thrown. The signature: the body's rates stay near zero on both axes
 * while a motor's speed jumps by more than a free robot's wheel can in a period, for
 * OMB_HELD_PERIODS periods in a row. A free body cannot show it: a wheel torque turns the
 * body by its reaction (1 N m on the body's ~0.1 kg m^2 is 0.08 rad/s within a period),
 * and a wheel accelerating under a still, leaning body (gravity balancing the reaction)
 * needs a lean of atan(a / g): 0.3 rad/s per period is 3.8 m/s^2 of wheel, a 21 deg lean,
 * never held while the trapezoid ramps at 0.5 m/s^2. Measured on the realistic robot
 * (every experiment, host target, seed 0) the signature never lasted two periods; held
 * at 3 deg it lasts from the law's first period until the release. While held: zero
 * torque (the wheel coasts down in the gearbox's friction), PI and position error
 * restarted each period; the first rate above OMB_RELEASE_RATE (either axis; the body
 * released from 3 deg reaches it by gravity within ~20 ms) ends it. The thresholds are
 * ten times the GX4-25's rate noise in the realistic model (0.003 rad/s per sample). */

/* |v| < m (within_rate) and |v| > m (beyond_rate) for 0 < m < 2^14, as one unsigned
 * compare of v + m (two's complement: -m..m maps to 0..2m, everything else above it) */
OMB_INLINE uint8_t held_body(omb_core_t *c, const omb_sensors_t *s, uint8_t jumped)
{
    uint8_t n = c->held;
    if (n >= OMB_HELD_PERIODS) {
        if (abs_above(s->dtheta[0], OMB_RELEASE_RATE) ||
            abs_above(s->dtheta[1], OMB_RELEASE_RATE)) {
            c->held = 0;
            return 0;
        }
        return 1;
    }
    if (jumped && abs_below(s->dtheta[0], OMB_HELD_RATE) &&
        abs_below(s->dtheta[1], OMB_HELD_RATE)) {
        n++;
    } else {
        n = 0;
    }
    c->held = n;
    return (uint8_t)(n >= OMB_HELD_PERIODS);
}

/* While held: no torque (the law is not evaluated: x keeps its last; the caller then sets
 * torque_on, the core still runs), and the PI starts again from zero at the release. */
static void held_output(omb_core_t *c, omb_output_t *out)
{
    c->pos_err[0] = 0;
    c->pos_err[1] = 0;
    c->pi_iterm[0] = 0;
    c->pi_iterm[1] = 0;
    c->theta_corr[0] = 0;
    c->theta_corr[1] = 0;
    torque_off(out);
}

/* Steps 3-4: the trapezoid, then psidot_ref and its advance (held or not) */
OMB_INLINE void references(omb_core_t *c, const omb_config_t *g, uint8_t kind)
{
    uint8_t moved = trapezoid_moves(c, g, kind);
    trapezoid(c, g, kind, moved);
    psidot_reference(c, g, kind, moved);
}

/* g: the configuration's limits, directions and speed source; k: its gains (see kind) */
OMB_INLINE void core_step(omb_core_t *c, const omb_config_t *g, const omb_config_t *k, uint8_t kind,
                          const omb_sensors_t *s, omb_output_t *out)
{
    uint8_t imu_fresh = (uint8_t)((s->flags & OMB_IMU_FRESH) != 0);
    uint8_t enc_fresh = (uint8_t)((s->flags & OMB_ENC_FRESH) != 0);
    uint8_t fault;
#ifdef OMB_FLOAT_LAW
    uint8_t moved;
#endif
    uint8_t jumped; /* a motor's advance jumped (held_body) */

    c->imu_age = imu_fresh ? 0 : (uint8_t)(c->imu_age < 255 ? c->imu_age + 1 : 255);
    c->enc_age = enc_fresh ? 0 : (uint8_t)(c->enc_age < 255 ? c->enc_age + 1 : 255);
    if (enc_fresh) {
        jumped = unwrap_encoders(c, g, kind, s);
    } else {
        c->enc_delta[0] = 0;
        c->enc_delta[1] = 0;
        c->jump_dir = 0; /* no reading: no change seen */
        jumped = 0;
    }
#ifndef OMB_FLOAT_LAW
    motor_speeds(c, g, kind, s, enc_fresh);
#if OMB_SPEED_OBSERVER
    omb_est_update(&c->est, c->enc_count, enc_fresh, c->w); /* w from the observer */
#endif
#endif

    if (c->mode == OMB_MODE_RUNNING) {
        fault = supervise(c, g, kind, s);
        if (fault != OMB_FAULT_NONE) {
            c->fault = fault;
            c->mode = OMB_MODE_FAULT;
        }
    }
    out->fault = c->fault;
    if (c->mode != OMB_MODE_RUNNING) {
        torque_off(out);
        out->mode = c->mode;
        return;
    }

#ifdef OMB_FLOAT_LAW
    moved = trapezoid_moves(c, g, kind);
    trapezoid(c, g, kind, moved);
    (void)moved; /* the float law forms psidot_ref every step */
    (void)kind;
    (void)k;
    float_law(c, s, enc_fresh, out);
    if (held_body(c, s, jumped)) {
        held_output(c, out);
    }
#else
    /* The held check may come before the trapezoid and the references or after them:
     * those read and write neither held, the PI state nor out, so the numbers are the
     * same. Its place is chosen per kind by the register allocation it gives (max on
     * random words, tests/bench/bench_avr_step.py, docs/avr.md): in the steps that read
     * their limits, first, with the references in each branch, so that neither jumped nor
     * its result lives across them (bounded 2,173 / 2,170 / 2,165 -> 2,088 / 2,074 /
     * 2,080); in the constant step first, its result kept (1,931 -> 1,921); in the gains
     * step after them, as before (first: 1,964 -> 1,978). */
    if (!OMB_LIMITS_CONST(kind)) {
        if (held_body(c, s, jumped)) {
            references(c, g, kind);
            held_output(c, out);
        } else {
            references(c, g, kind);
            fixed_law(c, g, k, kind, s, out);
        }
    } else {
        uint8_t held = kind == OMB_KIND_CONST ? held_body(c, s, jumped) : 0;
        references(c, g, kind);
        if (kind == OMB_KIND_CONST ? held : held_body(c, s, jumped)) {
            held_output(c, out);
        } else {
            fixed_law(c, g, k, kind, s, out);
        }
    }
#endif
    out->torque_on = 1;
    out->mode = c->mode;
}

/* The step with the compiled-in configuration as constants when omb_core_configure found
 * it stored (the firmware's case: every gain, limit and direction folded into the code),
 * with the stored gains and the rest as constants when only decoupled gains differ (a gain
 * tried on the board), else with the stored one read at run time, bounded (any parameter)
 * or not (anything else). All the same source:
 * the same numbers. */
/* The configuration through a pointer the compiler cannot see is c + offsetof(cfg): it
 * keeps it in a register pair and reads the fields at small displacements from it, not each
 * at its far offset from the core pointer (-58 cycles for the gains step, -122 for the one
 * reading everything: tests/bench/bench_avr_step.py). */
#if defined(__GNUC__)
#define OMB_OPAQUE(p) __asm__("" : "+r"(p))
#else
#define OMB_OPAQUE(p) (void)(p)
#endif

/* Each kind of step in a function of its own: one function holding them all saves, on the
 * AVR, every register any of them uses, in each of them (measured: tests/bench/
 * bench_avr_step.py, 160 cycles more for the constant step; the calls cost about 20). */
/* The observer's start for the next period, after any kind of step (controller.h) */
#if OMB_SPEED_OBSERVER
#define OMB_EST_NOTE(c, s, out) omb_est_note(&(c)->est, (s)->theta, (s)->dtheta, (out)->tau)
#else
#define OMB_EST_NOTE(c, s, out) ((void)0)
#endif
#if defined(__GNUC__)
#define OMB_NOINLINE __attribute__((noinline))
#else
#define OMB_NOINLINE
#endif
/* avr-gcc 5.4's register allocation of each kind (docs/avr.md, measured with
 * tests/bench/bench_avr_step.py on random words, against -Os alone; controller.c is also built
 * with -mstrict-X, mk/firmware.mk AVR_CORE_CFLAGS, which frees the X pair from address
 * arithmetic: constant 1,983 -> 1,946, bounded 2,326 -> 2,243, gains 2,027 -> 2,048). The
 * register renaming pass after allocation: about -23 on every kind. No hoisting by register
 * pressure: gains 2,046 -> 1,963, constant 1,943 -> 1,932, but bounded +16 (not taken there);
 * no partial redundancy elimination: constant a further -1 to -3 (neutral elsewhere);
 * no if-conversion: bounded -17 to -18 (constant +13, not taken there); no forward propagation
 * on trees and no cross-jumping: bounded a further -26 to -32, before its saturating rows in
 * assembly; with those, no cross-jumping alone is better (2,216, 2,603, 2,583 against 2,250,
 * 2,640, 2,614 with both: a limit set, coupled gains, any gains). Since the held check comes
 * first in the bounded step (core_step), no hoisting by register pressure there too: 2,088 /
 * 2,074 / 2,080 -> 2,065 / 2,052 / 2,058 (a limit set, every parameter, gains at their
 * ends). With AVR_CORE_CFLAGS' two --param (gcse's cost distance 40, jump threading copying
 * at most one statement; parameters cannot be set per function) the bounded copies take no
 * peephole2 and keep if-conversion: 2,043 / 2,025 / 2,039 -> 2,007 / 2,010 / 2,005. Host
 * builds: none. */
#if defined(__AVR__) && defined(__GNUC__) && !defined(__clang__)
#define OMB_OPT_CONST                                                                          \
    __attribute__((optimize("rename-registers", "no-ira-hoist-pressure", "no-tree-pre")))
#define OMB_OPT_GAINS __attribute__((optimize("rename-registers", "no-ira-hoist-pressure")))
#define OMB_OPT_BOUNDED                                                                        \
    __attribute__((optimize("rename-registers", "no-crossjumping", "no-ira-hoist-pressure",     \
                            "no-peephole2")))
#else
#define OMB_OPT_CONST
#define OMB_OPT_GAINS
#define OMB_OPT_BOUNDED
#endif
#ifndef OMB_FLOAT_LAW
static OMB_NOINLINE OMB_OPT_CONST void step_const(omb_core_t *c, const omb_sensors_t *s,
                                                 omb_output_t *out)
{
    core_step(c, &k_cfg_const, &k_cfg_const, OMB_KIND_CONST, s, out);
}

static OMB_NOINLINE OMB_OPT_GAINS void step_gains(omb_core_t *c, const omb_sensors_t *s,
                                                 omb_output_t *out)
{
    const omb_config_t *k = &c->cfg;
    OMB_OPAQUE(k);
    core_step(c, &k_cfg_const, k, OMB_KIND_GAINS, s, out);
}

/* copy n of the bounded step: its bits (OMB_KIND_DIR1_NEG ...) are n << 2 */
#define OMB_STEP_BOUNDED(n)                                                                   \
    static OMB_NOINLINE OMB_OPT_BOUNDED void step_bounded##n(omb_core_t *c,                   \
                                                             const omb_sensors_t *s,          \
                                                             omb_output_t *out)               \
    {                                                                                         \
        const omb_config_t *k = &c->cfg;                                                      \
        OMB_OPAQUE(k);                                                                        \
        core_step(c, k, k, (uint8_t)(OMB_KIND_BOUNDED | ((n) << 2)), s, out);                 \
    }
OMB_STEP_BOUNDED(0)
OMB_STEP_BOUNDED(1)
OMB_STEP_BOUNDED(2)
OMB_STEP_BOUNDED(3)
OMB_STEP_BOUNDED(4)
OMB_STEP_BOUNDED(5)
OMB_STEP_BOUNDED(6)
OMB_STEP_BOUNDED(7)
#undef OMB_STEP_BOUNDED

/* The type of a step's function, and the copy of each bounded_copy (omb_core_configure
 * stores it in omb_core_t.bounded_step as a void (*)(void), which omb_core_step converts
 * back to this type before the call: a conversion C99 defines, 6.3.2.3) */
typedef void (*omb_step_fn)(omb_core_t *c, const omb_sensors_t *s, omb_output_t *out);
static omb_step_fn bounded_fn(uint8_t copy)
{
    /* by its bits, as omb_core_step chose before (a switch here is a table in RAM) */
    if (copy & 4u) {
        if (copy & 2u) {
            return (copy & 1u) ? step_bounded7 : step_bounded6;
        }
        return (copy & 1u) ? step_bounded5 : step_bounded4;
    }
    if (copy & 2u) {
        return (copy & 1u) ? step_bounded3 : step_bounded2;
    }
    return (copy & 1u) ? step_bounded1 : step_bounded0;
}
#endif

static OMB_NOINLINE void step_runtime(omb_core_t *c, const omb_sensors_t *s, omb_output_t *out)
{
    const omb_config_t *k = &c->cfg;
    OMB_OPAQUE(k);
    core_step(c, k, k, OMB_KIND_RUNTIME, s, out);
}

void omb_core_step(omb_core_t *c, const omb_sensors_t *s, omb_output_t *out)
{
#ifndef OMB_FLOAT_LAW
    /* the flags through one pointer: each at a small displacement from it, not each at its
     * far offset from c */
    const uint8_t *b = (const uint8_t *)c + offsetof(omb_core_t, cfg_const);
    const omb_core_t *f;
    OMB_OPAQUE(b);
    f = (const omb_core_t *)(b - offsetof(omb_core_t, cfg_const));
    /* the bounded step's flag first: it is the kind with the least margin (-10 cycles on it,
     * +5 on the others: tests/bench/bench_avr_step.py); its copy through the pointer
     * omb_core_configure stored, not three bit tests (-9 to -10) */
    if (f->cfg_bounded) {
        ((omb_step_fn)f->bounded_step)(c, s, out);
        return;
    }
    if (f->cfg_const) {
        step_const(c, s, out);
        OMB_EST_NOTE(c, s, out);
        return;
    }
    if (f->cfg_gains) {
        step_gains(c, s, out);
        OMB_EST_NOTE(c, s, out);
        return;
    }
#endif
    step_runtime(c, s, out);
    OMB_EST_NOTE(c, s, out);
}

void omb_core_step_raw(omb_core_t *c, int16_t theta1, int16_t theta2, int16_t dtheta1,
                       int16_t dtheta2, uint16_t pos1, uint16_t pos2, uint16_t speed1,
                       uint16_t speed2, uint8_t flags, omb_output_t *out)
{
    omb_sensors_t s;
    s.theta[0] = theta1;
    s.theta[1] = theta2;
    s.dtheta[0] = dtheta1;
    s.dtheta[1] = dtheta2;
    s.enc_pos[0] = pos1;
    s.enc_pos[1] = pos2;
    s.enc_speed[0] = speed1;
    s.enc_speed[1] = speed2;
    s.flags = flags;
    omb_core_step(c, &s, out);
}
