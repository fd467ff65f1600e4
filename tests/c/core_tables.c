/* The core's conversion tables against the arithmetic they replaced, every entry
 * (tests/firmware/test_core_tables.py, host and ATmega2560).
 *
 * controller.c reads two conversions from tables the compiler fills from the generated
 * constants: the motor speed of each present-speed word (OMB_SPEED_MUL / OMB_SPEED_SHIFT)
 * and the torque commanded for each goal-torque value (OMB_GOAL_TO_TAU_MUL / _SHIFT). This
 * program drives omb_core_step through every word (each motor mirrored, and the defaults:
 * the step with the compiled-in configuration as constants; with and without
 * the bits above 10 set) and, with the torque limit at each 0..1023 and the body leaning
 * either way, through every goal-torque value, and compares the step's w and tau with the
 * product and rounding of fixed.h; then every torque the step may convert to goal units by
 * a product (in torque mode a table: controller.c k_tau_units). It prints: words checked,
 * speed mismatches, goal values covered (of 2047), torque mismatches, differences covered,
 * their mismatches, torques converted, their mismatches.
 */
#include "core/controller.h"
#include "core/fixed.h"
#include "core/gains_generated.h"
#include "protocol/signmag.h"
#include "vec_print.h"

static omb_core_t core;
static uint8_t seen[256]; /* goal values -1023..1023 covered, one bit each */

static int16_t speed_ref(uint16_t word, int8_t dir)
{
    int16_t units = dxl_sm_decode(word);
    if (dir < 0) {
        units = (int16_t)-units;
    }
    return omb_shr_round16_bounded(omb_mul16(units, OMB_SPEED_MUL), OMB_SPEED_SHIFT,
                                   UINT32_C(1023) * OMB_SPEED_MUL);
}

static int16_t diff_ref(int16_t delta)
{
    return omb_shr_round16_bounded(omb_mul16(delta, OMB_DIFF_MUL), OMB_DIFF_SHIFT,
                                   UINT32_C(2048) * OMB_DIFF_MUL);
}

static uint8_t seen_diff[(4097u + 7u) / 8u]; /* deltas -2048..2048 covered, one bit each */

static int16_t tau_ref(int16_t units)
{
    return omb_shr_round16_bounded(omb_mul16(units, OMB_GOAL_TO_TAU_MUL), OMB_GOAL_TO_TAU_SHIFT,
                                   UINT32_C(1023) * OMB_GOAL_TO_TAU_MUL);
}

