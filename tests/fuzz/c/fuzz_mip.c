/*
 * libFuzzer target for the MIP stream parser (firmware/protocol/mip.c).
 *
 * For arbitrary input bytes it checks:
 *  - the same final parser state whether bytes are fed one by one with every event polled,
 *    in random chunks through mip_parser_feed_buf, or without polling (then drained);
 *  - bytes are conserved, pending below the window, error counters == error events;
 *  - every good packet's fields tile its payload, the decoded floats are the payload's
 *    bits, and the packet rebuilt (header, payload, Fletcher) parses back to itself alone;
 *  - a one-field command built from the input parses back to its set, descriptor, data.
 * Any failed check aborts and libFuzzer keeps the input as a reproducer.
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol/mip.h"

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (!(cond)) {                                                                     \
            fprintf(stderr, "fuzz_mip: check failed: %s (line %d)\n", #cond, __LINE__);   \
            abort();                                                                       \
        }                                                                                  \
    } while (0)

static void check_vec3(const float *v, const uint8_t *wire)
{
    uint8_t k;
    for (k = 0; k < 3u; k++) {
        uint32_t bits;
        uint32_t want = ((uint32_t)wire[4u * k] << 24) | ((uint32_t)wire[4u * k + 1u] << 16) |
                        ((uint32_t)wire[4u * k + 2u] << 8) | (uint32_t)wire[4u * k + 3u];
        memcpy(&bits, &v[k], sizeof(bits));
        CHECK(bits == want);
    }
}

static void check_packet(const mip_parser *p)
{
    const mip_packet *pk = &p->last;
    uint8_t buf[MIP_WINDOW];
    uint16_t ck;
    uint16_t i = 0;
    uint8_t seen = 0;
    uint8_t nonfinite = 0;
    mip_parser q;
    CHECK(pk->payload_len <= MIP_MAX_PAYLOAD);
    /* fields tile the payload; the last of each decoded kind is what `values` holds */
    while (i < pk->payload_len) {
        const uint8_t *f = pk->payload + i;
        CHECK(f[0] >= 2u && i + f[0] <= pk->payload_len);
        if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_ACCEL) {
            seen |= MIP_HAS_ACCEL;
        } else if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_GYRO) {
            seen |= MIP_HAS_GYRO;
        } else if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_EULER) {
            seen |= MIP_HAS_EULER;
        } else if (pk->descriptor_set == MIP_SET_FILTER && f[1] == MIP_FILTER_EULER) {
            seen |= MIP_HAS_FILTER_EULER;
        } else if (pk->descriptor_set == MIP_SET_FILTER && f[1] == MIP_FILTER_RATE) {
            seen |= MIP_HAS_FILTER_RATE;
        } else if (pk->descriptor_set < MIP_SET_IMU && f[1] == MIP_FIELD_ACK) {
            seen |= MIP_HAS_ACK;
        } else {
            i = (uint16_t)(i + f[0]);
            continue;
        }
        if (f[1] != MIP_FIELD_ACK || pk->descriptor_set >= MIP_SET_IMU) {
            uint8_t k;
            for (k = 0; k < 3u; k++) {
                nonfinite |= mip_f32_bits_nonfinite(f + 2 + 4u * k);
            }
        }
        i = (uint16_t)(i + f[0]);
    }
    CHECK(i == pk->payload_len);
    CHECK(seen == pk->present);
    CHECK(nonfinite == pk->nonfinite);
    /* the last field of each kind is the one kept */
    for (i = 0; i < pk->payload_len; i = (uint16_t)(i + pk->payload[i])) {
        const uint8_t *f = pk->payload + i;
        uint16_t j;
        uint8_t later = 0;
        for (j = (uint16_t)(i + f[0]); j < pk->payload_len; j = (uint16_t)(j + pk->payload[j])) {
            later |= (uint8_t)(pk->payload[j + 1u] == f[1]);
        }
        if (later) {
            continue;
        }
        if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_ACCEL) {
            check_vec3(p->values.accel_g, f + 2);
        } else if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_GYRO) {
            check_vec3(p->values.gyro_rad_s, f + 2);
        } else if (pk->descriptor_set == MIP_SET_IMU && f[1] == MIP_IMU_EULER) {
            check_vec3(p->values.euler_rpy_rad, f + 2);
        } else if (pk->descriptor_set == MIP_SET_FILTER && f[1] == MIP_FILTER_EULER) {
            check_vec3(p->values.filter_euler_rpy_rad, f + 2);
        } else if (pk->descriptor_set == MIP_SET_FILTER && f[1] == MIP_FILTER_RATE) {
            check_vec3(p->values.filter_rate_rad_s, f + 2);
        } else if (pk->descriptor_set < MIP_SET_IMU && f[1] == MIP_FIELD_ACK) {
            CHECK(p->values.ack_command == f[2] && p->values.ack_error == f[3]);
        }
    }
    /* rebuilt, it parses back to itself alone */
    buf[0] = MIP_SYNC1;
    buf[1] = MIP_SYNC2;
    buf[2] = pk->descriptor_set;
    buf[3] = pk->payload_len;
    memcpy(buf + 4, pk->payload, pk->payload_len);
    ck = mip_checksum(buf, (uint16_t)(4u + pk->payload_len));
    buf[4u + pk->payload_len] = (uint8_t)(ck >> 8);
    buf[5u + pk->payload_len] = (uint8_t)(ck & 0xFFu);
    mip_parser_init(&q);
    CHECK(mip_parser_feed_buf(&q, buf, (uint16_t)(6u + pk->payload_len)) == 1u);
    CHECK(q.n_discarded == 0u && q.len == 0u);
    CHECK(q.last.descriptor_set == pk->descriptor_set && q.last.payload_len == pk->payload_len);
    CHECK(memcmp(q.last.payload, pk->payload, pk->payload_len) == 0);
}

