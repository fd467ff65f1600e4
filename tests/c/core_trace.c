/* A long seeded trace of the core step, reduced to one digest (tests/firmware/test_core_trace.py).
 *
 * Random and edge sensors (angles, rates, encoder steps and wraps, speed words with any bits),
 * configurations (gains with zeros, PI gains, limits, acc_step and vel_max of any sign, motor
 * directions, the speed source, stale limits) and commands (arm, disarm, velocity) drive
 * omb_core_step; after every step each field of the core's state and output goes, value by
 * value (not its bytes: the layouts of gcc and avr-gcc differ), into an FNV-1a digest. The
 * test compares the digest on the host and the ATmega2560 and with the one recorded before
 * the step's cycles were cut (docs/avr.md): the same arithmetic, bit for bit.
 *
 * Configurations go through omb_core_configure. A quarter of the blocks keep the defaults,
 * which the step runs with as compiled-in constants; built with -DTRACE_RUNTIME_CONFIG the
 * step reads them from cfg instead (the way of every other configuration), and the digest
 * must be the same.
 */
#include "core/controller.h"
#include "vec_print.h"

#ifndef TRACE_STEPS
#define TRACE_STEPS 3000L
#endif

static uint32_t rng_state = 2463534242u;
static uint32_t digest = 2166136261u;

static uint32_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static void mix(uint32_t v, uint8_t bytes)
{
    uint8_t k;
    for (k = 0; k < bytes; k++) {
        digest = (digest ^ (uint8_t)(v >> (8u * k))) * 16777619u;
    }
}

static int16_t r16(uint8_t mode)
{
    static const int16_t edge[10] = {0, 1, -1, INT16_MAX, INT16_MIN, 32766, -32767, 1023, -1023,
                                     4096};
    switch (mode) {
    case 0:
        return (int16_t)(uint16_t)rnd();
    case 1:
        return (int16_t)((int32_t)(rnd() % 2001u) - 1000);
    case 2:
        return (int16_t)((int32_t)(rnd() % 65u) - 32);
    default:
        return edge[rnd() % 10u];
    }
}

static void random_config(omb_config_t *g, uint8_t mode)
{
    uint8_t i;
    uint8_t j;
    for (i = 0; i < 2; i++) {
        for (j = 0; j < 8; j++) {
            g->gain[i][j] = rnd() % 3u == 0 ? 0 : r16(mode == 3 ? 3 : (uint8_t)(rnd() % 3u));
        }
    }
    if (rnd() % 2u) {
        for (i = 0; i < 2; i++) {
            g->pi_kp[i] = r16((uint8_t)(rnd() % 4u));
            g->pi_ki[i] = r16((uint8_t)(rnd() % 4u));
            g->vel_max[i] = r16((uint8_t)(rnd() % 4u));
            g->acc_step[i] = r16((uint8_t)(rnd() % 4u));
        }
    }
    if (rnd() % 2u) {
        g->corr_max = r16((uint8_t)(rnd() % 4u));
        g->torque_limit = r16((uint8_t)(rnd() % 4u));
        g->fall_limit = r16((uint8_t)(rnd() % 4u));
    }
    if (rnd() % 3u == 0) {
        g->motor_dir[0] = (int8_t)(rnd() % 2u ? 1 : -1);
        g->motor_dir[1] = (int8_t)(rnd() % 2u ? 1 : -1);
    }
    if (rnd() % 3u == 0) {
        g->speed_from_servo = (uint8_t)(rnd() % 2u);
    }
    if (rnd() % 4u == 0) {
        g->imu_stale_limit = (uint8_t)rnd();
        g->enc_stale_limit = (uint8_t)rnd();
    }
}

static void mix_state(const omb_core_t *c, const omb_output_t *o)
{
    uint8_t i;
    mix(c->mode, 1);
    mix(c->fault, 1);
    mix(c->imu_age, 1);
    mix(c->enc_age, 1);
    mix(c->enc_valid, 1);
    mix(c->held, 1);
    for (i = 0; i < 2; i++) {
        mix(c->enc_raw[i], 2);
        mix((uint32_t)c->enc_count[i], 4);
        mix((uint16_t)c->enc_delta[i], 2);
        mix((uint32_t)c->pos_err[i], 4);
        mix((uint32_t)c->pi_iterm[i], 4);
        mix((uint16_t)c->theta_corr[i], 2);
        mix((uint16_t)c->vel_cmd[i], 2);
        mix((uint16_t)c->vel_ref[i], 2);
        mix((uint16_t)c->psidot_ref[i], 2);
        mix((uint16_t)c->w[i], 2);
        mix(o->goal_torque[i], 2);
        mix((uint16_t)o->u[i], 2);
        mix((uint16_t)o->tau[i], 2);
    }
    for (i = 0; i < 6; i++) {
        mix((uint16_t)c->x[i], 2);
    }
    mix(o->torque_on, 1);
    mix(o->fault, 1);
    mix(o->mode, 1);
}

static omb_core_t core;

int main(void)
{
    omb_output_t out;
    omb_sensors_t s;
    long n;
    vp_init();
    for (n = 0; n < TRACE_STEPS; n++) {
        uint32_t r;
        uint8_t m;
        if (n % 200 == 0) {
            uint8_t mode = (uint8_t)(rnd() % 4u);
            omb_core_init(&core);
            if (mode != 0) {
                omb_config_t g = core.cfg;
                random_config(&g, mode);
                omb_core_configure(&core, &g);
            }
#ifdef TRACE_RUNTIME_CONFIG
            core.cfg_const = 0; /* the defaults too read from cfg, not as constants */
#endif
            omb_core_arm(&core);
        }
        r = rnd() % 1000u;
        if (r < 5u) {
            omb_core_arm(&core);
        } else if (r < 7u) {
            omb_core_disarm(&core);
        } else if (r < 60u) {
            int16_t vx = r16((uint8_t)(rnd() % 4u));
            int16_t vy = r16((uint8_t)(rnd() % 4u));
            omb_core_set_velocity(&core, vx, vy);
        }
        m = (uint8_t)(rnd() % 4u);
        s.theta[0] = r16(m);
        s.theta[1] = r16(m);
        s.dtheta[0] = r16(m);
        s.dtheta[1] = r16(m);
        for (r = 0; r < 2u; r++) {
            /* mostly a step of up to +-32 (or +-1920) counts from the last reading, else any */
            int16_t step = (int16_t)(r16(2) * (rnd() % 2u ? 1 : 60));
            s.enc_pos[r] = (uint16_t)(rnd() % 3u ? (uint16_t)(core.enc_raw[r] + (uint16_t)step)
                                                 : (uint16_t)rnd());
            s.enc_speed[r] = (uint16_t)(rnd() % 2u ? (rnd() & 0x7ffu) : rnd());
        }
        s.flags = (uint8_t)(rnd() % 8u ? 3u : rnd());
        omb_core_step(&core, &s, &out);
        mix_state(&core, &out);
    }
    vp_hex((uint32_t)TRACE_STEPS, 8);
    vp_char(' ');
    vp_hex(digest, 8);
    vp_char('\n');
    vp_end();
    return 0;
}
