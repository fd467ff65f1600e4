/* Cycles of the control law on the ATmega2560 (tests/bench/bench_avr_step.py).
 *
 * GPIOR0 markers (data address 0x3E, read by sim_hw/simavr's harness) around each core step
 * (omb_core_step, as firmware/app calls it with the sensors it filled in: sensors to state,
 * PI, LQR + H, torque map), one pair of marker values per case:
 *
 *   1, 2  20 station-keeping steps (constant velocity: zero), then (2, 3) one float to
 *         fixed conversion of an IMU angle (the app does four per step)
 *   4, 5  20 steps while the velocity reference ramps towards a command on both axes
 *   6, 7  the first step after arming, 16 times (after a run, a fault, a disarm)
 *   8, 9  a velocity-tracking trajectory of 1,500 steps (12 s): ramps in X, then in Y, then
 *         both, a circle whose command changes every period, a fall and a restart
 *  30, 31 the same trajectory with the PI switched off through omb_core_configure (what
 *         `--no-pi` does on the sil and host targets): the step that reads its
 *         configuration at run time, not the firmware's
 *  34, 35 the same trajectory, then (36, 37) the random steps below, with gains of its own
 *         set as the board's parameters set them (firmware/app/params.h): the gains step,
 *         which reads the gains and has the limits as constants
 *  38, 39 the random steps again with those gains and a fall limit of its own: the
 *         parameters' step (a limit or option set on the board)
 *  40, 41 the random steps with every parameter changed, each at the end of its range that
 *         costs most: decoupled gains (coupled ones are refused: firmware/app/params.c),
 *         the largest velocity limits, a mirrored motor, the differenced speed
 *  42, 43 the same with gains at the ends of their range (rows summing beyond 2^16: the
 *         saturating terms), the other motor mirrored, the servo's speed
 *  50-53 after omb_core_init and each omb_core_configure: the kind of step it picked
 *  32, 33 2,000 steps of random and edge sensor words (any angle short of a fall, rates and
 *         speed words of any bits, encoder jumps and wraps) with a new velocity command in
 *         a fifth of them, the firmware's configuration: the data-dependent paths
 *         (saturations, anti-windup, clamps) that a trajectory may not reach
 *
 * Sensor words move as on the robot (tilts of a few degrees, encoders advancing with the
 * commanded velocity, present-speed words of either sign), from a seeded generator. Ends
 * with cli + sleep so simavr stops.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "core/controller.h"
#include "core/imu_input.h"

static omb_core_t core;
static omb_sensors_t sens;
static omb_output_t out;
static uint32_t rng = 2463534242u;

static uint16_t rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 17;
    rng ^= rng << 5;
    return (uint16_t)rng;
}

/* a value in [-span, span] */
static int16_t around(uint16_t span)
{
    return (int16_t)((int16_t)(rnd() % (2u * span + 1u)) - (int16_t)span);
}

/* speed word: units of 0.114 rpm, bit 10 clockwise */
static uint16_t speed_word(int16_t units)
{
    return units < 0 ? (uint16_t)(0x400u | (uint16_t)(-units & 0x3FF)) : (uint16_t)(units & 0x3FF);
}

/* Plausible sensors while the robot moves at about vx, vy (Q3.12 m/s). */
static void sensors(int16_t vx, int16_t vy)
{
    /* wheel advance per period: v dt / (2 pi R) x 4096 counts, R ~ 0.05 m: ~v / 1,000 */
    int16_t adv0 = (int16_t)(vx / 1000 + around(3));
    int16_t adv1 = (int16_t)(vy / 200 + around(3));
    sens.theta[0] = around(900); /* +-6 degrees, Q2.13 */
    sens.theta[1] = around(900);
    sens.dtheta[0] = around(1500); /* +-0.7 rad/s, Q4.11 */
    sens.dtheta[1] = around(1500);
    sens.enc_pos[0] = (uint16_t)((sens.enc_pos[0] + (uint16_t)adv0) & 4095u);
    sens.enc_pos[1] = (uint16_t)((sens.enc_pos[1] + (uint16_t)adv1) & 4095u);
    sens.enc_speed[0] = speed_word((int16_t)(adv0 * 10 + around(20)));
    sens.enc_speed[1] = speed_word((int16_t)(adv1 * 10 + around(20)));
    sens.flags = OMB_IMU_FRESH | OMB_ENC_FRESH;
}

static void marked_step(uint8_t before, uint8_t after)
{
    GPIOR0 = before;
    omb_core_step(&core, &sens, &out);
    GPIOR0 = after;
}

