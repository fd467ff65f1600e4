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

/* The Q formats: their one definition. Python reads them through the cffi extension
 * (host/firmware/facts.py), so a change here reaches every Python module that converts. */
// @cffi-begin
#define OMB_ANGLE_FRAC 13 /* theta: Q2.13 rad */
#define OMB_BRATE_FRAC 11 /* dtheta: Q4.11 rad/s */
#define OMB_WRATE_FRAC 8  /* dphi, psidot: Q7.8 rad/s */
#define OMB_VEL_FRAC 12   /* v: Q3.12 m/s */
#define OMB_TORQUE_FRAC 10 /* u, tau: Q5.10 N m */
// @cffi-end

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

/* a + b and a - b, saturated to int16. On the AVR: the 16-bit add (sub, sbc) and a branch
 * on the overflow flag V, 4 cycles when nothing saturates; on overflow the wrapped result's
 * sign is the opposite of a's, so a negative wrapped sum means a >= 0: INT16_MAX, else
 * INT16_MIN (avr-gcc 5.4's code for __builtin_add_overflow compares the operands instead,
 * about 20 cycles). GCC (5 and later) and clang elsewhere: checked arithmetic built in;
 * other compilers the 32-bit form. Equal results (tests/c/fixed_props.c, every edge pair). */
#if defined(__AVR__) && !defined(OMB_PORTABLE_SAT16)
OMB_INLINE int16_t omb_add_sat16(int16_t a, int16_t b)
{
    int16_t r = a;
    __asm__("add %A[r], %A[b]"   "\n\t"
            "adc %B[r], %B[b]"   "\n\t"
            "brvc 1f"            "\n\t"
            "bst %B[r], 7"       "\n\t" /* T: the wrapped sign, set when a >= 0 */
            "ldi %A[r], 0xff"    "\n\t"
            "ldi %B[r], 0x7f"    "\n\t"
            "brts 1f"            "\n\t"
            "ldi %A[r], 0x00"    "\n\t"
            "ldi %B[r], 0x80"    "\n"
            "1:"
            : [r] "+d"(r)
            : [b] "r"(b));
    return r;
}

OMB_INLINE int16_t omb_sub_sat16(int16_t a, int16_t b)
{
    int16_t r = a;
    __asm__("sub %A[r], %A[b]"   "\n\t"
            "sbc %B[r], %B[b]"   "\n\t"
            "brvc 1f"            "\n\t"
            "bst %B[r], 7"       "\n\t"
            "ldi %A[r], 0xff"    "\n\t"
            "ldi %B[r], 0x7f"    "\n\t"
            "brts 1f"            "\n\t"
            "ldi %A[r], 0x00"    "\n\t"
            "ldi %B[r], 0x80"    "\n"
            "1:"
            : [r] "+d"(r)
            : [b] "r"(b));
    return r;
}
#elif defined(__GNUC__) && (__GNUC__ >= 5 || defined(__clang__))
OMB_INLINE int16_t omb_add_sat16(int16_t a, int16_t b)
{
    int16_t r;
    if (__builtin_add_overflow(a, b, &r)) {
        return a < 0 ? INT16_MIN : INT16_MAX;
    }
    return r;
}

OMB_INLINE int16_t omb_sub_sat16(int16_t a, int16_t b)
{
    int16_t r;
    if (__builtin_sub_overflow(a, b, &r)) {
        return a < 0 ? INT16_MIN : INT16_MAX;
    }
    return r;
}
#else
OMB_INLINE int16_t omb_add_sat16(int16_t a, int16_t b)
{
    return omb_sat16((int32_t)a + (int32_t)b);
}

OMB_INLINE int16_t omb_sub_sat16(int16_t a, int16_t b)
{
    return omb_sat16((int32_t)a - (int32_t)b);
}
#endif

