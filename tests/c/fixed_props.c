/*
 * The shift helpers of firmware/core/fixed.h against plain 64-bit arithmetic, for every shift
 * count 1..30 with the count a compile-time constant (as at every call site in the core, so
 * that the branch the compiler keeps is the one tested) over edge values and a seeded
 * pseudo-random sequence. Built with gcc (sanitizers) and avr-gcc (simavr) by
 * tests/firmware/test_fixed_props.py; prints one line per shift count and E at the end.
 */
#include <stdint.h>

#include "core/fixed.h"
#include "vec_print.h"

/* the old, obviously right definitions (int64 is fine here: this is a test) */
static int32_t ref_shr_round32(int32_t v, uint8_t s)
{
    int64_t off = (int64_t)v + ((int64_t)1 << 31);
    int64_t half = (int64_t)1 << (s - 1);
    if (off > (int64_t)UINT32_MAX - half) {
        off = (int64_t)UINT32_MAX - half;
    }
    return (int32_t)(((off + half) >> s) - (((int64_t)1 << 31) >> s));
}

static int16_t ref_sat16(int32_t v)
{
    return v > INT16_MAX ? INT16_MAX : (v < INT16_MIN ? INT16_MIN : (int16_t)v);
}

#define EACH_SHIFT(X)                                                                         \
    X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) X(12) X(13) X(14) X(15) X(16)    \
    X(17) X(18) X(19) X(20) X(21) X(22) X(23) X(24) X(25) X(26) X(27) X(28) X(29) X(30)

/* omb_shr_round16_bounded with v clamped to +-bound, for a bound where the range tests are
 * left out (2^(s+14), at most 2^30) and one where they are kept for s < 16 (2^31 - 1) */
static int32_t clamp_to(int32_t v, int32_t bound)
{
    return v > bound ? bound : (v < -bound ? -bound : v);
}

#define DEFINE_BOUNDED(S)                                                                     \
    static uint8_t check_bounded_##S(int32_t v)                                               \
    {                                                                                         \
        const int32_t small = INT32_C(1) << ((S) + 14 > 30 ? 30 : (S) + 14);                  \
        int32_t a = clamp_to(v, small);                                                       \
        int32_t b = clamp_to(v, INT32_MAX);                                                   \
        uint8_t bad = 0;                                                                      \
        if (omb_shr_round16_bounded(a, S, (uint32_t)small) != ref_sat16(ref_shr_round32(a, S))) \
            bad |= 16;                                                                        \
        if (omb_shr_round16_bounded(b, S, UINT32_C(0x7FFFFFFF)) !=                            \
            ref_sat16(ref_shr_round32(b, S)))                                                 \
            bad |= 32;                                                                        \
        if (omb_shr_round32_bounded(a, S, (uint32_t)small) != ref_shr_round32(a, S))          \
            bad |= 64;                                                                        \
        if (omb_shr_round32_bounded(b, S, UINT32_C(0x7FFFFFFF)) != ref_shr_round32(b, S))     \
            bad |= 128;                                                                       \
        return bad;                                                                           \
    }
EACH_SHIFT(DEFINE_BOUNDED)

/* one function per constant shift count: a bit per helper that disagreed */
#define DEFINE_CHECK(S)                                                                       \
    static uint8_t check_##S(int32_t v)                                                       \
    {                                                                                         \
        uint8_t bad = 0;                                                                      \
        uint32_t u = (uint32_t)v;                                                             \
        if (omb_shr_round32(v, S) != ref_shr_round32(v, S)) bad |= 1;                         \
        if (omb_shr_round_sat16(v, S) != ref_sat16(ref_shr_round32(v, S))) bad |= 2;          \
        if (omb_shr32_of(u, S) != (u >> S)) bad |= 4;                                         \
        if ((u >> S) < UINT32_C(65536) && omb_shr16_of(u, S) != (uint16_t)(u >> S)) bad |= 8; \
        bad |= check_bounded_##S(v);                                                          \
        return bad;                                                                           \
    }
EACH_SHIFT(DEFINE_CHECK)

typedef uint8_t (*check_fn)(int32_t);
#define LIST_CHECK(S) check_##S,
static const check_fn CHECKS[30] = {EACH_SHIFT(LIST_CHECK)};

