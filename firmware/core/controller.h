/*
 * OmBURo balance controller core: LQR + reference feedforward + PI bias compensator
 * (paper, Section IV, eq. 8-12), trapezoidal velocity references, torque mapping to the
 * MX-64 goal-torque register, and a supervisor. Portable C99, fixed point (fixed.h), no
 * float, no globals, no allocation: everything lives in one omb_core_t the caller owns.
 *
 * Signal formats (fixed.h, docs/fixed-point.md): theta Q2.13 rad, dtheta Q4.11 rad/s,
 * dphi / psidot Q7.8 rad/s, v Q3.12 m/s, u / tau Q5.10 N m.
 *
 * Sign convention, in one place (omb_servo_to_beta / omb_beta_to_servo in controller.c):
 * a servo turning counter-clockwise (Dynamixel: present position counts increasing, speed
 * and goal-torque bit 10 clear) turns its motor angle beta_i positive when
 * cfg.motor_dir[i] = +1; a mounting that turns the other way is cfg.motor_dir[i] = -1.
 * Kinematics (eq. 1): phi1 = beta1, phi2 = n (beta1 + beta2); torques tau = T^T u with
 * T = [[1, 0], [n, n]]: tau1 = u1 + n u2, tau2 = n u2.
 *
 * Step (every 8 ms, 125 Hz):
 *   1. sensor ages; encoder unwrap (12-bit present position -> multi-turn count)
 *   2. supervisor: fall (|theta| > fall_limit) or stale (age > limit) -> torque off, fault
 *   3. trapezoid: v_ref moves towards v_cmd by at most acc_step per period
 *   4. psidot_ref = [v_ref_x / R, v_ref_y / r] (J^-1 at upright)
 *   5. position error (eq. 2, encoders): e += psidot_ref dt - dphi dt (phi counts)
 *   6. PI: theta_corr = kp e + sum(ki e), clamped, with anti-windup
 *   7. x = [theta - theta_corr, dtheta, dphi]; u = -K x + H psidot_ref
 *   8. tau = T^T u -> goal torque (sign + magnitude), saturated at torque_limit
 *   9. held body (a hand or a stand, the wheel free): zero torque, PI restarted, until the
 *      body moves (controller.c, held_body; docs/controller.md "A held start")
 */
#ifndef OMBURO_CORE_CONTROLLER_H
#define OMBURO_CORE_CONTROLLER_H

#include <stdint.h>

#include "options.h" /* OMB_SPEED_OBSERVER */

// @cffi-begin
enum {
    OMB_NX = 6,         /* theta1, theta2, dtheta1, dtheta2, dphi1, dphi2 */
    OMB_NU = 2,         /* u1, u2 */
    OMB_NG = 8,         /* gain columns: 6 states (-K) then 2 psidot_ref (H) */
    OMB_GOAL_CW = 0x400 /* goal torque / present speed: bit 10 = clockwise */
};

enum omb_mode { OMB_MODE_DISARMED = 0, OMB_MODE_RUNNING = 1, OMB_MODE_FAULT = 2 };

enum omb_fault {
    OMB_FAULT_NONE = 0,
    OMB_FAULT_FALL_PITCH = 1, /* |theta1| > fall_limit */
    OMB_FAULT_FALL_ROLL = 2,  /* |theta2| > fall_limit */
    OMB_FAULT_IMU_STALE = 3,  /* no IMU sample for more than imu_stale_limit periods */
    OMB_FAULT_ENC_STALE = 4   /* no encoder reading for more than enc_stale_limit periods */
};

enum omb_sensor_flags { OMB_IMU_FRESH = 1, OMB_ENC_FRESH = 2 };

/* The largest |vel_max| (Q3.12 m/s: 2 m/s) the parameters' step bounds its reference
 * arithmetic by, and the parameters' limit (firmware/app/params.c): any velocity limit a
 * parameter can set keeps that step. */
enum { OMB_VEL_BOUND = 8192 };

/* How a row of the law is summed (omb_core_t.law_form, found by omb_core_configure):
 * the other axis's gains all zero and sum_j |g_j| < 2^16 (four products, plain sum),
 * sum_j |g_j| < 2^16 (eight products, plain sum), or any gains (saturating sum). */
enum omb_law_form { OMB_LAW_OWN_AXIS = 0, OMB_LAW_PLAIN = 1, OMB_LAW_SATURATING = 2 };

/* Tunable at run time, through omb_core_configure only (which derives what the step needs
 * from it); omb_core_init stores the defaults of gains_generated.h (omb_config_default). */