/* any word, a small one, or an edge value (tests/c/core_trace.c's mix) */
static int16_t any16(void)
{
    static const int16_t edge[8] = {0, 1, -1, INT16_MAX, INT16_MIN, 1023, -1023, 4096};
    switch (rnd() % 4u) {
    case 0:
        return (int16_t)rnd();
    case 1:
        return around(1000);
    case 2:
        return around(32);
    default:
        return edge[rnd() % 8u];
    }
}

static void stress(uint8_t before, uint8_t after)
{
    uint16_t k;
    omb_core_arm(&core);
    for (k = 0; k < 2000u; k++) {
        uint8_t i;
        if (core.mode != OMB_MODE_RUNNING || rnd() % 200u == 0) {
            omb_core_arm(&core);
        } else if (rnd() % 5u == 0) {
            omb_core_set_velocity(&core, any16(), any16());
        }
        sens.theta[0] = (int16_t)(any16() % 3500); /* within the fall limit (3,574) */
        sens.theta[1] = (int16_t)(any16() % 3500);
        sens.dtheta[0] = any16();
        sens.dtheta[1] = any16();
        for (i = 0; i < 2u; i++) {
            sens.enc_pos[i] = (uint16_t)(rnd() % 3u ? sens.enc_pos[i] + (uint16_t)any16()
                                                    : rnd());
            sens.enc_speed[i] = rnd();
        }
        sens.flags = OMB_IMU_FRESH | OMB_ENC_FRESH;
        marked_step(before, after);
    }
}

/* Velocity-tracking-like commands: trapezoids in X, in Y, in both, a circle (the command
 * changes every period), a fall (fault) and a restart. */
static void trajectory(uint8_t before, uint8_t after)
{
    int16_t cx = 1229; /* circle: 0.3 m/s, rotated a little every period (Minsky's circle) */
    int16_t cy = 0;
    uint16_t k;
    omb_core_arm(&core);
    for (k = 0; k < 1500u; k++) {
        int16_t vx = 0;
        int16_t vy = 0;
        if (k == 50u) {
            omb_core_set_velocity(&core, 1229, 0); /* 0.3 m/s in X */
        } else if (k == 300u) {
            omb_core_set_velocity(&core, 0, 0);
        } else if (k == 450u) {
            omb_core_set_velocity(&core, 0, -410); /* -0.1 m/s in Y */
        } else if (k == 650u) {
            omb_core_set_velocity(&core, -819, 410);
        } else if (k == 850u) {
            omb_core_set_velocity(&core, 0, 0);
        } else if (k >= 950u && k < 1250u) {
            cx = (int16_t)(cx - (cy >> 5));
            cy = (int16_t)(cy + (cx >> 5));
            omb_core_set_velocity(&core, cx, (int16_t)(cy / 3));
        } else if (k == 1250u) {
            omb_core_set_velocity(&core, 0, 0);
        } else if (k == 1400u) {
            omb_core_arm(&core); /* a restart (the fall below left a fault) */
        }
        vx = core.vel_ref[0];
        vy = core.vel_ref[1];
        sensors(vx, vy);
        if (k == 1380u) {
            sens.theta[0] = 4000; /* beyond the fall limit: the supervisor's fault */
        }
        marked_step(before, after);
    }
}

/* The marker of the kind of step omb_core_configure picked (controller.h): 50 the run-time
 * step, 51 constant, 52 gains, 53 bounded; each case's steps run the last one marked */
static uint8_t kind_marker(void)
{
    if (core.cfg_const) {
        return 51;
    }
    if (core.cfg_gains) {
        return 52;
    }
    return core.cfg_bounded ? 53 : 50;
}

static void configure(const omb_config_t *cfg)
{
    omb_core_configure(&core, cfg);
    GPIOR0 = kind_marker();
}