/* uint32 -> int32, two's complement, without an out-of-range conversion */
static int32_t to_s32(uint32_t u)
{
    return (u & UINT32_C(0x80000000)) ? (int32_t)(u - UINT32_C(0x80000000)) + INT32_MIN
                                      : (int32_t)u;
}

static uint32_t lcg(uint32_t *state)
{
    *state = *state * UINT32_C(1664525) + UINT32_C(1013904223);
    return *state;
}

static int32_t ref_add_sat32(int32_t a, int32_t b)
{
    int64_t r = (int64_t)a + (int64_t)b;
    return r > INT32_MAX ? INT32_MAX : (r < INT32_MIN ? INT32_MIN : (int32_t)r);
}

static int32_t ref_mac_sat(int32_t acc, int16_t a, int16_t b)
{
    int64_t r = (int64_t)acc + (int64_t)a * (int64_t)b;
    return r > INT32_MAX ? INT32_MAX : (r < INT32_MIN ? INT32_MIN : (int32_t)r);
}

/* omb_mul16 (inline hardware multiply on the AVR), omb_mac_sat and omb_add_sat32_small
 * (their fast path for |acc| < 2^30) and the 16-bit saturating add and subtract (compiler
 * built-ins; add/adc and a branch on V on the AVR) over edge operands and accumulators,
 * then pseudo-random ones; omb_dot8_sat over rows of them. */
static void check_products(void)
{
    static const int16_t edge[] = {INT16_MIN, INT16_MIN + 1, -256, -255, -1, 0, 1, 127, 128,
                                   255, 256, INT16_MAX - 1, INT16_MAX};
    static const int32_t accs[] = {INT32_MIN, INT32_MIN + 1, -INT32_C(0x40000001),
                                   -INT32_C(0x40000000), -1, 0, 1, INT32_C(0x3FFFFFFF),
                                   INT32_C(0x40000000), INT32_MAX - 1, INT32_MAX};
    uint8_t bad = 0;
    uint16_t n = 0;
    uint32_t seed = 99;
    uint8_t i;
    uint8_t j;
    uint8_t k;
    for (i = 0; i < sizeof(edge) / sizeof(edge[0]); i++) {
        for (j = 0; j < sizeof(edge) / sizeof(edge[0]); j++) {
            int32_t sum = (int32_t)edge[i] + edge[j];
            int32_t dif = (int32_t)edge[i] - edge[j];
            if (omb_mul16(edge[i], edge[j]) != (int32_t)((int64_t)edge[i] * edge[j])) bad |= 1;
            if (omb_add_sat16(edge[i], edge[j]) != ref_sat16(sum)) bad |= 4;
            if (omb_sub_sat16(edge[i], edge[j]) != ref_sat16(dif)) bad |= 4;
            for (k = 0; k < sizeof(accs) / sizeof(accs[0]); k++) {
                if (omb_mac_sat(accs[k], edge[i], edge[j]) !=
                    ref_mac_sat(accs[k], edge[i], edge[j])) {
                    bad |= 2;
                }
                /* omb_add_sat32_v (assembly on the AVR): any acc and p, here the products
                 * and the accumulators themselves at the edges */
                if (omb_add_sat32_v(accs[k], omb_mul16(edge[i], edge[j])) !=
                    ref_mac_sat(accs[k], edge[i], edge[j])) {
                    bad |= 8;
                }
                if (omb_add_sat32_v(accs[k], accs[(k + i) % (sizeof(accs) / sizeof(accs[0]))]) !=
                    ref_add_sat32(accs[k], accs[(k + i) % (sizeof(accs) / sizeof(accs[0]))])) {
                    bad |= 8;
                }
                n++;
            }
        }
    }
    for (i = 0; i < 250; i++) {
        uint32_t r = lcg(&seed);
        int16_t a = (int16_t)(r >> 16);
        int16_t b = (int16_t)r;
        int32_t acc = to_s32(lcg(&seed));
        if (omb_mul16(a, b) != (int32_t)((int64_t)a * b)) bad |= 1;
        if (omb_mac_sat(acc, a, b) != ref_mac_sat(acc, a, b)) bad |= 2;
        if (omb_add_sat16(a, b) != ref_sat16((int32_t)a + b)) bad |= 4;
        if (omb_sub_sat16(a, b) != ref_sat16((int32_t)a - b)) bad |= 4;
        /* omb_add_sat32_small: any acc, |p| <= 2^30 */
        if (omb_add_sat32_small(acc, omb_mul16(a, b)) != ref_mac_sat(acc, a, b)) bad |= 8;
        if (omb_add_sat32_v(acc, omb_mul16(a, b)) != ref_mac_sat(acc, a, b)) bad |= 8;
        if (omb_add_sat32_v(acc, to_s32(r)) != ref_add_sat32(acc, to_s32(r))) bad |= 8;
        n++;
    }
    /* omb_dot8_sat (assembly on the AVR) against the chain of ref_mac_sat: rows of edge
     * operands (which saturate and come back), rows with zero gains, random rows */
    for (i = 0; i < 200; i++) {
        int16_t g[8];
        int16_t v[8];
        int32_t want = 0;
        for (j = 0; j < 8; j++) {
            uint32_t r = lcg(&seed);
            uint8_t sel = (uint8_t)(r >> 29);
            uint8_t nedge = (uint8_t)(sizeof(edge) / sizeof(edge[0]));
            g[j] = sel < 2 ? 0 : (sel < 5 ? edge[(r >> 8) % nedge] : (int16_t)(r >> 12));
            v[j] = sel & 1u ? edge[(r >> 4) % nedge] : (int16_t)r;
            want = ref_mac_sat(want, g[j], v[j]);
        }
        if (omb_dot8_sat(g, v) != want) bad |= 32;
        n++;
    }
    /* omb_shl16_of: x << t for every t = 1..7, x at the edges of its range and random */
    for (i = 1; i <= 7; i++) {
        uint16_t top = (uint16_t)((UINT32_C(1) << (16u - i)) - 1u); /* largest x that fits */
        static const uint16_t xs[] = {0, 1, 2, 127, 128, 255, 256, 257, 4095};
        for (j = 0; j < sizeof(xs) / sizeof(xs[0]); j++) {
            uint16_t x = (uint16_t)(xs[j] & top);
            if (omb_shl16_of(x, i) != (uint16_t)((uint32_t)x << i)) bad |= 16;
            if (omb_shl16_of(top, i) != (uint16_t)((uint32_t)top << i)) bad |= 16;
            n++;
        }
        for (j = 0; j < 100; j++) {
            uint16_t x = (uint16_t)(lcg(&seed) & top);
            if (omb_shl16_of(x, i) != (uint16_t)((uint32_t)x << i)) bad |= 16;
            n++;
        }
    }
    vp_str("M ");
    vp_hex16(n);
    vp_hex(bad, 2);
    vp_char('\n');
}