/* The full 32-bit product of two int16 (exact: |a b| <= 2^30).
 *
 * On the ATmega2560 avr-gcc makes every such product a call of libgcc's __mulhisi3, which
 * calls __umulhisi3 in turn: about 55 cycles, most of them in two call/ret pairs (5 cycles
 * each with the 2560's 3-byte return address). The law needs ~20 products per step, so there
 * the product is the textbook sequence of Atmel's application note AVR201 ("Using the AVR
 * hardware multiplier", muls16x16_32) inline: four 2-cycle multiplies, ~20 cycles. The same
 * 32-bit result as the C expression, bit for bit (tests/firmware/test_core_avr.py and
 * tests/firmware/test_fixed_props.py run both and compare). -DOMB_PORTABLE_MUL keeps the C. */
#if defined(__AVR__) && defined(__AVR_HAVE_MUL__) && !defined(OMB_PORTABLE_MUL)
/* the product a b into p, operands named a, b, p and z (a zero register of its own: r1 holds
 * the multiplies' high bytes); r1 is not zero after it */
#define OMB_AVR201_MUL16                                                                      \
    "clr %[z]"                    "\n\t"                                                      \
    "mul %A[a], %A[b]"            "\n\t" /* aL bL, unsigned: bytes 0-1 */                     \
    "movw %A[p], r0"              "\n\t"                                                      \
    "muls %B[a], %B[b]"           "\n\t" /* aH bH, signed: bytes 2-3 */                       \
    "movw %C[p], r0"              "\n\t"                                                      \
    "mulsu %B[b], %A[a]"          "\n\t" /* bH aL, signed x unsigned: bytes 1-3 */            \
    "sbc %D[p], %[z]"             "\n\t" /* C = sign of the partial product */                \
    "add %B[p], r0"               "\n\t"                                                      \
    "adc %C[p], r1"               "\n\t"                                                      \
    "adc %D[p], %[z]"             "\n\t"                                                      \
    "mulsu %B[a], %A[b]"          "\n\t" /* aH bL */                                          \
    "sbc %D[p], %[z]"             "\n\t"                                                      \
    "add %B[p], r0"               "\n\t"                                                      \
    "adc %C[p], r1"               "\n\t"                                                      \
    "adc %D[p], %[z]"             "\n\t"
OMB_INLINE int32_t omb_mul16(int16_t a, int16_t b)
{
    int32_t p;
    uint8_t zero;
    __asm__(OMB_AVR201_MUL16
            "clr r1"                      /* avr-gcc's zero register */
            : [p] "=&r"(p), [z] "=&r"(zero)
            : [a] "a"(a), [b] "a"(b)); /* "a": r16..r23, what muls and mulsu accept */
    return p;
}
#else
OMB_INLINE int32_t omb_mul16(int16_t a, int16_t b)
{
    return (int32_t)a * (int32_t)b;
}
#endif

/* acc + p saturated, for |p| <= 2^30: while acc lies in [-2^30, 2^30) the plain sum cannot
 * overflow, and that test reads acc's top byte only (its two top bits equal), a few cycles
 * against the full 32-bit comparisons of omb_add_sat32. Same result as omb_add_sat32. */
OMB_INLINE int32_t omb_add_sat32_small(int32_t acc, int32_t p)
{
    uint8_t top = (uint8_t)((uint32_t)acc >> 24);
    if ((uint8_t)(top + 0x40u) < 0x80u) {
        return acc + p;
    }
    return omb_add_sat32(acc, p);
}

/* acc + p saturated to int32 (omb_add_sat32's result), for any p. On the AVR: the 32-bit
 * add and a branch on the overflow flag V (set only when both addends have one sign and the
 * wrapped sum the other: then the true sum is beyond int32 on the side of p's sign), 6
 * cycles when nothing saturates and 6 more when it does, in any registers (no ldi: the
 * saturated bytes are the wrapped sign's carry spread with sbc, and p's sign put into the
 * top bit with bst / bld). Equal results (tests/c/fixed_props.c, on the chip and the host). */
