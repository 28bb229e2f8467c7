/* proto_decoder_take (the bulk receive path the firmware uses) against
 * proto_decoder_feed byte by byte: over seeded random streams of good, corrupted,
 * overlong and truncated frames, cut into random chunks, both report the same results
 * in the same order with the same messages, and end with the same decoder state. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <stdlib.h>
#include <string.h>

#include "protocol/protocol.h"

static uint32_t lcg = 20240601u; /* fixed seed */
static uint32_t rnd(void)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lcg >> 8;
}

#define STREAM_MAX 60000u
#define EVENTS_MAX 8000u

typedef struct {
    int result;
    proto_msg_t msg;
} event_t;

static size_t make_stream(uint8_t *s)
{
    size_t n = 0;
    while (n + 2 * PROTO_MAX_FRAME + 8 < STREAM_MAX) {
        proto_msg_t m;
        memset(&m, 0, sizeof m);
        uint32_t kind = rnd() % 10u;
        if (kind < 5) {
            m.type = MSG_SENSOR;
            m.u.sensor.seq = (uint16_t)rnd();
            m.u.sensor.incl_raw = (int16_t)(rnd() % 3u == 0 ? 0 : rnd());
            m.u.sensor.gyro_raw = (int16_t)rnd();
            m.u.sensor.enc_raw = (int32_t)(rnd() % 2u ? rnd() : 0);
            m.u.sensor.flags = (uint8_t)(rnd() & 1u);
            m.u.sensor.flywheel_enc_raw = (uint16_t)rnd();
        } else if (kind < 7) {
            m.type = MSG_CONFIG;
            m.u.config.token = (uint8_t)rnd();
            m.u.config.op = (uint8_t)(rnd() % 10u);
            m.u.config.value = (float)(rnd() % 1000u) * 0.01f;
        } else if (kind == 7) { /* overlong run of non-zero bytes */
            size_t len = PROTO_MAX_FRAME - 3u + rnd() % 8u;
            for (size_t i = 0; i < len; i++) s[n++] = (uint8_t)(1u + rnd() % 255u);
            s[n++] = 0;
            continue;
        } else if (kind == 8) { /* idle delimiters / garbage */
            size_t len = rnd() % 6u;
            for (size_t i = 0; i < len; i++) s[n++] = (uint8_t)(rnd() % 3u ? 0 : rnd());
            continue;
        } else {
            m.type = MSG_ACK;
            m.u.ack.token = (uint8_t)rnd();
        }
        uint8_t f[PROTO_MAX_FRAME];
        uint8_t len = proto_encode(&m, f);
        assert_true(len > 0);
        if (rnd() % 5u == 0) { /* flip one bit, never making a 0x00 */
            uint8_t at = (uint8_t)(rnd() % (len - 1u));
            uint8_t v = (uint8_t)(f[at] ^ (1u << (rnd() % 8u)));
            if (v != 0) f[at] = v;
        }
        if (rnd() % 11u == 0) len = (uint8_t)(1u + rnd() % (len - 1u)); /* truncated */
        memcpy(s + n, f, len);
        n += len;
    }
    return n;
}

static size_t by_feed(const uint8_t *s, size_t n, event_t *ev, proto_decoder_t *d)
{
    size_t k = 0;
    proto_decoder_init(d);
    for (size_t i = 0; i < n; i++) {
        proto_msg_t m;
        memset(&m, 0, sizeof m);
        int r = proto_decoder_feed(d, s[i], &m);
        if (r == -1) continue;
        assert_true(k < EVENTS_MAX);
        ev[k].result = r;
        ev[k].msg = r == PROTO_OK ? m : (proto_msg_t){0};
        k++;
    }
    return k;
}

static size_t by_take(const uint8_t *s, size_t n, event_t *ev, proto_decoder_t *d)
{
    size_t k = 0, i = 0;
    proto_decoder_init(d);
    while (i < n) {
        size_t chunk = 1u + rnd() % 64u;
        if (chunk > n - i) chunk = n - i;
        const uint8_t *p = s + i;
        uint16_t left = (uint16_t)chunk;
        while (left) {
            proto_msg_t m;
            memset(&m, 0, sizeof m);
            int r = 12345;
            uint16_t used = proto_decoder_take(d, p, left, &m, &r);
            assert_true(used >= 1 && used <= left);
            p += used;
            left = (uint16_t)(left - used);
            if (r == -1) {
                assert_int_equal(left, 0); /* only the whole run without a result */
                continue;
            }
            assert_true(k < EVENTS_MAX);
            ev[k].result = r;
            ev[k].msg = r == PROTO_OK ? m : (proto_msg_t){0};
            k++;
        }
        i += chunk;
    }
    return k;
}

static void test_take_equals_feed(void **state)
{
    (void)state;
    static uint8_t s[STREAM_MAX];
    static event_t a[EVENTS_MAX], b[EVENTS_MAX];
    size_t n = make_stream(s);
    proto_decoder_t da, db;
    size_t ka = by_feed(s, n, a, &da);
    size_t kb = by_take(s, n, b, &db);
    assert_int_equal(ka, kb);
    size_t good = 0, bad = 0;
    for (size_t i = 0; i < ka; i++) {
        assert_int_equal(a[i].result, b[i].result);
        if (a[i].result == PROTO_OK) {
            good++;
            assert_int_equal(a[i].msg.type, b[i].msg.type);
            assert_memory_equal(&a[i].msg.u, &b[i].msg.u, sizeof a[i].msg.u);
        } else {
            bad++;
        }
    }
    /* the stream exercises both outcomes, every way a frame can be dropped here */
    assert_true(good > 500 && bad > 100);
    assert_true(da.errors[PROTO_ERR_TOO_LONG] > 10 && da.errors[PROTO_ERR_CRC] > 10);
    assert_int_equal(da.frames, db.frames);
    assert_memory_equal(da.errors, db.errors, sizeof da.errors);
    assert_int_equal(da.len, db.len);
    assert_int_equal(da.overflow, db.overflow);
}

int main(void)
{
    const struct CMUnitTest tests[] = {cmocka_unit_test(test_take_equals_feed)};
    return cmocka_run_group_tests(tests, NULL, NULL);
}