int main(void)
{
    volatile float angle = 0.01f; /* volatile: the conversion runs at run time */
    omb_config_t cfg;
    int16_t q;
    uint16_t k;
    omb_core_init(&core);
    GPIOR0 = kind_marker();
    omb_core_arm(&core);
    for (k = 0; k < 20; k++) {
        sens.theta[0] = (int16_t)(100 + k);
        sens.theta[1] = -50;
        sens.dtheta[0] = 30;
        sens.dtheta[1] = -20;
        sens.enc_pos[0] = (uint16_t)(2048u + k);
        sens.enc_pos[1] = 2050;
        sens.enc_speed[0] = 5;
        sens.enc_speed[1] = 0x405;
        sens.flags = OMB_IMU_FRESH | OMB_ENC_FRESH;
        GPIOR0 = 1;
        omb_core_step(&core, &sens, &out);
        GPIOR0 = 2;
        (void)omb_imu_angle_from_float(angle, &q);
        GPIOR0 = 3;
    }
    /* then 20 steps while the trapezoid ramps towards a commanded velocity on both axes
     * (every axis's reference and advance are formed again) */
    omb_core_set_velocity(&core, 1229, -410); /* 0.3 and -0.1 m/s, Q3.12 */
    for (k = 0; k < 20; k++) {
        sens.theta[0] = (int16_t)(100 + k);
        sens.enc_pos[0] = (uint16_t)(2068u + k);
        marked_step(4, 5);
    }
    /* the first step after arming: after moving, after a fault, after a disarm */
    for (k = 0; k < 16; k++) {
        uint8_t j;
        omb_core_set_velocity(&core, (int16_t)(k * 100), (int16_t)(-(int16_t)k * 30));
        for (j = 0; j < 5; j++) {
            sensors(core.vel_ref[0], core.vel_ref[1]);
            if (k % 4u == 1u && j == 4u) {
                sens.theta[1] = -4000; /* a fall */
            }
            omb_core_step(&core, &sens, &out);
        }
        if (k % 4u == 2u) {
            omb_core_disarm(&core);
        }
        omb_core_arm(&core);
        sensors(0, 0);
        marked_step(6, 7);
    }
    trajectory(8, 9);
    stress(32, 33);
    /* gains set on the board (firmware/app/params.h): every nonzero gain of the law and
     * the PI changed by about 10 %, the limits the defaults: the gains step */
    omb_config_default(&cfg);
    for (k = 0; k < 8u; k++) {
        cfg.gain[0][k] = (int16_t)(cfg.gain[0][k] - cfg.gain[0][k] / 10);
        cfg.gain[1][k] = (int16_t)(cfg.gain[1][k] + cfg.gain[1][k] / 10);
    }
    cfg.pi_kp[0] = (int16_t)(cfg.pi_kp[0] + 100);
    cfg.pi_ki[1] = (int16_t)(cfg.pi_ki[1] + 3);
    configure(&cfg);
    trajectory(34, 35);
    stress(36, 37);
    cfg.fall_limit = (int16_t)(cfg.fall_limit - 100); /* and a limit: the parameters' step */
    configure(&cfg);
    stress(38, 39);
    /* every parameter away from its default, at the far end of its range where that costs
     * most (firmware/app/params.c): the law's own-axis gains halved (the off-block ones are
     * 0, the only value the board takes), a mirrored motor, the differenced speed; then
     * (42, 43) own-axis gains at the ends of their range (rows beyond 2^16: the saturating
     * terms saturate), the other motor mirrored, the servo's speed */
    for (k = 0; k < 8u; k++) {
        cfg.gain[0][k] = (int16_t)(k & 1u ? 0 : cfg.gain[0][k] / 2);
        cfg.gain[1][k] = (int16_t)(k & 1u ? cfg.gain[1][k] : 0);
    }
    cfg.corr_max = 12868;
    cfg.vel_max[0] = cfg.vel_max[1] = OMB_VEL_BOUND;
    cfg.acc_step[0] = cfg.acc_step[1] = 300;
    cfg.torque_limit = 1000;
    cfg.fall_limit = 12868;
    cfg.imu_stale_limit = cfg.enc_stale_limit = 125;
    cfg.motor_dir[0] = -1;
    cfg.speed_from_servo = 0;
    configure(&cfg);
    stress(40, 41);
    for (k = 0; k < 8u; k++) {
        cfg.gain[0][k] = (int16_t)(k & 1u ? 0 : (k % 3u ? 32767 : -32767));
        cfg.gain[1][k] = (int16_t)(k & 1u ? (k % 3u ? 30000 : -20000) : 0);
    }
    cfg.motor_dir[0] = 1;
    cfg.motor_dir[1] = -1;
    cfg.speed_from_servo = 1;
    configure(&cfg);
    stress(42, 43);
    omb_config_default(&cfg);
    cfg.pi_kp[0] = cfg.pi_kp[1] = 0;
    cfg.pi_ki[0] = cfg.pi_ki[1] = 0;
    configure(&cfg);
    trajectory(30, 31);
    cli();
    sleep_cpu();
    return 0;
}