#if defined(__AVR__) && defined(__GNUC__) && !defined(OMB_PORTABLE_SAT32)
#define OMB_ADD_SAT32_ASM 1
OMB_INLINE int32_t omb_add_sat32_v(int32_t acc, int32_t p)
{
    __asm__("bst %D[p], 7"             "\n\t" /* T: p's sign, the true sum's on overflow */
            "add %A[acc], %A[p]"       "\n\t"
            "adc %B[acc], %B[p]"       "\n\t"
            "adc %C[acc], %C[p]"       "\n\t"
            "adc %D[acc], %D[p]"       "\n\t"
            "brvc 1f"                  "\n\t"
            "lsl %D[acc]"              "\n\t" /* C: the wrapped sign, set when p >= 0 */
            "sbc %A[acc], %A[acc]"     "\n\t" /* 0xFF when p >= 0, else 0x00 */
            "mov %B[acc], %A[acc]"     "\n\t"
            "movw %C[acc], %A[acc]"    "\n\t"
            "bld %D[acc], 7"           "\n" /* 0x7FFFFFFF or 0x80000000 */
            "1:"
            : [acc] "+r"(acc)
            : [p] "r"(p));
    return acc;
}
#else
#define OMB_ADD_SAT32_ASM 0
OMB_INLINE int32_t omb_add_sat32_v(int32_t acc, int32_t p)
{
    return omb_add_sat32(acc, p);
}
#endif

/* acc + a b, saturated (multiply-accumulate); |a b| <= 2^30. */
OMB_INLINE int32_t omb_mac_sat(int32_t acc, int16_t a, int16_t b)
{
    return omb_add_sat32_small(acc, omb_mul16(a, b));
}

/* sum_j g_j v_j over j = 0..7, each partial sum saturated to int32 in turn (acc =
 * omb_mac_sat(acc, g_j, v_j) from acc = 0; a zero g_j is skipped, as adding 0 leaves acc as
 * it is): a row of the law for gains of any size. The portable form is that chain. On the
 * ATmega2560 each term is omb_mac_sat_v: omb_mul16's product, then a 32-bit add whose
 * overflow flag V says the true sum left int32 (V is set only when both addends have one
 * sign and the wrapped sum the other), and then the true sum is beyond INT32_MAX when the
 * wrapped one is negative, else below INT32_MIN: omb_add_sat32's result without its
 * compares (compared with the chain of the int64 reference on the chip and the host:
 * tests/c/fixed_props.c). */
#if defined(__AVR__) && defined(__AVR_HAVE_MUL__) && !defined(OMB_PORTABLE_MUL) &&            \
    defined(__GNUC__)
#define OMB_DOT8_ASM 1 /* omb_dot8_sat's terms are assembly */
/* acc + a b saturated to int32 (omb_add_sat32 of omb_mul16): see omb_dot8_sat */
OMB_INLINE int32_t omb_mac_sat_v(int32_t acc, int16_t a, int16_t b)
{
    int32_t p;
    uint8_t zero;
    __asm__(OMB_AVR201_MUL16
            "clr r1"                      "\n\t"
            "add %A[acc], %A[p]"          "\n\t"
            "adc %B[acc], %B[p]"          "\n\t"
            "adc %C[acc], %C[p]"          "\n\t"
            "adc %D[acc], %D[p]"          "\n\t"
            "brvc 3f"                     "\n\t"
            "ldi %A[acc], 0"              "\n\t" /* overflow: INT32_MIN or INT32_MAX */
            "ldi %B[acc], 0"              "\n\t"
            "ldi %C[acc], 0"              "\n\t"
            "sbrs %D[acc], 7"             "\n\t"
            "rjmp 4f"                     "\n\t"
            "ldi %A[acc], 0xFF"           "\n\t" /* wrapped negative: the sum is positive */
            "ldi %B[acc], 0xFF"           "\n\t"
            "ldi %C[acc], 0xFF"           "\n\t"
            "ldi %D[acc], 0x7F"           "\n\t"
            "rjmp 3f"                     "\n\t"
            "4: ldi %D[acc], 0x80"        "\n\t"
            "3:"
            : [acc] "+d"(acc), [p] "=&r"(p), [z] "=&r"(zero)
            : [a] "a"(a), [b] "a"(b));
    return acc;
}
/* written out (-Os keeps a loop): constant offsets for every g_j and v_j */
#define OMB_DOT8_TERM(j)                                                                      \
    if (g[j] != 0) {                                                                          \
        acc = omb_mac_sat_v(acc, g[j], v[j]);                                                 \
    }
