/* Float -> fixed conversion at the IMU boundary (see imu_input.h). */
#include "core/imu_input.h"

#include "core/fixed.h"

uint8_t omb_fix16_from_float(float v, uint8_t frac, int16_t *out)
{
    float scaled;
    int32_t r;
    /* NaN and +-infinity: v - v is 0 for every finite v and NaN otherwise (IEEE-754;
     * this code is never built with -ffast-math) */
    if (!(v - v == 0.0f)) {
        return OMB_FIX_REJECTED;
    }
    if (frac > 14u) {
        frac = 14u;
    }
    /* multiplying by a power of two is exact in IEEE-754 (no rounding difference between
     * x86_64 SSE and avr-libc's software float) unless it overflows, which the range test
     * below catches before any conversion to an integer (an out-of-range conversion would be
     * undefined behaviour) */
    scaled = v * (float)((int32_t)1 << frac);
    if (scaled >= 32767.0f) {
        *out = INT16_MAX;
        return scaled >= 32767.5f ? OMB_FIX_SATURATED : OMB_FIX_OK;
    }
    if (scaled <= -32768.0f) {
        *out = INT16_MIN;
        return scaled < -32768.5f ? OMB_FIX_SATURATED : OMB_FIX_OK;
    }
    r = (int32_t)(scaled >= 0.0f ? scaled + 0.5f : scaled - 0.5f); /* |.| < 32768.5 */
    *out = omb_sat16(r);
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
