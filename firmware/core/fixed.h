/*
 * Fixed-point scheme of the OmBURo controller core (see docs/fixed-point.md).
 *
 * Every signal is a 16-bit two's-complement integer with a fixed binary point; products are
 * formed in 32 bits (int16 x int16 always fits: |p| <= 2^30) and accumulated in 32 bits
 * with saturation. No int64, no float, no signed overflow, no shift of a negative value:
 * scaling down by 2^s goes through an offset-binary unsigned shift (omb_shr_round32), which
 * is defined arithmetic and the same on gcc/x86_64 and avr-gcc (16-bit int).
 *
 *   signal                         type   LSB            range        why it is enough
 *   theta, theta_corr (angle)      int16  2^-13 rad      +-4 rad      fall limit is < 1 rad
 *   dtheta (body rate)             int16  2^-11 rad/s    +-16 rad/s   GX4-25 gyro: +-5.2 rad/s
 *   dphi, psidot_ref, motor w      int16  2^-8  rad/s    +-128 rad/s  |dphi2| <= 2 n w_max ~ 63
 *   velocity vx, vy                int16  2^-12 m/s      +-8 m/s      MX-64: R w_max ~ 0.8 m/s
 *   u, tau (torque)                int16  2^-10 N m      +-32 N m     |tau| <= 6.5 N m (limit)
 *   position error e (phi counts)  int32  2^-8 count     +-2^23 cnt   clamped to the PI range
 *   gain k (u per state LSB)       int16  2^-G           design-chosen G (gains_generated.h)
 */
#ifndef OMBURO_CORE_FIXED_H
#define OMBURO_CORE_FIXED_H

#include <stdint.h>

/* The helpers below are meant to vanish into their callers: on the ATmega2560 a call with
 * a shift count in a register becomes a loop of 32-bit single-bit shifts (no barrel
 * shifter), while inlined with a constant count the shift is a few byte moves. avr-gcc's
 * -Os would otherwise keep them as calls (measured: tests/bench/bench_avr_step.py). */
#if defined(__GNUC__)
#define OMB_INLINE static inline __attribute__((always_inline))
#else
#define OMB_INLINE static inline
#endif

#define OMB_ANGLE_FRAC 13 /* theta: Q2.13 rad */
#define OMB_BRATE_FRAC 11 /* dtheta: Q4.11 rad/s */
#define OMB_WRATE_FRAC 8  /* dphi, psidot: Q7.8 rad/s */
#define OMB_VEL_FRAC 12   /* v: Q3.12 m/s */
#define OMB_TORQUE_FRAC 10 /* u, tau: Q5.10 N m */

OMB_INLINE int16_t omb_sat16(int32_t v)
{
    if (v > INT16_MAX) {
        return INT16_MAX;
    }
    if (v < INT16_MIN) {
        return INT16_MIN;
    }
    return (int16_t)v;
}

OMB_INLINE int32_t omb_clamp32(int32_t v, int32_t lo, int32_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

OMB_INLINE int16_t omb_clamp16(int16_t v, int16_t lo, int16_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* a + b, saturated to int32 (no signed overflow: the test happens before the add). */
OMB_INLINE int32_t omb_add_sat32(int32_t a, int32_t b)
{
    if (b > 0 && a > INT32_MAX - b) {
        return INT32_MAX;
    }
    if (b < 0 && a < INT32_MIN - b) {
        return INT32_MIN;
    }
    return a + b;
}

/* a + b, saturated to int16. */
OMB_INLINE int16_t omb_add_sat16(int16_t a, int16_t b)
{
    return omb_sat16((int32_t)a + (int32_t)b);
}

/* a - b, saturated to int16. */
OMB_INLINE int16_t omb_sub_sat16(int16_t a, int16_t b)
{
    return omb_sat16((int32_t)a - (int32_t)b);
}

/* The full 32-bit product of two int16 (exact: |a b| <= 2^30). */
OMB_INLINE int32_t omb_mul16(int16_t a, int16_t b)
{
    return (int32_t)a * (int32_t)b;
}

/* acc + a b, saturated (multiply-accumulate). */
OMB_INLINE int32_t omb_mac_sat(int32_t acc, int16_t a, int16_t b)
{
    return omb_add_sat32(acc, omb_mul16(a, b));
}

/*
 * round(v / 2^s), ties towards +infinity, for 1 <= s <= 30, without shifting a negative
 * value: v + 2^31 (computed modulo 2^32 in uint32, i.e. offset binary) is non-negative,
 * shifted right, and the offset 2^(31-s) removed again. The rounding half is added in the
 * unsigned domain; near INT32_MAX that addition could carry out, so it is clamped first.
 * The result always fits in int32 (|v / 2^s| < 2^30).
 */
OMB_INLINE int32_t omb_shr_round32(int32_t v, uint8_t s)
{
    uint32_t off = (uint32_t)v ^ UINT32_C(0x80000000); /* == v + 2^31 as unsigned */
    uint32_t half = UINT32_C(1) << (s - 1u);
    if (off > UINT32_MAX - half) {
        off = UINT32_MAX - half;
    }
    off = (off + half) >> s;
    return (int32_t)off - (int32_t)(UINT32_C(0x80000000) >> s);
}

/* round(v / 2^s) saturated to int16. */
OMB_INLINE int16_t omb_shr_round_sat16(int32_t v, uint8_t s)
{
    return omb_sat16(omb_shr_round32(v, s));
}

/* |v| as uint16 (INT16_MIN gives 32768, no overflow). */
OMB_INLINE uint16_t omb_abs16(int16_t v)
{
    return v < 0 ? (uint16_t)(-(int32_t)v) : (uint16_t)v;
}

#endif