OMB_INLINE int32_t omb_dot8_sat(const int16_t g[8], const int16_t v[8])
{
    int32_t acc = 0;
    OMB_DOT8_TERM(0)
    OMB_DOT8_TERM(1)
    OMB_DOT8_TERM(2)
    OMB_DOT8_TERM(3)
    OMB_DOT8_TERM(4)
    OMB_DOT8_TERM(5)
    OMB_DOT8_TERM(6)
    OMB_DOT8_TERM(7)
    return acc;
}
#undef OMB_DOT8_TERM
#else
#define OMB_DOT8_ASM 0
OMB_INLINE int32_t omb_dot8_sat(const int16_t g[8], const int16_t v[8])
{
    int32_t acc = 0;
    uint8_t j;
    for (j = 0; j < 8u; j++) {
        if (g[j] != 0) {
            acc = omb_mac_sat(acc, g[j], v[j]);
        }
    }
    return acc;
}
#endif

/*
 * Scaling down by 2^s, rounded half up (ties towards +infinity). No shift of a negative value
 * anywhere: v + 2^31 is formed in uint32 (offset binary: (uint32_t)v ^ 2^31), shifted as an
 * unsigned number, and the offset taken off again. The shift count s is always a constant at
 * the call site; these helpers are always inlined, so each `if (s ...)` below is decided at
 * compile time and only one branch is emitted.
 *
 * Why the branches: the ATmega2560 shifts one bit per instruction and avr-gcc 5.4 turns every
 * 32-bit shift whose count is not a multiple of 8 into a loop of 7 cycles per bit (measured:
 * tests/bench/bench_avr_step.py). A shift by 8 or 16 is a register move. So omb_shr16_of
 * reaches the 16-bit quotient of w / 2^s (known to fit 16 bits) the short way round: right
 * by s for s < 8, a byte move for 8, left by 16 - s and the high word for 9..16, the high word
 * then a 16-bit shift (2 cycles per bit) above 16. Plain C: gcc and avr-gcc give the same
 * numbers, which tests/c/fixed_props.c checks against 64-bit arithmetic for every s.
 */

#if defined(__AVR__) && defined(__AVR_HAVE_MUL__) && !defined(OMB_PORTABLE_MUL)
/*
 * On the ATmega2560 a shift by a constant that is not a multiple of 8 is, at -Os, a loop of
 * 4-7 cycles per bit (20 such loops were in the step). A shift right by t (1..7) of bytes
 * x0 x1 x2 (low first) is a multiply instead: x m with m = 2^(8 - t) puts x >> t in the
 * product's high byte and the next byte's low bits x << (8 - t) in its low byte, bits that
 * do not overlap, so each result byte is hi(x_k m) | lo(x_(k+1) m): three 2-cycle
 * multiplies, 11 cycles for two result bytes. Bit for bit the C shifts' result (the same
 * numbers on gcc and avr-gcc: tests/c/fixed_props.c, every s).
 */