typedef struct {
    int16_t gain[2][8];      /* [-K | H], u LSB per x LSB, times 2^OMB_GAIN_FRAC */
    int16_t pi_kp[2];        /* theta_corr LSB per position-error LSB, times 2^OMB_PI_P_FRAC */
    int16_t pi_ki[2];        /* per period (dt folded in), times 2^OMB_PI_I_FRAC */
    int16_t corr_max;        /* |theta_corr| limit, Q2.13 rad */
    int16_t vel_max[2];      /* |v_cmd| limit, Q3.12 m/s */
    int16_t acc_step[2];     /* trapezoid: |dv_ref| per period, Q3.12 m/s */
    int16_t torque_limit;    /* goal-torque units (4.5 mA), <= 1023 */
    int16_t fall_limit;      /* Q2.13 rad */
    uint8_t imu_stale_limit; /* periods */
    uint8_t enc_stale_limit; /* periods */
    int8_t motor_dir[2];     /* +1: servo CCW = +beta; -1: mirrored mounting */
    uint8_t speed_from_servo; /* 1: present speed (addr 38); 0: differenced position */
} omb_config_t;

typedef struct {
    int16_t theta[2];     /* pitch, roll, Q2.13 rad (omb_imu_angle_from_float) */
    int16_t dtheta[2];    /* Q4.11 rad/s (omb_imu_rate_from_float) */
    uint16_t enc_pos[2];  /* MX-64 present position (addr 36), 0..4095 */
    uint16_t enc_speed[2]; /* MX-64 present speed (addr 38), bit 10 = CW */
    uint8_t flags;        /* OMB_IMU_FRESH | OMB_ENC_FRESH for samples new this period */
} omb_sensors_t;

typedef struct {
    uint16_t goal_torque[2]; /* MX-64 goal torque words (addr 71), servo 1 and 2 */
    int16_t u[2];            /* generalized forces, Q5.10 N m (before motor saturation) */
    int16_t tau[2];          /* motor torques after saturation, Q5.10 N m */
    uint8_t torque_on;       /* 0: write goal torque 0 (or torque disable) */
    uint8_t fault;           /* enum omb_fault */
    uint8_t mode;            /* enum omb_mode */
} omb_output_t;

/* The motor-speed observer's state (estimator.c; used when firmware/options.h sets
 * OMB_SPEED_OBSERVER): the predicted motor speeds (rad/s), positions (rad) and unknown
 * torques, and the
 * period's body state and motor torques the next prediction starts from */
typedef struct {
    float w[2];
    float q[2];
    float d[2];        /* the motor torques the model does not know, N m */
    int16_t theta[2];  /* Q2.13 */
    int16_t dtheta[2]; /* Q4.11 */
    int16_t tau[2];    /* Q5.10 N m */
    uint8_t valid;     /* 0: the next reading starts it */
} omb_est_t;

typedef struct {
    uint8_t mode;
    uint8_t fault;
    uint8_t imu_age;          /* periods since the last IMU sample (saturates at 255) */
    uint8_t enc_age;          /* periods since the last encoder reading */
    uint8_t enc_valid;        /* 0 until the first reading after reset/arm */
    uint16_t enc_raw[2];      /* last present position */
    int32_t enc_count[2];     /* unwrapped beta counts (4096 per revolution) */
    int16_t enc_delta[2];     /* beta counts moved in the last period, |.| <= 2048 */
    int32_t pos_err[2];       /* phi position error (reference - measured), 2^-8 counts */
    int32_t pi_iterm[2];      /* integral term, theta_corr LSB times 2^OMB_PI_I_FRAC */
    int16_t theta_corr[2];    /* PI output, Q2.13 rad */
    int16_t vel_cmd[2];       /* commanded velocity, Q3.12 m/s */
    int16_t vel_ref[2];       /* trapezoid output, Q3.12 m/s */
    int16_t psidot_ref[2];    /* Q7.8 rad/s */
    int16_t w[2];             /* motor speeds beta-dot, Q7.8 rad/s */
    uint8_t held;             /* periods the held-body signature has lasted; at
                               * OMB_HELD_PERIODS the body is taken as held (controller.c) */
    uint8_t jump_dir;         /* held check: the last period's change of each motor's advance
                               * (bit 2i up, 2i + 1 down; controller.c advance_dir) */
    int16_t x[6];             /* state used in the last law evaluation */
    int32_t ref_adv[2];       /* psidot_ref's phi advance per period, 2^-8 counts (eq. 2) */
    uint8_t vel_settled;      /* bit i: vel_ref[i] == vel_cmd[i] after the last trapezoid */
    uint8_t cfg_const;        /* 1: cfg equals the defaults, the step has them as constants */
    uint8_t cfg_gains;        /* 1 (cfg_const 0): cfg differs from the defaults only in gains
                                 (the law's, the PI's), each row of the law of its own axis
                                 (OMB_LAW_OWN_AXIS): the step reads those and has the rest as
                                 constants (controller.c) */
    uint8_t cfg_bounded;      /* 1 (cfg_const, cfg_gains 0): 0 <= vel_max <= OMB_VEL_BOUND,
                                 acc_step >= 0, the velocities within it, fall_limit and
                                 corr_max in 0..2^14 - 1, each row of the law of its own
                                 axis: the step that reads cfg, its arithmetic bounded by
                                 them (controller.c) */
    /* Derived from cfg by omb_core_configure, for the steps that read cfg (controller.c) */
    uint8_t law_form[2];      /* per row of the law: how its sum is formed (enum omb_law_form) */
    uint8_t acc_neg;          /* bit i: acc_step[i] < 0 */
    int16_t torque_lim;       /* torque_limit clamped to 0..1023 (goal torque: 10 bits) */
    int16_t tau_above;        /* torques above this give more than torque_lim goal units */
    int16_t tau_below;        /* ... below this less than -torque_lim (controller.c) */
    int32_t pi_ilim;          /* the PI integral's limit from corr_max (pi_integral_limit) */
    uint8_t bounded_copy;     /* the bounded step's copy: bit 0 motor_dir[0] < 0, bit 1
                                 motor_dir[1] < 0, bit 2 speed_from_servo (controller.c) */
    void (*bounded_step)(void); /* that copy's function (controller.c omb_core_step casts it
                                   back to its type), so that the step calls it at once */
    int16_t acc_lim[2];       /* acc_step at most 2 OMB_VEL_BOUND (the bounded step's ramp:
                                 controller.c ramp_axis) */
    /* Last: the step with the defaults as constants (the firmware's) never reads it, so it
     * pushes no state away from the core pointer; on the AVR the state from mode to held is
     * within the 63-byte ldd reach of it, x and what follows beyond (controller.c checks
     * both at compile time) */
#if OMB_SPEED_OBSERVER || !defined(__AVR__)
    /* the motor-speed observer (estimator.c): in every host build, so that the layout is
     * the one cffi reads (host/firmware/build.py); on the AVR only with the observer on */
    omb_est_t est;
#endif
    omb_config_t cfg;         /* read only: change it with omb_core_configure */
} omb_core_t;

