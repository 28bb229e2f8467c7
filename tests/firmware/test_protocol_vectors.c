#define _POSIX_C_SOURCE 200809L /* strtok_r under -std=c11 */
/* The C codec against the shared golden vectors (firmware/protocol/vectors.txt):
 * every good line encodes to exactly its bytes and decodes to exactly its fields;
 * every BAD line is dropped for exactly its reason. Run from the repository root. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol/protocol.h"

#define VECTORS "firmware/protocol/vectors.txt"

static const char *const reason_names[PROTO_ERR_COUNT] = {
    "ok", "too_long", "cobs", "short", "crc", "version", "type", "length",
};

static size_t parse_hex(const char *hex, uint8_t *out, size_t max)
{
    size_t n = strlen(hex);
    assert_true(n % 2 == 0 && n / 2 <= max);
    for (size_t i = 0; i < n / 2; i++) {
        unsigned v;
        assert_int_equal(sscanf(hex + 2 * i, "%2x", &v), 1);
        out[i] = (uint8_t)v;
    }
    return n / 2;
}

/* Next "key=value" token; checks the key is the expected one, returns the value. */
static char *field(char **save, const char *key)
{
    char *tok = strtok_r(NULL, " ", save);
    if (!tok) fail_msg("missing field %s", key);
    char *eq = strchr(tok, '=');
    if (!eq) fail_msg("token %s is not key=value", tok);
    *eq = '\0';
    if (strcmp(tok, key) != 0) fail_msg("field %s where %s expected", tok, key);
    return eq + 1;
}

static long ival(char **save, const char *key) { return strtol(field(save, key), NULL, 0); }
static float fval(char **save, const char *key) { return strtof(field(save, key), NULL); }

static void parse_fields(const char *type, char **save, proto_msg_t *m)
{
    memset(m, 0, sizeof *m);
    if (strcmp(type, "HELLO") == 0) {
        m->type = MSG_HELLO;
        proto_hello_t *h = &m->u.hello;
        h->reset_cause = (uint8_t)ival(save, "reset_cause");
        h->sensor_source = (uint8_t)ival(save, "sensor_source");
        h->active_controller = (uint8_t)ival(save, "active_controller");
        const char *b = field(save, "build_id");
        assert_true(strlen(b) <= PROTO_BUILD_ID_MAX);
        strcpy(h->build_id, b);
        char *list = field(save, "controllers");
        char *s2 = NULL;
        for (char *it = strtok_r(list, ",", &s2); it; it = strtok_r(NULL, ",", &s2)) {
            char *colon = strchr(it, ':');
            assert_non_null(colon);
            assert_true(h->n_controllers < PROTO_CTL_MAX);
            proto_ctl_entry_t *e = &h->controllers[h->n_controllers++];
            e->id = (uint8_t)strtol(it, NULL, 0);
            assert_true(strlen(colon + 1) <= PROTO_NAME_MAX);
            strcpy(e->name, colon + 1);
        }
    } else if (strcmp(type, "SENSOR") == 0) {
        m->type = MSG_SENSOR;
        m->u.sensor.seq = (uint16_t)ival(save, "seq");
        m->u.sensor.incl_raw = (int16_t)ival(save, "incl_raw");
        m->u.sensor.gyro_raw = (int16_t)ival(save, "gyro_raw");
        m->u.sensor.enc_raw = (int32_t)ival(save, "enc_raw");
        m->u.sensor.x_ref = fval(save, "x_ref");
        m->u.sensor.flags = (uint8_t)ival(save, "flags");
        m->u.sensor.flywheel_enc_raw = (uint16_t)ival(save, "flywheel_enc_raw");
    } else if (strcmp(type, "ACTUATOR") == 0) {
        m->type = MSG_ACTUATOR;
        m->u.actuator.seq = (uint16_t)ival(save, "seq");
        m->u.actuator.duty_lean = (int16_t)ival(save, "duty_lean");
        m->u.actuator.duty_drive = (int16_t)ival(save, "duty_drive");
        m->u.actuator.status = (uint16_t)ival(save, "status");
        m->u.actuator.cycles = (uint32_t)strtoul(field(save, "cycles"), NULL, 0);
        m->u.actuator.tau = fval(save, "tau");
        m->u.actuator.out_cycles = (uint16_t)ival(save, "out_cycles");
    } else if (strcmp(type, "CONFIG") == 0) {
        m->type = MSG_CONFIG;
        m->u.config.token = (uint8_t)ival(save, "token");
        m->u.config.op = (uint8_t)ival(save, "op");
        m->u.config.index = (uint8_t)ival(save, "index");
        m->u.config.value = fval(save, "value");
    } else if (strcmp(type, "ACK") == 0) {
        m->type = MSG_ACK;
        m->u.ack.token = (uint8_t)ival(save, "token");
        m->u.ack.op = (uint8_t)ival(save, "op");
        m->u.ack.err = (uint8_t)ival(save, "err");
    } else if (strcmp(type, "FAULT") == 0) {
        m->type = MSG_FAULT;
        m->u.fault.code = (uint8_t)ival(save, "code");
        m->u.fault.detail = (int32_t)ival(save, "detail");
    } else {
        fail_msg("unknown type %s", type);
    }
    assert_null(strtok_r(NULL, " ", save));
}