OMB_INLINE uint16_t omb_avr_funnel(uint8_t x0, uint8_t x1, uint8_t x2, uint8_t m)
{
    uint16_t r;
    __asm__("mul %[x0], %[m]"   "\n\t"
            "mov %A[r], r1"     "\n\t" /* x0 >> t */
            "mul %[x2], %[m]"   "\n\t"
            "mov %B[r], r0"     "\n\t" /* x2 << (8 - t) */
            "mul %[x1], %[m]"   "\n\t"
            "or %A[r], r0"      "\n\t" /* x1 << (8 - t) */
            "or %B[r], r1"      "\n\t" /* x1 >> t */
            "clr r1"            /* avr-gcc's zero register */
            : [r] "=&r"(r)
            : [x0] "r"(x0), [x1] "r"(x1), [x2] "r"(x2), [m] "r"(m));
    return r;
}

/* The same with x2 = 0 (the top of the number): two multiplies, x0 x1 >> t. */
OMB_INLINE uint16_t omb_avr_funnel2(uint8_t x0, uint8_t x1, uint8_t m)
{
    uint16_t r;
    __asm__("mul %[x0], %[m]"   "\n\t"
            "mov %A[r], r1"     "\n\t" /* x0 >> t */
            "mul %[x1], %[m]"   "\n\t"
            "mov %B[r], r1"     "\n\t" /* x1 >> t */
            "or %A[r], r0"      "\n\t" /* x1 << (8 - t) */
            "clr r1"            /* avr-gcc's zero register */
            : [r] "=&r"(r)
            : [x0] "r"(x0), [x1] "r"(x1), [m] "r"(m));
    return r;
}

/* x >> t of one byte, m = 2^(8 - t): one multiply. */
OMB_INLINE uint8_t omb_avr_hi(uint8_t x, uint8_t m)
{
    uint8_t r;
    __asm__("mul %[x], %[m]"    "\n\t"
            "mov %[r], r1"      "\n\t"
            "clr r1"
            : [r] "=r"(r)
            : [x] "r"(x), [m] "r"(m));
    return r;
}

/* x << t (t = 1..7) when the result is known to fit 16 bits (x < 2^(16 - t)): two
 * multiplies by m = 2^t, 7 cycles, where avr-gcc -Os loops 4-5 cycles a bit. */
OMB_INLINE uint16_t omb_shl16_of(uint16_t x, uint8_t t)
{
    uint16_t r;
    uint8_t m = (uint8_t)(1u << (t & 7u));
    __asm__("mul %A[x], %[m]"   "\n\t"
            "movw %[r], r0"     "\n\t" /* xL << t, 16 bits */
            "mul %B[x], %[m]"   "\n\t"
            "add %B[r], r0"     "\n\t" /* + (xH << t) << 8: no carry out while it fits */
            "clr r1"
            : [r] "=&r"(r)
            : [x] "r"(x), [m] "r"(m));
    return r;
}

#define OMB_BYTE(w, k) ((uint8_t)((w) >> (8u * (k))))

/* w >> s for 1 <= s <= 30, when the result is known to be below 2^16 (w < 2^(s+16)). */
OMB_INLINE uint16_t omb_shr16_of(uint32_t w, uint8_t s)
{
    if (s < 8u) {
        return omb_avr_funnel(OMB_BYTE(w, 0), OMB_BYTE(w, 1), OMB_BYTE(w, 2),
                              (uint8_t)(1u << ((8u - s) & 7u)));
    }
    if (s == 8u) {
        return (uint16_t)(w >> 8);
    }
    if (s < 16u) {
        return omb_avr_funnel(OMB_BYTE(w, 1), OMB_BYTE(w, 2), OMB_BYTE(w, 3),
                              (uint8_t)(1u << ((16u - s) & 7u)));
    }
    if (s == 16u) {
        return (uint16_t)(w >> 16);
    }
    if (s < 24u) {
        return omb_avr_funnel2(OMB_BYTE(w, 2), OMB_BYTE(w, 3), (uint8_t)(1u << ((24u - s) & 7u)));
    }
    return (uint16_t)((uint16_t)(w >> 16) >> (s - 16u));
}

