/*
 * libFuzzer target for the Dynamixel 1.0 status parser (firmware/protocol/dxl.c).
 *
 * For arbitrary input bytes it checks:
 *  - the same final parser state whether the bytes are fed one by one with every event
 *    polled, in random chunks through dxl_parser_feed_buf, or one by one without polling
 *    (then drained): chunking and polling discipline do not matter;
 *  - bytes are conserved: n_bytes == n_packet_bytes + n_discarded + pending, pending below
 *    the window, error counters == error events, every packet within bounds;
 *  - every good packet, rebuilt with dxl_build, parses back to itself alone;
 *  - a status packet built from the input's first bytes parses back to its fields.
 * Any failed check aborts, and libFuzzer writes the input as a reproducer.
 *
 * Build: clang -fsanitize=fuzzer,address,undefined (mk/fuzz.mk).
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol/dxl.h"

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (!(cond)) {                                                                     \
            fprintf(stderr, "fuzz_dxl: check failed: %s (line %d)\n", #cond, __LINE__);   \
            abort();                                                                       \
        }                                                                                  \
    } while (0)

static void check_packet(const dxl_packet *pk)
{
    uint8_t out[DXL_WINDOW];
    int16_t n;
    dxl_parser q;
    CHECK(pk->n_params <= DXL_MAX_PARAMS);
    CHECK(pk->id <= DXL_MAX_ID);
    CHECK((pk->error & 0x80u) == 0u);
    n = dxl_build(out, sizeof(out), pk->id, pk->error, pk->params, pk->n_params);
    CHECK(n == pk->n_params + 6);
    dxl_parser_init(&q);
    CHECK(dxl_parser_feed_buf(&q, out, (uint16_t)n) == 1u);
    CHECK(q.n_packet_bytes == (uint32_t)n && q.n_discarded == 0u && q.len == 0u);
    CHECK(q.last.id == pk->id && q.last.error == pk->error && q.last.n_params == pk->n_params);
    CHECK(memcmp(q.last.params, pk->params, pk->n_params) == 0);
}

static void check_invariants(const dxl_parser *p, uint32_t fed, uint32_t errors)
{
    CHECK(p->n_bytes == fed);
    CHECK(p->n_bytes == p->n_packet_bytes + p->n_discarded + p->len);
    CHECK(p->len < DXL_WINDOW && p->scan <= p->len);
    CHECK(p->n_checksum_errors + p->n_length_errors + p->n_overflow_errors +
              p->n_header_errors + p->n_truncated_errors ==
          errors);
}

/* A reproducible split of the input into chunks of 1..32 bytes. */
static uint32_t next_rand(uint32_t *s)
{
    *s = *s * 1664525u + 1013904223u;
    return *s >> 16;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/* Parser states are equal when they agree on everything that means something: the
 * window's bytes past `len` and the last packet's bytes past its length are stale. */
static int same_state(const dxl_parser *x, const dxl_parser *y)
{
    static dxl_parser u, v;
    u = *x;
    v = *y;
    memset(u.win + u.len, 0, (size_t)(DXL_WINDOW - u.len));
    memset(v.win + v.len, 0, (size_t)(DXL_WINDOW - v.len));
    memset(u.last.params + u.last.n_params, 0, sizeof(u.last.params) - u.last.n_params);
    memset(v.last.params + v.last.n_params, 0, sizeof(v.last.params) - v.last.n_params);
    return memcmp(&u, &v, sizeof(u)) == 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static dxl_parser a, b, c;
    uint32_t errors = 0;
    uint32_t packets = 0;
    uint32_t seed = 2166136261u;
    size_t i;

    if (size > 60000u) {
        return 0; /* the buffer API counts in uint16_t */
    }
    for (i = 0; i < size; i++) {
        seed = (seed ^ data[i]) * 16777619u;
    }

    /* a: byte by byte, every event polled */
    dxl_parser_init(&a);
    for (i = 0; i < size; i++) {
        uint8_t ev = dxl_parser_feed(&a, data[i]);
        while (ev != DXL_EV_NONE) {
            if (ev == DXL_EV_PACKET) {
                packets++;
                check_packet(&a.last);
            } else {
                CHECK(dxl_event_is_error(ev) && ev <= DXL_EV_ERR_TRUNCATED);
                CHECK(a.last_event == ev);
                errors++;
            }
            ev = dxl_parser_poll(&a);
        }
        CHECK(a.len < DXL_WINDOW);
    }
    /* end of input: the partial packet is dead, what it held back comes out */
    for (;;) {
        uint8_t ev = dxl_parser_flush(&a);
        if (ev == DXL_EV_NONE) {
            break;
        }
        if (ev == DXL_EV_PACKET) {
            packets++;
            check_packet(&a.last);
        } else {
            errors++;
        }
    }
    CHECK(a.len == 0u);
    check_invariants(&a, (uint32_t)size, errors);
    CHECK(a.n_packets == packets);

    /* b: random chunks through the buffer API */
    dxl_parser_init(&b);
    {
        size_t pos = 0;
        uint32_t got = 0;
        while (pos < size) {
            size_t k = 1u + next_rand(&seed) % 32u;
            if (k > size - pos) {
                k = size - pos;
            }
            got += dxl_parser_feed_buf(&b, data + pos, (uint16_t)k);
            pos += k;
        }
        for (;;) {
            uint8_t ev = dxl_parser_flush(&b);
            if (ev == DXL_EV_NONE) {
                break;
            }
            got += (ev == DXL_EV_PACKET) ? 1u : 0u;
        }
        CHECK(got == packets);
    }
    CHECK(same_state(&a, &b));

    /* c: never polled while feeding, drained at the end */
    dxl_parser_init(&c);
    for (i = 0; i < size; i++) {
        (void)dxl_parser_feed(&c, data[i]);
    }
    while (dxl_parser_flush(&c) != DXL_EV_NONE) {
    }
    CHECK(c.n_packets == packets);
    CHECK(same_state(&a, &c));

    /* built from the input: id, error, then up to DXL_MAX_PARAMS params */
    if (size >= 2u) {
        uint8_t out[DXL_WINDOW];
        uint8_t id = (uint8_t)(data[0] % (DXL_MAX_ID + 1u));
        uint8_t err = (uint8_t)(data[1] & 0x7Fu);
        uint16_t n = (uint16_t)((size - 2u) % (DXL_MAX_PARAMS + 1u));
        int16_t len = dxl_build(out, sizeof(out), id, err, data + 2, n);
        dxl_parser q;
        CHECK(len == (int16_t)(n + 6u));
        CHECK(dxl_build(out, (uint16_t)(len - 1), id, err, data + 2, n) == DXL_E_CAPACITY);
        dxl_parser_init(&q);
        CHECK(dxl_parser_feed_buf(&q, out, (uint16_t)len) == 1u);
        CHECK(q.last.id == id && q.last.error == err && q.last.n_params == n);
        CHECK(memcmp(q.last.params, data + 2, n) == 0);
    }
    return 0;
}
