/* proto_encode_actuator and proto_encode_actuator_ring (the firmware's per-period
 * ACTUATOR encoders) against proto_encode: the same frame, byte for byte, over seeded
 * random field values in which every byte is often zero (every COBS code path), and
 * the frame decodes back to the same fields. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <string.h>

#include "protocol/protocol.h"

static uint32_t lcg = 20251215u; /* fixed seed */
static uint32_t rnd(void)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lcg >> 8;
}

/* A random 32-bit value whose bytes are each zero with probability 1/2. */
static uint32_t sparse32(void)
{
    uint32_t v = 0;
    for (int i = 0; i < 4; i++) {
        uint32_t b = rnd() & 0xFFu;
        if (rnd() & 1u) b = 0;
        v |= b << (8 * i);
    }
    return v;
}

static void test_actuator_equals_generic(void **state)
{
    (void)state;
    for (int i = 0; i < 20000; i++) {
        proto_msg_t m;
        memset(&m, 0, sizeof m);
        m.type = MSG_ACTUATOR;
        proto_actuator_t *a = &m.u.actuator;
        a->seq = (uint16_t)sparse32();
        a->duty_lean = (int16_t)sparse32();
        a->duty_drive = (int16_t)sparse32();
        a->status = (uint16_t)sparse32();
        a->cycles = sparse32();
        uint32_t t = sparse32();
        memcpy(&a->tau, &t, 4);
        a->out_cycles = (uint16_t)sparse32();
        uint8_t want[PROTO_MAX_FRAME], got[PROTO_MAX_FRAME];
        memset(got, 0xA5, sizeof got);
        uint8_t nw = proto_encode(&m, want);
        uint8_t ng = proto_encode_actuator(a, got);
        assert_int_equal(nw, 24);
        assert_int_equal(ng, nw);
        assert_memory_equal(got, want, nw);
        assert_int_equal(got[nw], 0xA5); /* nothing written past the frame */
        proto_msg_t back;
        assert_int_equal(proto_decode_frame(got, (uint8_t)(ng - 1u), &back), PROTO_OK);
        assert_int_equal(back.type, MSG_ACTUATOR);
        assert_memory_equal(&back.u.actuator, a, offsetof(proto_actuator_t, out_cycles) + 2);
    }
}

/* proto_encode_actuator_ring: the same frame written into a 256-byte ring from every
 * head (so across the wrap at every offset), nothing else in the ring touched, and
 * the returned head just past the delimiter. */
static void test_actuator_ring_equals_generic(void **state)
{
    (void)state;
    static uint8_t ring[256];
    for (int i = 0; i < 20000; i++) {
        proto_actuator_t a;
        a.seq = (uint16_t)sparse32();
        a.duty_lean = (int16_t)sparse32();
        a.duty_drive = (int16_t)sparse32();
        a.status = (uint16_t)sparse32();
        a.cycles = sparse32();
        uint32_t t = sparse32();
        memcpy(&a.tau, &t, 4);
        a.out_cycles = (uint16_t)sparse32();
        uint8_t want[PROTO_MAX_FRAME];
        uint8_t nw = proto_encode_actuator(&a, want);
        assert_int_equal(nw, PROTO_ACTUATOR_FRAME);
        uint8_t head = (uint8_t)(i * 37 + (int)(rnd() & 7u));
        memset(ring, 0xA5, sizeof ring);
        uint8_t end = proto_encode_actuator_ring(&a, ring, head);
        assert_int_equal(end, (uint8_t)(head + nw));
        for (unsigned j = 0; j < 256; j++) {
            uint8_t off = (uint8_t)(j - head); /* position within the frame */
            if (off < nw) assert_int_equal(ring[j], want[off]);
            else assert_int_equal(ring[j], 0xA5);
        }
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {cmocka_unit_test(test_actuator_equals_generic),
                                       cmocka_unit_test(test_actuator_ring_equals_generic)};
    return cmocka_run_group_tests(tests, NULL, NULL);
}