/* w >> s for 1 <= s <= 30, any w: a 32-bit result. */
OMB_INLINE uint32_t omb_shr32_of(uint32_t w, uint8_t s)
{
    if (s < 8u) {
        uint8_t m = (uint8_t)(1u << ((8u - s) & 7u));
        return (uint32_t)omb_avr_funnel(OMB_BYTE(w, 0), OMB_BYTE(w, 1), OMB_BYTE(w, 2), m) |
               ((uint32_t)omb_avr_funnel2(OMB_BYTE(w, 2), OMB_BYTE(w, 3), m) << 16);
    }
    if (s == 8u || s == 16u || s == 24u) {
        return w >> s;
    }
    if (s < 16u) {
        uint8_t m = (uint8_t)(1u << ((16u - s) & 7u));
        return (uint32_t)omb_avr_funnel(OMB_BYTE(w, 1), OMB_BYTE(w, 2), OMB_BYTE(w, 3), m) |
               ((uint32_t)omb_avr_hi(OMB_BYTE(w, 3), m) << 16);
    }
    return omb_shr16_of(w, s); /* s > 16: the result has 15 bits or fewer */
}
#undef OMB_BYTE
#else
/* x << t (t = 1..7) when the result is known to fit 16 bits (x < 2^(16 - t)). */
OMB_INLINE uint16_t omb_shl16_of(uint16_t x, uint8_t t)
{
    return (uint16_t)(x << t);
}

/* w >> s for 1 <= s <= 30, when the result is known to be below 2^16 (w < 2^(s+16)). */
OMB_INLINE uint16_t omb_shr16_of(uint32_t w, uint8_t s)
{
    if (s < 8u) {
        return (uint16_t)(w >> s);
    }
    if (s == 8u) {
        return (uint16_t)(w >> 8);
    }
    if (s <= 16u) {
        return (uint16_t)((w << (16u - s)) >> 16); /* w < 2^(s+16): nothing is lost */
    }
    return (uint16_t)((uint16_t)(w >> 16) >> (s - 16u));
}

/* w >> s for 1 <= s <= 30, any w: a 32-bit result. */
OMB_INLINE uint32_t omb_shr32_of(uint32_t w, uint8_t s)
{
    if (s == 8u || s == 16u || s == 24u || s < 8u) {
        return w >> s;
    }
    if (s < 16u) { /* the high word moved down, the low word's top bits below it */
        return ((uint32_t)(uint16_t)(w >> 16) << (16u - s)) | (uint16_t)((uint16_t)w >> s);
    }
    return (uint32_t)(uint16_t)((uint16_t)(w >> 16) >> (s - 16u));
}
#endif

/* round(v / 2^s) for 1 <= s <= 30. The result always fits int32 (|v / 2^s| < 2^30); the
 * rounding half is added in the unsigned domain, clamped so that it cannot carry out. */
OMB_INLINE int32_t omb_shr_round32(int32_t v, uint8_t s)
{
    uint32_t off = (uint32_t)v ^ UINT32_C(0x80000000); /* == v + 2^31 as unsigned */
    uint32_t half = UINT32_C(1) << (s - 1u);
    if (off > UINT32_MAX - half) {
        off = UINT32_MAX - half;
    }
    off = omb_shr32_of(off + half, s);
    return (int32_t)off - (int32_t)(UINT32_C(0x80000000) >> s);
}

/* omb_shr_round32 when |v| <= bound is known (bound a constant, stated at the call site):
 * where bound + 2^(s-1) < 2^31 the offset sum cannot carry out and its clamp (on the AVR a
 * 32-bit compare) is left out. Equal results while |v| <= bound. */
OMB_INLINE int32_t omb_shr_round32_bounded(int32_t v, uint8_t s, uint32_t bound)
{
    uint32_t half = UINT32_C(1) << (s - 1u);
    if (bound + half > UINT32_C(0x7FFFFFFF)) {
        return omb_shr_round32(v, s);
    }
    return (int32_t)omb_shr32_of(((uint32_t)v ^ UINT32_C(0x80000000)) + half, s) -
           (int32_t)(UINT32_C(0x80000000) >> s);
}

