/* Float -> fixed conversion at the IMU boundary (see imu_input.h). */
#include "core/imu_input.h"

#include <string.h>

#include "core/fixed.h" /* OMB_ANGLE_FRAC, OMB_BRATE_FRAC */

/* m >> n for a run-time n <= 31: the whole bytes first (register moves on the AVR), then at
 * most 7 single-bit shifts, instead of a loop of n 32-bit shifts (7 cycles each). */
static uint32_t shr_var(uint32_t m, uint8_t n)
{
    if (n >= 16u) {
        m >>= 16;
        n = (uint8_t)(n - 16u);
    }
    if (n >= 8u) {
        m >>= 8;
        n = (uint8_t)(n - 8u);
    }
    return m >> n;
}

/*
 * Straight from the IEEE-754 binary32 fields, in integers: the value is
 * (-1)^sign x 1.mantissa x 2^(exponent - 127), so v x 2^frac is the 24-bit significand
 * m = 2^23 + mantissa times 2^(exponent - 150 + frac). No float arithmetic: on the
 * ATmega2560 avr-libc's software float took ~919 cycles for this conversion (four of them
 * per IMU sample, on the path from the IMU packet to the torque command), the integer way
 * ~100. The result is exact: rounded half away from zero from the float's exact value.
 */
uint8_t omb_fix16_from_float(float v, uint8_t frac, int16_t *out)
{
    uint32_t bits;
    uint32_t m;
    uint8_t exponent;
    int16_t sh;
    uint8_t negative;
    memcpy(&bits, &v, sizeof(bits)); /* float is IEEE-754 binary32 on both targets */
    exponent = (uint8_t)((bits >> 23) & 0xFFu);
    negative = (uint8_t)(bits >> 31);
    if (exponent == 0xFFu) {
        return OMB_FIX_REJECTED; /* infinity or NaN: *out untouched */
    }
    if (frac > 14u) {
        frac = 14u;
    }
    /* |v x 2^frac| = m x 2^sh; zero and subnormals (exponent 0) are below 2^-126: 0 */
    m = (bits & UINT32_C(0x7FFFFF)) | UINT32_C(0x800000);
    sh = (int16_t)((int16_t)exponent - 150 + (int16_t)frac);
    if (exponent == 0u || sh < -24) {
        m = 0; /* below 0.5 (m < 2^24): rounds to 0 */
    } else if (sh > -8) {
        m = UINT32_C(0x10000); /* at least 2^23 x 2^-7 = 65536: saturated below */
    } else {
        /* round half up on the magnitude: ((m >> (n - 1)) + 1) >> 1, n = -sh in 8..24 */
        m = (shr_var(m, (uint8_t)(-sh - 1)) + 1u) >> 1;
    }
    if (negative) {
        if (m > UINT32_C(32768)) {
            *out = INT16_MIN;
            return OMB_FIX_SATURATED;
        }
        *out = (int16_t)-(int32_t)m;
    } else {
        if (m > UINT32_C(32767)) {
            *out = INT16_MAX;
            return OMB_FIX_SATURATED;
        }
        *out = (int16_t)m;
    }
    return OMB_FIX_OK;
}

uint8_t omb_imu_angle_from_float(float rad, int16_t *out)
{
    return omb_fix16_from_float(rad, OMB_ANGLE_FRAC, out);
}

uint8_t omb_imu_rate_from_float(float rad_s, int16_t *out)
{
    return omb_fix16_from_float(rad_s, OMB_BRATE_FRAC, out);
}
