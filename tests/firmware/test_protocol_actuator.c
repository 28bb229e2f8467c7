/* proto_encode_actuator (the firmware's per-period ACTUATOR encoder) against
 * proto_encode: the same frame, byte for byte, over seeded random field values in
 * which every byte is often zero (every COBS code path), and the frame decodes back
 * to the same fields. */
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

int main(void)
{
    const struct CMUnitTest tests[] = {cmocka_unit_test(test_actuator_equals_generic)};
    return cmocka_run_group_tests(tests, NULL, NULL);
}