/* round(v / 2^s) saturated to int16, 1 <= s <= 30: equal to omb_sat16(omb_shr_round32(v, s)),
 * but the range test comes first so that the shift only ever produces 16 bits. */
OMB_INLINE int16_t omb_shr_round_sat16(int32_t v, uint8_t s)
{
    uint32_t off = (uint32_t)v ^ UINT32_C(0x80000000); /* v + 2^31 */
    uint32_t half = UINT32_C(1) << (s - 1u);
    uint32_t w;
    if (s < 16u) {
        /* w = v + half + 2^(s+15) (mod 2^32): the quotient fits int16 exactly when that sum
         * lies in [0, 2^(s+16)). Its true value is below 2^32 (2^31 + 2^14 + 2^30), so a
         * w at or above 2^(s+16) is either a sum beyond (v > 0: INT16_MAX) or a negative sum
         * wrapped to 2^31 or more (v < 0: INT16_MIN): one compare, not two. */
        (void)off;
        w = (uint32_t)v + half + (UINT32_C(1) << ((s + 15u) & 31u));
        if (w >= (UINT32_C(1) << ((s + 16u) & 31u))) {
            return v < 0 ? INT16_MIN : INT16_MAX;
        }
        return (int16_t)((int32_t)omb_shr16_of(w, s) - INT32_C(32768));
    }
    if (s == 16u) {
        /* round(v / 2^16) >= 2^15  <=>  v + half >= 2^31; below -2^15 never */
        if (off >= UINT32_C(0x80000000) + (UINT32_C(1) << 31u) - half) {
            return INT16_MAX;
        }
        w = off + half; /* v + half + 2^31, in [0, 2^32) */
        return (int16_t)((int32_t)omb_shr16_of(w, s) - INT32_C(32768));
    }
    /* s > 16: |round(v / 2^s)| <= 2^14, nothing to saturate */
    if (off > UINT32_MAX - half) {
        off = UINT32_MAX - half;
    }
    return (int16_t)((int32_t)omb_shr16_of(off + half, s) -
                     (int32_t)(UINT32_C(0x80000000) >> s));
}

/* round(v / 2^s) for 1 <= s <= 30 when |v| <= bound is known (bound a constant <= 2^31,
 * stated at the call site): where round(bound / 2^s) fits int16 the range tests of
 * omb_shr_round_sat16 cannot fire, and are left out (on the AVR four 32-bit compares);
 * otherwise this is omb_shr_round_sat16. Equal results either way while |v| <= bound. */
OMB_INLINE int16_t omb_shr_round16_bounded(int32_t v, uint8_t s, uint32_t bound)
{
    uint32_t half = UINT32_C(1) << (s - 1u);
    /* round(bound / 2^s) <= 32767 <=> bound + half < 2^(s+15); and below 2^31 for s > 16 */
    uint32_t limit = s < 16u ? UINT32_C(1) << ((s + 15u) & 31u) : UINT32_C(0x80000000);
    if (bound + half >= limit) {
        return omb_shr_round_sat16(v, s);
    }
    if (s <= 16u) {
        /* v + half + 2^(s+15), in [0, 2^(s+16)) because bound + half < 2^(s+15) */
        uint32_t w = (uint32_t)v + half + (UINT32_C(1) << ((s + 15u) & 31u));
        return (int16_t)((int32_t)omb_shr16_of(w, s) - INT32_C(32768));
    }
    /* v + half + 2^31, in [0, 2^32) because bound + half < 2^31 (s > 16: < 2^(s+15)) */
    return (int16_t)((int32_t)omb_shr16_of((uint32_t)v + half + UINT32_C(0x80000000), s) -
                     (int32_t)(UINT32_C(0x80000000) >> s));
}

