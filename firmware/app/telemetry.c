/* The telemetry frame builder: see telemetry.h and docs/telemetry.md for the layout. */
#include "app/telemetry.h"

static uint8_t *put8(uint8_t *p, uint8_t v)
{
    *p = v;
    return p + 1;
}

static uint8_t *put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}

static uint8_t *put32(uint8_t *p, uint32_t v)
{
    p = put16(p, (uint16_t)(v & 0xFFFFu));
    return put16(p, (uint16_t)(v >> 16));
}

static uint16_t sat16(uint32_t v)
{
    return v > 0xFFFFu ? (uint16_t)0xFFFFu : (uint16_t)v;
}

uint8_t app_telemetry_frame(const app_t *a, uint8_t flags, uint32_t t_us, uint8_t *out,
                            uint8_t cap)
{
    uint8_t *p = out;
    uint16_t ck;
    uint8_t i;

    if (cap < APP_TELEM_FRAME) return 0;
    p = put8(p, APP_TELEM_SYNC1);
    p = put8(p, APP_TELEM_SYNC2);
    p = put8(p, APP_TELEM_LEN);
    p = put8(p, APP_TELEM_VERSION);
    p = put16(p, a->seq);
    p = put32(p, t_us);
    for (i = 0; i < 2; i++) p = put16(p, (uint16_t)a->sens.theta[i]);
    for (i = 0; i < 2; i++) p = put16(p, (uint16_t)a->sens.dtheta[i]);
    for (i = 0; i < 2; i++) p = put16(p, a->sens.enc_pos[i]);
    for (i = 0; i < 2; i++) p = put16(p, a->sens.enc_speed[i]);
    for (i = 0; i < 2; i++) p = put16(p, a->out.goal_torque[i]);
    for (i = 0; i < 2; i++) p = put16(p, (uint16_t)a->out.u[i]);
    p = put8(p, flags);
    p = put8(p, a->state);
    /* boot progress: IMU step in bits 5..7, Dynamixel step in bits 0..4 */
    p = put8(p, (uint8_t)(((a->imu.step & 0x07u) << 5) | (a->bus.step & 0x1Fu)));
    p = put8(p, a->core.mode);
    p = put8(p, a->core.fault);
    p = put8(p, a->fault);
    p = put8(p, a->fault_id);
    p = put8(p, a->fault_info);
    p = put8(p, a->servo_error[0]);
    p = put8(p, a->servo_error[1]);
    /* Dynamixel link */
    p = put16(p, sat16(a->dxl.n_checksum_errors));
    p = put16(p, sat16(a->dxl.n_length_errors + a->dxl.n_overflow_errors +
                       a->dxl.n_header_errors + a->dxl.n_truncated_errors +
                       a->cnt.dxl_unexpected));
    for (i = 0; i < 2; i++) p = put16(p, a->cnt.dxl_timeouts[i]);
    for (i = 0; i < 2; i++) p = put16(p, a->cnt.servo_errors[i]);
    /* IMU link */
    p = put16(p, sat16(a->mip.n_checksum_errors));
    p = put16(p, sat16(a->mip.n_overflow_errors + a->mip.n_field_errors +
                       a->mip.n_truncated_errors));
    p = put16(p, a->cnt.imu_timeouts);
    p = put16(p, sat16(a->mip.n_nacks));
    p = put16(p, a->cnt.imu_rejected);
    p = put16(p, a->cnt.imu_missed);
    p = put16(p, a->cnt.tx_dropped);
    ck = mip_checksum(out, (uint16_t)(p - out));
    p = put8(p, (uint8_t)(ck >> 8));
    p = put8(p, (uint8_t)(ck & 0xFFu));
    return (uint8_t)(p - out);
}