int main(void)
{
    uint8_t s;
    vp_init();
    check_products();
    for (s = 1; s <= 30; s++) {
        uint8_t bad = 0;
        uint16_t n = 0;
        uint32_t seed = s;
        int8_t k;
        int8_t d;
        /* around every power of two and every rounding / saturation threshold of this s */
        for (k = 0; k <= 31; k++) {
            uint32_t p = UINT32_C(1) << k;
            uint32_t base[4];
            uint8_t j;
            base[0] = p;
            base[1] = p + (UINT32_C(1) << (s - 1u));
            base[2] = p - (UINT32_C(1) << (s - 1u));
            base[3] = p + (UINT32_C(1) << (s - 1u)) + (UINT32_C(1) << s);
            for (j = 0; j < 4; j++) {
                for (d = -2; d <= 2; d++) {
                    uint32_t u = base[j] + (uint32_t)(int32_t)d;
                    bad |= CHECKS[s - 1](to_s32(u));
                    bad |= CHECKS[s - 1](to_s32(UINT32_C(0) - u)); /* -u */
                    n += 2;
                }
            }
        }
        bad |= CHECKS[s - 1](INT32_MAX);
        bad |= CHECKS[s - 1](INT32_MIN);
        bad |= CHECKS[s - 1](0);
        n += 3;
        for (k = 0; k < 100; k++) { /* random 32-bit values, and small ones */
            uint32_t r = lcg(&seed);
            bad |= CHECKS[s - 1](to_s32(r));
            bad |= CHECKS[s - 1]((int32_t)(int16_t)(r >> 16) * (int32_t)(int16_t)r);
            n += 2;
        }
        vp_char('F');
        vp_char(' ');
        vp_hex(s, 2);
        vp_hex16(n);
        vp_hex(bad, 2);
        vp_char('\n');
    }
    vp_str("E\n");
    vp_end();
    return 0;
}