/*
 * Tables of a conversion over a small input range, filled by the compiler from the same
 * constants the step's arithmetic uses: entry k is OMB_CONST_ROUND_SAT16(num(k), s), the value
 * omb_shr_round16_bounded(num(k), s, bound) gives for any bound (round half up, saturated),
 * as an integer constant expression (long long, evaluated at compile time on both targets).
 * On the AVR they live in flash (avr-libc's PROGMEM: the linker puts them at the start of
 * .text, in the first 64 KB that `lpm` reads) and a lookup is two `lpm`, ~10 cycles against
 * ~35 for a product and its rounding; elsewhere they are plain const arrays.
 */
#if defined(__AVR__)
#include <avr/pgmspace.h>
#define OMB_TABLE_ATTR PROGMEM
/* One word from flash. `lpm` reads through Z only; avr-libc's pgm_read_word asks for the
 * address in Z, and in the step that moves the core pointer out of Z for the whole function
 * (measured +59 cycles). This takes the address in any pair and puts Z back afterwards
 * (the results in r2..r15, never Z): 9 cycles. */
OMB_INLINE int16_t omb_avr_flash16(const int16_t *addr)
{
    int16_t r;
    uint16_t keep;
    __asm__("movw %[t], r30"    "\n\t"
            "movw r30, %[a]"    "\n\t"
            "lpm %A[r], Z+"     "\n\t"
            "lpm %B[r], Z"      "\n\t"
            "movw r30, %[t]"
            : [r] "=&l"(r), [t] "=&l"(keep)
            : [a] "r"(addr));
    return r;
}
#define OMB_TABLE_READ16(table, k) omb_avr_flash16(&(table)[k])
#else
#define OMB_TABLE_ATTR
#define OMB_TABLE_READ16(table, k) ((table)[k])
#endif

/* floor(x / 2^s) and round(num / 2^s) half up, saturated to int16, for constants */
#define OMB_CONST_FLOOR_SHR(x, s)                                                             \
    ((x) >= 0 ? (x) / (1LL << (s)) : -((-(x) + (1LL << (s)) - 1) / (1LL << (s))))
#define OMB_CONST_SAT16(v) ((v) > 32767 ? 32767 : ((v) < -32768 ? -32768 : (v)))
#define OMB_CONST_ROUND_SAT16(num, s)                                                         \
    ((int16_t)OMB_CONST_SAT16(OMB_CONST_FLOOR_SHR((long long)(num) + (1LL << ((s) - 1)), s)))

/* f(b), f(b + 1), ..., f(b + 2^n - 1): f expands to one initializer and its comma */
#define OMB_REP2(f, b) f(b) f((b) + 1)
#define OMB_REP4(f, b) OMB_REP2(f, b) OMB_REP2(f, (b) + 2)
#define OMB_REP8(f, b) OMB_REP4(f, b) OMB_REP4(f, (b) + 4)
#define OMB_REP16(f, b) OMB_REP8(f, b) OMB_REP8(f, (b) + 8)
#define OMB_REP32(f, b) OMB_REP16(f, b) OMB_REP16(f, (b) + 16)
#define OMB_REP64(f, b) OMB_REP32(f, b) OMB_REP32(f, (b) + 32)
#define OMB_REP128(f, b) OMB_REP64(f, b) OMB_REP64(f, (b) + 64)
#define OMB_REP256(f, b) OMB_REP128(f, b) OMB_REP128(f, (b) + 128)
#define OMB_REP512(f, b) OMB_REP256(f, b) OMB_REP256(f, (b) + 256)
#define OMB_REP1024(f, b) OMB_REP512(f, b) OMB_REP512(f, (b) + 512)
#define OMB_REP2048(f, b) OMB_REP1024(f, b) OMB_REP1024(f, (b) + 1024)

/* |v| as uint16 (INT16_MIN gives 32768, no overflow). */
OMB_INLINE uint16_t omb_abs16(int16_t v)
{
    return v < 0 ? (uint16_t)(-(int32_t)v) : (uint16_t)v;
}

#endif