/* Field-by-field comparison (padding bytes and string tails are not compared). */
static void assert_msg_equal(const proto_msg_t *a, const proto_msg_t *b)
{
    assert_int_equal(a->type, b->type);
    switch (a->type) {
    case MSG_HELLO: {
        const proto_hello_t *x = &a->u.hello, *y = &b->u.hello;
        assert_int_equal(x->reset_cause, y->reset_cause);
        assert_int_equal(x->sensor_source, y->sensor_source);
        assert_int_equal(x->active_controller, y->active_controller);
        assert_string_equal(x->build_id, y->build_id);
        assert_int_equal(x->n_controllers, y->n_controllers);
        for (uint8_t i = 0; i < x->n_controllers; i++) {
            assert_int_equal(x->controllers[i].id, y->controllers[i].id);
            assert_string_equal(x->controllers[i].name, y->controllers[i].name);
        }
        break;
    }
    case MSG_SENSOR:
        assert_int_equal(a->u.sensor.seq, b->u.sensor.seq);
        assert_int_equal(a->u.sensor.incl_raw, b->u.sensor.incl_raw);
        assert_int_equal(a->u.sensor.gyro_raw, b->u.sensor.gyro_raw);
        assert_int_equal(a->u.sensor.enc_raw, b->u.sensor.enc_raw);
        assert_memory_equal(&a->u.sensor.x_ref, &b->u.sensor.x_ref, 4);
        assert_int_equal(a->u.sensor.flags, b->u.sensor.flags);
        assert_int_equal(a->u.sensor.flywheel_enc_raw, b->u.sensor.flywheel_enc_raw);
        break;
    case MSG_ACTUATOR:
        assert_int_equal(a->u.actuator.seq, b->u.actuator.seq);
        assert_int_equal(a->u.actuator.duty_lean, b->u.actuator.duty_lean);
        assert_int_equal(a->u.actuator.duty_drive, b->u.actuator.duty_drive);
        assert_int_equal(a->u.actuator.status, b->u.actuator.status);
        assert_int_equal(a->u.actuator.cycles, b->u.actuator.cycles);
        assert_memory_equal(&a->u.actuator.tau, &b->u.actuator.tau, 4);
        assert_int_equal(a->u.actuator.out_cycles, b->u.actuator.out_cycles);
        break;
    case MSG_CONFIG:
        assert_int_equal(a->u.config.token, b->u.config.token);
        assert_int_equal(a->u.config.op, b->u.config.op);
        assert_int_equal(a->u.config.index, b->u.config.index);
        assert_memory_equal(&a->u.config.value, &b->u.config.value, 4);
        break;
    case MSG_ACK:
        assert_memory_equal(&a->u.ack, &b->u.ack, sizeof a->u.ack);
        break;
    case MSG_FAULT:
        assert_int_equal(a->u.fault.code, b->u.fault.code);
        assert_int_equal(a->u.fault.detail, b->u.fault.detail);
        break;
    default: fail_msg("unexpected type %d", a->type);
    }
}

static void test_vectors(void **state)
{
    (void)state;
    FILE *f = fopen(VECTORS, "r");
    if (!f) fail_msg("cannot open %s (run from the repository root)", VECTORS);
    char line[1024];
    int n_good = 0, n_bad = 0;
    int seen_type[8] = {0};
    int seen_reason[PROTO_ERR_COUNT] = {0};
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (line[0] == '\0' || line[0] == '#') continue;
        char *save = NULL;
        char *name = strtok_r(line, " ", &save);
        char *hex = strtok_r(NULL, " ", &save);
        char *kind = strtok_r(NULL, " ", &save);
        assert_non_null(kind);
        uint8_t bytes[512];
        size_t nb = parse_hex(hex, bytes, sizeof bytes);
        assert_true(nb >= 1 && bytes[nb - 1] == 0x00);

        proto_decoder_t d;
        proto_decoder_init(&d);
        proto_msg_t got;
        int results = 0, last = -1;
        for (size_t i = 0; i < nb; i++) {
            int r = proto_decoder_feed(&d, bytes[i], &got);
            if (r >= 0) {
                results++;
                last = r;
            }
        }
        if (strcmp(kind, "BAD") == 0) {
            const char *reason = strtok_r(NULL, " ", &save);
            int want = -1;
            for (int r = 1; r < PROTO_ERR_COUNT; r++)
                if (strcmp(reason, reason_names[r]) == 0) want = r;
            if (want < 0) fail_msg("%s: unknown reason %s", name, reason);
            if (results != 1 || last != want) fail_msg("%s: got %d (%d results)", name, last, results);
            for (int r = 1; r < PROTO_ERR_COUNT; r++)
                assert_int_equal(d.errors[r], r == want ? 1 : 0);
            assert_int_equal(d.frames, 0);
            seen_reason[want]++;
            n_bad++;
        } else {
            proto_msg_t want;
            parse_fields(kind, &save, &want);
            if (results != 1 || last != PROTO_OK) fail_msg("%s: decode gave %d", name, last);
            assert_msg_equal(&got, &want);
            uint8_t enc[PROTO_MAX_FRAME];
            uint8_t ne = proto_encode(&want, enc);
            if (ne != nb || memcmp(enc, bytes, nb) != 0) fail_msg("%s: encoding differs", name);
            seen_type[want.type]++;
            n_good++;
        }
    }
    fclose(f);
    for (int t = MSG_HELLO; t <= MSG_FAULT; t++)
        if (!seen_type[t]) fail_msg("no good vector for type %d", t);
    for (int r = 1; r < PROTO_ERR_COUNT; r++)
        if (!seen_reason[r]) fail_msg("no bad vector for reason %s", reason_names[r]);
    print_message("%d good, %d bad vectors\n", n_good, n_bad);
}

int main(void)
{
    const struct CMUnitTest tests[] = {cmocka_unit_test(test_vectors)};
    return cmocka_run_group_tests(tests, NULL, NULL);
}