void omb_core_init(omb_core_t *c);   /* defaults from gains_generated.h, then reset */
void omb_config_default(omb_config_t *cfg); /* the defaults of gains_generated.h */
/* n bytes of the defaults from byte `offset` of omb_config_t (one field, without a copy of
 * the whole struct on the stack); nothing when they are not all inside it. */
void omb_config_default_bytes(uint8_t offset, uint8_t n, void *dst);
/* The one way to change the configuration: copies *cfg into c->cfg and derives what the
 * step needs (which kind of step runs: constants, gains, bounded, run time; controller.c); the state is kept, as
 * before a step. cfg may be &c->cfg itself, changed in place just before (the board's
 * parameters do so: firmware/app/app.c). */
void omb_core_configure(omb_core_t *c, const omb_config_t *cfg);
void omb_core_reset(omb_core_t *c);  /* dynamic state to zero, mode DISARMED; cfg kept */
void omb_core_arm(omb_core_t *c);    /* clear fault, restart PI/trapezoid, RUNNING */
void omb_core_disarm(omb_core_t *c); /* torque off, DISARMED */
void omb_core_set_velocity(omb_core_t *c, int16_t vx, int16_t vy); /* Q3.12, clamped */
void omb_core_step(omb_core_t *c, const omb_sensors_t *s, omb_output_t *out);
void omb_core_step_raw(omb_core_t *c, int16_t theta1, int16_t theta2, int16_t dtheta1,
                       int16_t dtheta2, uint16_t pos1, uint16_t pos2, uint16_t speed1,
                       uint16_t speed2, uint8_t flags, omb_output_t *out);

/* The law alone: u = gain [theta - corr, dtheta, dphi, psidot_ref] (step 7). */
void omb_law(const omb_config_t *cfg, const int16_t x[6], const int16_t theta_corr[2],
             const int16_t psidot_ref[2], int16_t u[2]);
/* Signed goal-torque units -> MX-64 word: magnitude (<= limit) | 0x400 when negative. */
uint16_t omb_goal_torque_word(int32_t units, int16_t limit);
/* MX-64 speed / goal-torque word -> signed units (bit 10 = CW = negative). */
int16_t omb_signmag_to_int(uint16_t word);
// @cffi-end

/* The motor-speed observer (estimator.c, docs/controller.md "The motor-speed observer"):
 * the law's motor speeds predicted from the commanded torques and the body's state and
 * corrected with Present Position, instead of Present Speed. A MEASUREMENT BUILD: float,
 * called only when firmware/options.h sets OMB_SPEED_OBSERVER to 1 (a host build; the AVR
 * build refuses it: a fixed-point form within the step's cycle budget is not written). */
void omb_est_reset(omb_est_t *e);
/* Corrects the last period's prediction with the unwrapped counts (when fresh: read one
 * period after the state they measure) and, when the design uses it, w_out's Present
 * Speed; predicts to now and writes the motor speeds to w_out (Q7.8 rad/s). */
void omb_est_update(omb_est_t *e, const int32_t count[2], uint8_t fresh, int16_t w_out[2]);
/* What the next prediction starts from: this period's body state and motor torques
 * (Q2.13, Q4.11, Q5.10). */
void omb_est_note(omb_est_t *e, const int16_t theta[2], const int16_t dtheta[2],
                  const int16_t tau[2]);

#endif