static uint32_t next_rand(uint32_t *s)
{
    *s = *s * 1664525u + 1013904223u;
    return *s >> 16;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/* Parser states are equal when they agree on everything that means something: the
 * window's bytes past `len` and the last packet's bytes past its length are stale. */
static int same_state(const mip_parser *x, const mip_parser *y)
{
    static mip_parser u, v;
    u = *x;
    v = *y;
    memset(u.win + u.len, 0, (size_t)(MIP_WINDOW - u.len));
    memset(v.win + v.len, 0, (size_t)(MIP_WINDOW - v.len));
    memset(u.last.payload + u.last.payload_len, 0, sizeof(u.last.payload) - u.last.payload_len);
    memset(v.last.payload + v.last.payload_len, 0, sizeof(v.last.payload) - v.last.payload_len);
    return memcmp(&u, &v, sizeof(u)) == 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static mip_parser a, b, c;
    uint32_t errors = 0;
    uint32_t packets = 0;
    uint32_t seed = 2166136261u;
    size_t i;

    if (size > 60000u) {
        return 0;
    }
    for (i = 0; i < size; i++) {
        seed = (seed ^ data[i]) * 16777619u;
    }

    mip_parser_init(&a);
    for (i = 0; i < size; i++) {
        uint8_t ev = mip_parser_feed(&a, data[i]);
        while (ev != MIP_EV_NONE) {
            if (ev == MIP_EV_PACKET) {
                packets++;
                check_packet(&a);
            } else {
                CHECK(mip_event_is_error(ev) && ev <= MIP_EV_ERR_TRUNCATED);
                errors++;
            }
            ev = mip_parser_poll(&a);
        }
        CHECK(a.len < MIP_WINDOW && a.scan <= a.len);
    }
    /* end of input: the partial packet is dead, what it held back comes out */
    for (;;) {
        uint8_t ev = mip_parser_flush(&a);
        if (ev == MIP_EV_NONE) {
            break;
        }
        if (ev == MIP_EV_PACKET) {
            packets++;
            check_packet(&a);
        } else {
            errors++;
        }
    }
    CHECK(a.len == 0u);
    CHECK(a.n_bytes == (uint32_t)size && a.n_packets == packets);
    CHECK(a.n_bytes == a.n_packet_bytes + a.n_discarded + a.len);
    CHECK(a.n_checksum_errors + a.n_overflow_errors + a.n_field_errors + a.n_truncated_errors ==
          errors);
    CHECK(a.n_nonfinite <= a.n_packets);

    mip_parser_init(&b);
    {
        size_t pos = 0;
        uint32_t got = 0;
        while (pos < size) {
            size_t k = 1u + next_rand(&seed) % 48u;
            if (k > size - pos) {
                k = size - pos;
            }
            got += mip_parser_feed_buf(&b, data + pos, (uint16_t)k);
            pos += k;
        }
        for (;;) {
            uint8_t ev = mip_parser_flush(&b);
            if (ev == MIP_EV_NONE) {
                break;
            }
            got += (ev == MIP_EV_PACKET) ? 1u : 0u;
        }
        CHECK(got == packets);
    }
    CHECK(same_state(&a, &b));

    mip_parser_init(&c);
    for (i = 0; i < size; i++) {
        (void)mip_parser_feed(&c, data[i]);
    }
    while (mip_parser_flush(&c) != MIP_EV_NONE) {
    }
    CHECK(same_state(&a, &c));

    /* a one-field command from the input: set, descriptor, data */
    if (size >= 2u) {
        uint8_t out[MIP_WINDOW];
        uint8_t n = (uint8_t)((size - 2u) % (MIP_MAX_PAYLOAD - 1u)); /* field fits the window */
        uint8_t set = (uint8_t)(data[0] & 0x7Fu);                     /* a command set */
        uint8_t desc = data[1] == MIP_FIELD_ACK ? 0x01u : data[1];
        int16_t len = mip_build_command(out, sizeof(out), set, desc, data + 2, n);
        mip_parser q;
        CHECK(len == (int16_t)(n + 8u));
        CHECK(mip_build_command(out, (uint16_t)(len - 1), set, desc, data + 2, n) ==
              MIP_E_CAPACITY);
        mip_parser_init(&q);
        CHECK(mip_parser_feed_buf(&q, out, (uint16_t)len) == 1u);
        CHECK(q.last.descriptor_set == set && q.last.payload_len == n + 2u);
        CHECK(q.last.payload[0] == n + 2u && q.last.payload[1] == desc);
        CHECK(memcmp(q.last.payload + 2, data + 2, n) == 0);
    }
    return 0;
}
