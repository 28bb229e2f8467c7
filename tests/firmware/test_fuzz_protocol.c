/* Fuzz of the C stream decoder: random bytes and mutated good frames (seeded).
 * Invariants: no crash or out-of-bounds access (also run under ASan/UBSan),
 * every bad frame is counted and dropped, the next good frame after a delimiter
 * always decodes. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <string.h>

#include "protocol/protocol.h"

static uint32_t rng_state;
static uint32_t rnd(void)
{
    /* xorshift32: tiny, seeded, same sequence on every machine */
    uint32_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return rng_state = x;
}

static uint32_t total_errors(const proto_decoder_t *d)
{
    uint32_t n = 0;
    for (int r = 1; r < PROTO_ERR_COUNT; r++) n += d->errors[r];
    return n;
}

static uint8_t good_frame(uint8_t *out, uint16_t seq)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = MSG_SENSOR;
    m.u.sensor.seq = seq;
    m.u.sensor.incl_raw = (int16_t)rnd();
    m.u.sensor.gyro_raw = (int16_t)rnd();
    m.u.sensor.enc_raw = (int32_t)rnd();
    m.u.sensor.x_ref = 0.5f;
    return proto_encode(&m, out);
}

/* Feed `n` bytes; returns good frames seen and checks every result is counted. */
static int feed(proto_decoder_t *d, const uint8_t *b, size_t n, uint16_t *last_seq)
{
    int good = 0;
    proto_msg_t m;
    for (size_t i = 0; i < n; i++) {
        uint32_t before = total_errors(d);
        int r = proto_decoder_feed(d, b[i], &m);
        assert_true(d->len < PROTO_MAX_FRAME);
        if (r == PROTO_OK) {
            good++;
            if (m.type == MSG_SENSOR) *last_seq = m.u.sensor.seq;
        } else if (r > 0) {
            assert_true(r < PROTO_ERR_COUNT);
            assert_int_equal(total_errors(d), before + 1);
        } else {
            assert_int_equal(r, -1);
            assert_int_equal(total_errors(d), before);
        }
    }
    return good;
}

static void test_random_bytes_then_resync(void **state)
{
    (void)state;
    rng_state = 0x12345678u;
    proto_decoder_t d;
    proto_decoder_init(&d);
    uint8_t noise[300], frame[PROTO_MAX_FRAME];
    for (int it = 0; it < 3000; it++) {
        size_t n = rnd() % sizeof noise;
        for (size_t i = 0; i < n; i++) noise[i] = (uint8_t)(rnd() & ((rnd() & 1) ? 0xFF : 0x03));
        uint16_t seq = 0xFFFF;
        feed(&d, noise, n, &seq);
        const uint8_t delim = 0;
        feed(&d, &delim, 1, &seq);
        uint8_t nf = good_frame(frame, (uint16_t)it);
        assert_int_equal(feed(&d, frame, nf, &seq), 1);
        assert_int_equal(seq, (uint16_t)it);
    }
    assert_true(total_errors(&d) > 1000);
}

static void test_mutated_frames(void **state)
{
    (void)state;
    rng_state = 0xC0FFEE11u;
    proto_decoder_t d;
    proto_decoder_init(&d);
    uint8_t frame[PROTO_MAX_FRAME + 8], good[PROTO_MAX_FRAME];
    uint32_t good_count = 0;
    for (int it = 0; it < 20000; it++) {
        uint8_t n = good_frame(frame, (uint16_t)it);
        uint8_t body = (uint8_t)(n - 1); /* keep the delimiter out of the mutation */
        switch (rnd() % 4) {
        case 0: frame[rnd() % body] ^= (uint8_t)(1u << (rnd() % 8)); break;
        case 1: frame[rnd() % body] = (uint8_t)rnd(); break;
        case 2: body = (uint8_t)(rnd() % body); break; /* truncate */
        default: {                                  /* insert a byte */
            uint8_t at = (uint8_t)(rnd() % body);
            memmove(frame + at + 1, frame + at, body - at);
            frame[at] = (uint8_t)rnd();
            body++;
        }
        }
        frame[body] = 0x00;
        uint32_t before = total_errors(&d);
        uint16_t seq = 0xFFFF;
        int g = feed(&d, frame, (size_t)body + 1, &seq);
        good_count += (uint32_t)g;
        /* A mutation is either caught and counted, or (rarely: e.g. a mutated zero
         * byte splitting the frame) yields frames that passed the CRC. */
        assert_true(g > 0 || total_errors(&d) > before || body == 0);
        uint8_t ng = good_frame(good, 0xABCD);
        assert_int_equal(feed(&d, good, ng, &seq), 1);
        assert_int_equal(seq, 0xABCD);
    }
    print_message("mutated: %u passed CRC, %u dropped\n", good_count, total_errors(&d));
}

static void test_decode_frame_random_buffers(void **state)
{
    (void)state;
    rng_state = 0xDEADBEEFu;
    uint8_t buf[PROTO_MAX_FRAME];
    proto_msg_t m;
    int ok = 0;
    for (int it = 0; it < 50000; it++) {
        uint8_t n = (uint8_t)(rnd() % (PROTO_MAX_FRAME - 1));
        for (uint8_t i = 0; i < n; i++) buf[i] = (uint8_t)(1 + rnd() % 255);
        proto_err_t e = proto_decode_frame(buf, n, &m);
        assert_true(e >= PROTO_OK && e < PROTO_ERR_COUNT);
        ok += e == PROTO_OK;
    }
    assert_true(ok < 50); /* a 16-bit CRC lets ~1 in 65536 through */
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_random_bytes_then_resync),
        cmocka_unit_test(test_mutated_frames),
        cmocka_unit_test(test_decode_frame_random_buffers),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