int main(void)
{
    omb_sensors_t s = {{0, 0}, {0, 0}, {0, 0}, {0, 0}, 0};
    omb_output_t out;
    uint32_t words = 0;
    uint32_t speed_bad = 0;
    uint32_t tau_bad = 0;
    uint32_t diff_bad = 0;
    uint16_t diff_covered = 0;
    uint16_t units_checked = 0;
    uint32_t units_bad = 0;
    uint16_t covered = 0;
    uint16_t k;
    int16_t lim;
    uint8_t d;
    uint8_t i;
    omb_config_t g;
    vp_init();
    /* d = 0, 1: each motor mirrored in turn (the step reads the stored configuration);
     * d = 2: the defaults (the step with the compiled-in configuration as constants) */
    for (d = 0; d < 3; d++) {
        omb_core_init(&core);
        g = core.cfg;
        g.speed_from_servo = 1;
        if (d < 2) {
            g.motor_dir[0] = (int8_t)(d ? -1 : 1);
            g.motor_dir[1] = (int8_t)(d ? 1 : -1);
        }
        omb_core_configure(&core, &g);
        for (k = 0; k < 4096u; k++) {
            /* the 11 bits the core reads, then the same with bits 11-15 set */
            uint16_t word = (uint16_t)((k & 0x7ffu) | (k & 0x800u ? 0xf800u : 0u));
            s.enc_speed[0] = word;
            s.enc_speed[1] = word;
            omb_core_step(&core, &s, &out); /* disarmed: the speeds are still computed */
            for (i = 0; i < 2; i++) {
                if (core.w[i] != speed_ref(word, core.cfg.motor_dir[i])) {
                    speed_bad++;
                }
            }
            words++;
        }
    }
    /* torque: leaning to the fall limit saturates both motors at +-lim (u1 alone is ~2,000
     * goal units at the design's gains) */
    for (lim = 0; lim <= 1023; lim++) {
        for (d = 0; d < 4; d++) {
            omb_core_init(&core);
            if (d >= 2 && lim != OMB_TORQUE_LIMIT) {
                continue; /* d = 2, 3: the defaults, the constant step, at their limit */
            }
            if (d < 2) {
                g = core.cfg;
                g.torque_limit = lim;
                g.motor_dir[1] = -1;
                omb_core_configure(&core, &g);
            }
            omb_core_arm(&core);
            s.theta[0] = (int16_t)(d & 1u ? -OMB_FALL_LIMIT : OMB_FALL_LIMIT);
            s.theta[1] = (int16_t)(d & 1u ? OMB_FALL_LIMIT : -OMB_FALL_LIMIT);
            s.flags = OMB_IMU_FRESH | OMB_ENC_FRESH;
            omb_core_step(&core, &s, &out);
            for (i = 0; i < 2; i++) {
                int16_t units = dxl_sm_decode(out.goal_torque[i]);
                uint16_t bit = (uint16_t)(units + 1023);
                if (core.cfg.motor_dir[i] < 0) {
                    units = (int16_t)-units;
                    bit = (uint16_t)(units + 1023);
                }
                if (out.tau[i] != tau_ref(units)) {
                    tau_bad++;
                }
                if (!(seen[bit >> 3] & (1u << (bit & 7u)))) {
                    seen[bit >> 3] = (uint8_t)(seen[bit >> 3] | (1u << (bit & 7u)));
                    covered++;
                }
            }
        }
    }
    /* the differenced speed (speed_from_servo 0): every difference of the 12-bit position
     * in a period, each motor direction, through the step (disarmed: the speeds are still
     * computed) */
    for (d = 0; d < 2; d++) {
        omb_core_init(&core);
        g = core.cfg;
        g.speed_from_servo = 0;
        g.motor_dir[0] = (int8_t)(d ? -1 : 1);
        omb_core_configure(&core, &g);
        s.flags = OMB_ENC_FRESH;
        for (k = 0; k < 4096u; k++) {
            int16_t delta;
            uint16_t bit;
            s.enc_pos[0] = 1000u;
            omb_core_step(&core, &s, &out);
            s.enc_pos[0] = (uint16_t)((1000u + k) & 4095u);
            omb_core_step(&core, &s, &out);
            delta = core.enc_delta[0];
            if (core.w[0] != diff_ref(delta)) {
                diff_bad++;
            }
            bit = (uint16_t)(delta + 2048);
            if (bit <= 4096u && !(seen_diff[bit >> 3] & (1u << (bit & 7u)))) {
                seen_diff[bit >> 3] = (uint8_t)(seen_diff[bit >> 3] | (1u << (bit & 7u)));
                diff_covered++;
            }
        }
    }
    /* the goal units of every torque torque_axis may multiply (controller.c k_tau_units in
     * torque mode, the product in wheel mode): the bounded step with u1 = u0 = theta (row 0
     * theta's gain 1, every other gain 0, no PI), so that motor 1's torque is theta; every
     * theta -6656..6655 within a fall limit of 2^14 - 1, the torque limit 1023 */
    omb_core_init(&core);
    g = core.cfg;
    for (k = 0; k < 8u; k++) {
        g.gain[0][k] = 0;
        g.gain[1][k] = 0;
    }
    g.gain[0][0] = (int16_t)(1 << OMB_GAIN_FRAC);
    g.pi_kp[0] = g.pi_kp[1] = 0;
    g.pi_ki[0] = g.pi_ki[1] = 0;
    g.fall_limit = 16383;
    g.torque_limit = 1023;
    omb_core_configure(&core, &g);
    omb_core_arm(&core);
    s.theta[1] = 0;
    s.dtheta[0] = s.dtheta[1] = 0;
    s.flags = OMB_IMU_FRESH | OMB_ENC_FRESH;
    for (k = 0; k < 13312u; k++) {
        int16_t t = (int16_t)((int16_t)k - 6656);
        int16_t units;
        int16_t ref = omb_shr_round_sat16(omb_mul16(t, OMB_TAU_MUL), OMB_TAU_SHIFT);
        s.theta[0] = t;
        omb_core_step(&core, &s, &out);
        units = dxl_sm_decode(out.goal_torque[0]);
        ref = ref > 1023 ? 1023 : (ref < -1023 ? -1023 : ref);
        units_checked = (uint16_t)(units_checked + (out.torque_on && core.cfg_bounded));
        if (units != ref) {
            units_bad++;
        }
    }
    vp_hex(words, 8);
    vp_hex(speed_bad, 8);
    vp_hex(covered, 8);
    vp_hex(tau_bad, 8);
    vp_hex(diff_covered, 8);
    vp_hex(diff_bad, 8);
    vp_hex(units_checked, 8);
    vp_hex(units_bad, 8);
    vp_char('\n');
    vp_end();
    return 0;
}
